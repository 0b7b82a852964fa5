"""Render a policy (or the zero policy: PD to the default pose) on any robot to MP4/GIF/PNG.

    python launch/render.py --robot=go2 --vx=1.0 --out=go2_zero.mp4             # no checkpoint
    python launch/render.py --run=runs/p3_quickstart --robot=mini_cheetah --vx=1.5 \
        --seconds=6 --out=runs/p3_quickstart/videos/mini_cheetah.mp4
    python launch/render.py --robot=a1 --frame=a1.png --frame_time=0.5          # one frame

The rollout is ``mcarl.rollout`` (fixed-robot mode, factors / observation noise off unless
``--noisy``; env 0 of ``--num_envs`` is shown); frames come from ``mcarl.render`` (headless EGL /
OSMesa, a tracking camera on the trunk, a checker floor of 0.5 m squares so speed is readable).
``--morph_json`` / ``--ctrl_json`` take a JSON list (14 / 8 values, SI units) to edit the robot.
"""
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from absl import app, flags  # noqa: E402

_RUN = flags.DEFINE_string("run", None, "run dir / checkpoint step dir (default: zero policy)")
_SEED = flags.DEFINE_integer("seed", 0, "seed of a num_seeds > 1 run")
_ROBOT = flags.DEFINE_enum("robot", "go1", ["go1", "go2", "a1", "mini_cheetah"], "robot")
_VX = flags.DEFINE_float("vx", 1.0, "commanded forward speed (m/s)")
_VY = flags.DEFINE_float("vy", 0.0, "commanded lateral speed (m/s)")
_WZ = flags.DEFINE_float("wz", 0.0, "commanded yaw rate (rad/s)")
_SECONDS = flags.DEFINE_float("seconds", 5.0, "rollout length (s)")
_NUM_ENVS = flags.DEFINE_integer("num_envs", 1, "envs simulated (env 0 is rendered)")
_KEY = flags.DEFINE_integer("key", 0, "PRNG seed of the rollout")
_NOISY = flags.DEFINE_bool("noisy", False, "keep env-factor randomisation and obs noise")
_MORPH = flags.DEFINE_string("morph_json", None, "JSON list of 14 morphology values")
_CTRL = flags.DEFINE_string("ctrl_json", None, "JSON list of 8 control values")
_OUT = flags.DEFINE_string("out", None, "video path (.mp4 or .gif)")
_FRAME = flags.DEFINE_string("frame", None, "save one frame as this PNG")
_FRAME_T = flags.DEFINE_float("frame_time", None, "time (s) of --frame (default: the end)")
_FPS = flags.DEFINE_integer("fps", 25, "video frames per second")
_W = flags.DEFINE_integer("width", 640, "pixels")
_H = flags.DEFINE_integer("height", 480, "pixels")


def main(argv):
    del argv
    from mcarl._quiet import quiet_logs

    quiet_logs()
    if not (_OUT.value or _FRAME.value):
        raise app.UsageError("give --out=VIDEO.mp4 and/or --frame=FRAME.png")
    import jax
    import numpy as np

    import mcarl
    from mcarl import render

    render.ensure_gl_backend()  # fail early (with the packages to install) before the rollout
    policy = mcarl.load_policy(_RUN.value, seed=_SEED.value) if _RUN.value else None
    morph = json.loads(_MORPH.value) if _MORPH.value else None
    ctrl = json.loads(_CTRL.value) if _CTRL.value else None
    dt = 0.02 if policy is None else float(policy.config.env.sim_dt *
                                           policy.config.env.decimation)
    steps = max(1, int(round(_SECONDS.value / dt)))
    traj = mcarl.rollout(policy, _ROBOT.value, morph=morph, ctrl=ctrl,
                         commands=[_VX.value, _VY.value, _WZ.value], num_envs=_NUM_ENVS.value,
                         steps=steps, key=jax.random.PRNGKey(_KEY.value), noisy=_NOISY.value,
                         obs_keys=())
    traj = jax.device_get(traj)
    qpos = np.concatenate([traj.qpos0[None, 0], traj.qpos[:, 0]], 0)
    vx = traj.base_lin_vel[:, 0, 0]
    t0 = min(len(vx) // 2, int(round(1.0 / dt)))  # skip the first second (or half)
    print(f"{_ROBOT.value}: mean forward speed after {t0 * dt:.2f} s {vx[t0:].mean():.2f} m/s "
          f"(command {_VX.value}), falls: {int(traj.terminated[:, 0].sum())}")
    model = render.robot_scene(_ROBOT.value, morph, ctrl, width=_W.value, height=_H.value)
    if _FRAME.value:
        t = _SECONDS.value if _FRAME_T.value is None else _FRAME_T.value
        row = int(np.clip(round(t / dt), 0, len(qpos) - 1))
        frame = render.render_frames(model, qpos[row:row + 1], width=_W.value,
                                     height=_H.value)[0]
        print(render.save_frame(frame, _FRAME.value))
    if _OUT.value:
        frames = render.iter_frames(model, qpos, width=_W.value, height=_H.value,
                                    fps=_FPS.value, dt=dt)
        print(render.write_video(frames, _OUT.value, fps=_FPS.value))


if __name__ == "__main__":
    app.run(main)
