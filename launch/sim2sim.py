"""Sim-to-sim: a trained run's deployed student policy in MuJoCo C (mcarl/sim2sim.py).

    python launch/sim2sim.py --run=runs/quickstart                      # the project's Go1
    python launch/sim2sim.py --run=runs/quickstart --robot=go2 --commands=0,0.5,1,1.5,2
    python launch/sim2sim.py --run=runs/quickstart --commands=0.5:0:0,0:0:1   # vx:vy:wz
    python launch/sim2sim.py --run=runs/quickstart --timestep=0.002 --cone=elliptic \\
        --impratio=100                                                   # vendor-like solver
    python launch/sim2sim.py --run=runs/quickstart --robot=go1 \\
        --mjcf=mujoco_menagerie/unitree_go1/scene.xml                   # any quadruped MJCF
    python launch/sim2sim.py --run=runs/quickstart --push_speed=1.0 --push_time=4  # shoves
    python launch/sim2sim.py --run=runs/quickstart --heading_hold=1.0   # with a heading loop
    python launch/sim2sim.py --run=runs/quickstart --latency=0.02 --obs_noise=1  # 20 ms late,
                                                        # training-size sensor noise
    python launch/sim2sim.py --run=runs/quickstart --robot=a1 --commands=1.5 --obs_noise=1 \
        --noise_sensors=gravity                     # one sensor's noise (the same draws)
    python launch/sim2sim.py --run=runs/quickstart --mjcf=my_robot.xml --joint_map=map.json \\
        --out=runs/quickstart/sim2sim --video=runs/quickstart/sim2sim/go1.mp4
    python launch/sim2sim.py --bundle=deploy/go2 --mjcf=my_go2.xml     # an exported deploy
                                                 # bundle, run by its own NumPy controller

``--bundle`` (instead of ``--run``): a deploy bundle (launch/export.py) is run through its own
``controller.py``, weights, scales and default pose -- the artifact that goes on the robot --
on the bundle's robot (``--robot`` may only repeat it) with the bundle's gains and vectors.

``--robot`` is the policy's robot convention (default pose, torque limits, gains and the
morphology / control vectors the policy observes); without ``--mjcf`` it is also the model
simulated (the project's MJCF, full-body collisions unless ``--collisions=feet``). A user MJCF
keeps its own options unless ``--timestep`` / ``--cone`` / ``--impratio`` / ``--iterations`` / ``--ls_iterations``
are given. ``--joint_map``: a JSON or YAML file mapping the policy's joint names
(``FR_hip_joint``, ..., ``RL_calf_joint``) to the model's: ``"fr_knee"``, ``"-fr_knee"`` (sign
flipped) or ``{"name": "fr_knee", "sign": -1, "offset": 0.0}``.

Prints the per-command table (forward speed, lateral drift, yaw-rate error, heading change,
fall rate, time to fall); ``--out=DIR`` also writes ``DIR/sim2sim.json`` (settings and every
number) and ``DIR/sim2sim.md``.
"""
import json
import math
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from absl import app, flags  # noqa: E402

_RUN = flags.DEFINE_string("run", None, "run dir (or checkpoint step dir) of the policy")
_BUNDLE = flags.DEFINE_string("bundle", None, "a deploy bundle dir (launch/export.py) to run "
                              "instead of --run: its own NumPy controller")
_SEED = flags.DEFINE_integer("seed", 0, "seed of a num_seeds > 1 run")
_STEP = flags.DEFINE_integer("step", None, "checkpoint step (default: the newest)")
_ROBOT = flags.DEFINE_enum("robot", "go1", ["go1", "go2", "a1", "mini_cheetah"],
                           "policy robot convention (and the model without --mjcf)")
_MJCF = flags.DEFINE_string("mjcf", None, "a quadruped MJCF file to run instead of the "
                            "project's model of --robot")
_JOINT_MAP = flags.DEFINE_string("joint_map", None, "JSON / YAML joint map (policy joint -> "
                                 "model joint)")
_COMMANDS = flags.DEFINE_list("commands", ["0", "0.5", "1.0", "1.5"],
                              "commands: vx, or vx:vy:wz, comma separated")
_NUM_ENVS = flags.DEFINE_integer("num_envs", 4, "envs per command (initial joint noise)")
_SECONDS = flags.DEFINE_float("seconds", 8.0, "rollout length (s)")
_SETTLE = flags.DEFINE_float("settle_seconds", 2.0, "ignored at the start (s)")
_JOINT_NOISE = flags.DEFINE_float("joint_noise", None, "initial joint-angle noise (rad; "
                                  "default: the training config's init.joint_noise)")
