"""The deployed policy at the commands its curriculum opened (mcarl/curriculum_eval.py).

    python launch/curriculum_eval.py --run=runs/quickstart                  # the training robot
    python launch/curriculum_eval.py --run=runs/quickstart --robots=go1,go2,mini_cheetah,a1
    python launch/curriculum_eval.py --run=runs/quickstart --backend=mjx    # training simulator

Reads the run's curriculum carry (the open command bins) and its student policy from the same
checkpoint, runs every open bin's centre command on each robot's project model (full-body
collisions, the env's fall tests) and prints the fall rate over the open bins (mean, and
weighted by the curriculum's sampling probabilities) against issue 11's < 10 % target, with vx x
wz maps of the fall rate, forward speed, yaw-rate error, vibration and (MuJoCo C) the torque
saturation. MuJoCo C by default; ``--backend=mjx``
runs the same commands in the training simulator (is a fall the curriculum's or the transfer's?).
Writes ``<run>/curriculum_eval/curriculum_eval.{json,md}`` (``curriculum_eval_mjx/`` for mjx;
``_seed<s>`` after it for seed s of a num_seeds > 1 run; ``--out`` to change).
"""
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from absl import app, flags  # noqa: E402

_RUN = flags.DEFINE_string("run", None, "run dir (or checkpoint step dir)")
_SEED = flags.DEFINE_integer("seed", 0, "seed of a num_seeds > 1 run")
_STEP = flags.DEFINE_integer("step", None, "checkpoint step (default: the newest)")
_ROBOTS = flags.DEFINE_list("robots", None, "robots of go1, go2, mini_cheetah, a1 (default: "
                            "the run's training robot)")
_NUM_ENVS = flags.DEFINE_integer("num_envs", 4, "envs per command (initial joint noise)")
_SECONDS = flags.DEFINE_float("seconds", 8.0, "rollout length (s)")
_SETTLE = flags.DEFINE_float("settle_seconds", 2.0, "ignored at the start (s)")
_THREADS = flags.DEFINE_integer("threads", None, "MuJoCo C worker threads (default: the CPUs)")
_BACKEND = flags.DEFINE_enum("backend", "mujoco", ["mujoco", "mjx"],
                             "simulator: MuJoCo C (deployment check) or MJX (training env)")
_OUT = flags.DEFINE_string("out", None, "output dir (default <run>/curriculum_eval[_mjx], "
                           "then _seed<s> for a num_seeds > 1 run)")


def main(argv):
    del argv
    from mcarl._quiet import quiet_logs

    quiet_logs()
    from mcarl import curriculum_eval

    if not _RUN.value:
        raise app.UsageError("--run is required")
    res = curriculum_eval.evaluate(
        _RUN.value, seed=_SEED.value, step=_STEP.value, robots=_ROBOTS.value,
        num_envs=_NUM_ENVS.value, seconds=_SECONDS.value, settle_seconds=_SETTLE.value,
        threads=_THREADS.value, backend=_BACKEND.value, out_dir=_OUT.value)
    print(res["markdown"])
    print(f"wall time {res['settings']['wall_s']:.1f} s; wrote {res['out_dir']}")


if __name__ == "__main__":
    app.run(main)
