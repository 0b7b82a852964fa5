"""What the morphology vector does not describe: each robot's own generated model against the
training base (Go1's) edited to that robot's morph / ctrl vectors (not a test).

Training builds every robot as Go1's model edited to a sampled vector (systems/edit.py: link
lengths, masses, joint limits; inertias follow the mass ratio and link stretch, COMs the link
stretch). A real robot differs in what that rule does not carry: its own link inertias and COMs,
its trunk's inertia, its hip positions, its default pose. Per robot and body this prints the
ratio of the robot's principal inertias to the edited ones, the COM offset (robot - edited, m,
in the body frame), the hip position offset and the default-pose difference; these figures set
the ranges of the body factors (``env.factors.trunk_inertia / leg_inertia / leg_com /
default_pose``, envs/factors.py).

    python bench/body_gap.py [--robots go2 a1 mini_cheetah]
"""
import argparse
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import mujoco  # noqa: E402

from mcarl import systems  # noqa: E402
from mcarl.systems import morphology  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robots", nargs="+", default=["go1", "go2", "a1", "mini_cheetah"])
    ap.add_argument("--base", default="go1")
    args = ap.parse_args()
    np.set_printoptions(precision=3, suppress=True)
    base_pose = np.asarray(systems.get_spec(args.base).default_pose)
    for robot in args.robots:
        m, c = morphology.robot_vectors(robot)
        own = systems.load_mj_model(robot)
        edited = systems.load_mj_model(args.base, m, c)
        print(f"\n{robot} against {args.base} edited to its vectors")
        print(f"  default pose (abd, front thigh, rear thigh, calf) - {args.base}'s: "
              f"{np.asarray(systems.get_spec(robot).default_pose) - base_pose}")
        for body in ("trunk", "FR_hip", "FR_thigh", "FR_calf"):
            i = mujoco.mj_name2id(own, mujoco.mjtObj.mjOBJ_BODY, body)
            j = mujoco.mj_name2id(edited, mujoco.mjtObj.mjOBJ_BODY, body)
            ratio = own.body_inertia[i] / edited.body_inertia[j]
            dcom = own.body_ipos[i] - edited.body_ipos[j]
            dpos = own.body_pos[i] - edited.body_pos[j]
            print(f"  {body:9s} inertia ratio {ratio}  COM offset {dcom}  position offset {dpos}")


if __name__ == "__main__":
    main()