_TIMESTEP = flags.DEFINE_float("timestep", None, "physics timestep (s; the policy step 0.02 s "
                               "must be an integer multiple)")
_CONE = flags.DEFINE_enum("cone", None, ["pyramidal", "elliptic"], "friction cone")
_IMPRATIO = flags.DEFINE_float("impratio", None, "frictional-to-normal impedance ratio")
_ITERATIONS = flags.DEFINE_integer("iterations", None, "solver iterations")
_LS_ITERATIONS = flags.DEFINE_integer("ls_iterations", None, "solver line-search iterations")
_COLLISIONS = flags.DEFINE_enum("collisions", "all", ["all", "feet"],
                                "the project's model: full-body or feet-only contacts")
_THREADS = flags.DEFINE_integer("threads", 2, "physics worker threads")
_VIDEO = flags.DEFINE_string("video", None, "MP4 of env 0 of --video_command")
_VIDEO_CMD = flags.DEFINE_integer("video_command", -1, "index into --commands for the video")
_OUT = flags.DEFINE_string("out", None, "output dir for sim2sim.json / sim2sim.md")
_PUSH_SPEED = flags.DEFINE_float("push_speed", None, "push: the base's horizontal velocity "
                                 "jumps by this much (m/s) at --push_time")
_PUSH_TIME = flags.DEFINE_float("push_time", 4.0, "push time (s)")
_HOLD = flags.DEFINE_float("heading_hold", None, "gain (1/s) of an operator's heading loop "
                           "added to the yaw-rate command (sim2sim.heading_hold_commands)")
_LATENCY = flags.DEFINE_float("latency", 0.0, "action latency (s): the previous PD target "
                              "holds for round(latency / timestep) physics steps of each policy "
                              "step, as the env's factors.latency; 0 to the policy step")
_OBS_NOISE = flags.DEFINE_float("obs_noise", 0.0, "uniform observation noise, x the training "
                                "config's amplitudes (IMU, joint encoders); 0: none")
_NOISE_SENSORS = flags.DEFINE_list("noise_sensors", None, "the sensors --obs_noise reaches, "
                                   "of ang_vel, gravity, dof_pos, dof_vel (default all)")
_PUSH_ANGLE = flags.DEFINE_float("push_angle", None, "push direction (deg from the heading, 90 "
                                 "= left); default: the envs of a command spread over 360 deg")
_CONTACT = flags.DEFINE_list("contact_bodies", [], "body kinds whose geoms below the floor "
                             "end an episode as a fall, of trunk, hip, thigh, calf (the env's "
                             "termination: trunk,hip); default none: the height and tilt tests")
_ROUGH = flags.DEFINE_float("rough", None, "uneven ground: the floor plane becomes a height "
                            "field, heights uniform in +-ROUGH m on a 0.2 m grid, flat within "
                            "0.5 m of the start (sim2sim.rough_terrain)")
_ROUGH_SEED = flags.DEFINE_integer("rough_seed", 0, "seed of the --rough heights")
_SLOPE = flags.DEFINE_float("slope", None, "a ramp of SLOPE deg rising along the start heading "
                            "(< 0: downhill; gravity turned, the floor kept: sim2sim.slope); "
                            "with --rough, uneven ground on the ramp")
_WATCH = flags.DEFINE_list("watch_bodies", ["trunk", "hip"], "body kinds whose floor contact is "
                           "reported (the '<kinds> on floor' column) without ending anything")


def parse_command(text: str):
    """"1.0" -> (1.0, 0, 0); "0.5:0:0.3" -> (0.5, 0, 0.3)."""
    parts = [float(p) for p in text.split(":")]
    if len(parts) == 1:
        return (parts[0], 0.0, 0.0)
    if len(parts) != 3:
        raise ValueError(f"--commands: {text!r} is neither vx nor vx:vy:wz")
    return tuple(parts)


def main(argv):
    del argv
    from mcarl._quiet import quiet_logs

    quiet_logs()
    import mcarl
    from mcarl import sim2sim as s2s

    if bool(_RUN.value) == bool(_BUNDLE.value):
        raise app.UsageError("give one of --run (a training run) or --bundle (a deploy bundle)")
    bundle, vectors = None, dict(robot=_ROBOT.value)
    if _BUNDLE.value:
        given = [f"--{k}" for k in ("seed", "step") if flags.FLAGS[k].present]
        if given:
            raise app.UsageError(f"{', '.join(given)}: a checkpoint of a run; a bundle "
                                 "holds one policy")
        bundle = s2s.load_bundle(_BUNDLE.value)  # a ValueError names what is missing
        try:
            vectors = bundle.model_kwargs(_ROBOT.value if flags.FLAGS["robot"].present
                                          else None)
        except ValueError as err:
            raise app.UsageError(f"--{err}") from None
    commands = [parse_command(c) for c in _COMMANDS.value]
    options = {k: v for k, v in (("timestep", _TIMESTEP.value), ("cone", _CONE.value),
                                 ("impratio", _IMPRATIO.value),
                                 ("iterations", _ITERATIONS.value),
                                 ("ls_iterations", _LS_ITERATIONS.value)) if v is not None}
    push = None
    if _PUSH_SPEED.value is not None:
        push = s2s.Push(_PUSH_TIME.value, _PUSH_SPEED.value, _PUSH_ANGLE.value)
        push.check(_SECONDS.value)  # before anything is built
    s2s._per_model(_LATENCY.value, "--latency", 1, "s")
    s2s._per_model(_OBS_NOISE.value, "--obs_noise", 1, "x the training amplitudes")
    sensors = s2s.NOISE_SENSORS if _NOISE_SENSORS.value is None else tuple(_NOISE_SENSORS.value)
    s2s.noise_mask(sensors)  # a bad name fails here, naming the allowed ones
    s2s.check_body_kinds("--contact_bodies", _CONTACT.value)
    s2s.check_body_kinds("--watch_bodies", _WATCH.value)
    edits, grounds = [], []
    if _ROUGH.value is not None:
        try:
            # a height field ends: large enough for the fastest command over the rollout
            reach = max(math.hypot(c[0], c[1]) for c in commands) * _SECONDS.value
            edits.append(s2s.rough_terrain(_ROUGH.value, seed=_ROUGH_SEED.value,
                                           half_size=max(15.0, reach + 5.0)))
        except ValueError as err:
            raise app.UsageError(f"--rough: {err}") from None
        grounds.append(f"uneven ground (+-{_ROUGH.value:g} m, seed {_ROUGH_SEED.value})")
    if _SLOPE.value is not None:
        try:
            edits.append(s2s.slope(_SLOPE.value))
        except ValueError as err:
            raise app.UsageError(f"--slope: {err}") from None
        grounds.append("a level floor" if _SLOPE.value == 0 else
                       f"a {abs(_SLOPE.value):g} deg ramp "
                       f"({'up' if _SLOPE.value > 0 else 'down'}hill)")

    def edit(spec):
        for e in edits:
            e(spec)
    # the model first: a bad MJCF / joint map fails before the policy is loaded
    name = (f"{_MJCF.value or vectors['robot']} on {' on '.join(grounds)}" if grounds
            else None)
    model = s2s.prepare_model(**vectors, mjcf=_MJCF.value, joint_map=_JOINT_MAP.value,
                              options=options or None, collisions=_COLLISIONS.value,
                              model_edit=edit if edits else None, name=name)
    policy = bundle or mcarl.load_policy(_RUN.value, seed=_SEED.value, step=_STEP.value)
    (res,) = s2s.evaluate(policy, [model], commands, num_envs=_NUM_ENVS.value,
                          seconds=_SECONDS.value, settle_seconds=_SETTLE.value,
                          threads=_THREADS.value, joint_noise=_JOINT_NOISE.value,
                          video=_VIDEO.value, video_command=_VIDEO_CMD.value, push=push,
                          heading_hold=_HOLD.value, latency=_LATENCY.value,
                          obs_noise=_OBS_NOISE.value, noise_sensors=sensors,
                          contact_bodies=_CONTACT.value, watch_bodies=_WATCH.value)
    md = res.markdown()
    print(md)
    print(f"wall time {res.settings['wall_s']:.1f} s")
    if res.video:
        print(f"video: {res.video}")
    if _OUT.value:
        os.makedirs(_OUT.value, exist_ok=True)
        src = dict(run=os.path.abspath(_RUN.value)) if _RUN.value else dict(
            bundle=os.path.abspath(_BUNDLE.value))
        d = dict(res.to_dict(), **src)
        with open(os.path.join(_OUT.value, "sim2sim.json"), "w") as f:
            json.dump(d, f, indent=1, allow_nan=False)
        with open(os.path.join(_OUT.value, "sim2sim.md"), "w") as f:
            f.write(md)
        print(f"wrote {_OUT.value}/sim2sim.json, sim2sim.md")


if __name__ == "__main__":
    app.run(main)
