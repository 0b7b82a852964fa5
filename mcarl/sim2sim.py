"""Sim-to-sim: the deployed student policy in MuJoCo C (float64) on the project's or any MJCF.

    import mcarl
    policy = mcarl.load_policy("runs/quickstart")
    res = mcarl.sim2sim(policy, "go2")                  # the project's own Go2 model
    res = mcarl.sim2sim(policy, "go1", mjcf="mujoco_menagerie/unitree_go1/scene.xml")
    print(res.markdown())                               # one line per command
    res.to_dict()                                       # every number (JSON-ready)
    res = mcarl.sim2sim("deploy/go2", mjcf="my_go2.xml")  # a deploy bundle (BundlePolicy)

The training env steps MJX in float32; this module replays the policy exactly as deployed (the
deterministic student path, ``Policy.apply``) in MuJoCo C, float64, with the model's own
timestep, integrator and solver, so that a policy that only works because of MJX's numerics
(or of the project's simplified model) shows it. ``launch/sim2sim.py`` is the CLI,
``bench/robustness.py`` the grid of model variations.

A deploy bundle (``mcarl.export_policy``; ``load_bundle(path)`` or the path itself) is run
through its own ``controller.py`` (imported from the bundle), weights, normaliser, scales,
default pose and clock, per env in NumPy, with the bundle's robot, gains and morph / ctrl
vectors unless given: the artifact that goes on the robot, not the run it came from. Latency,
pushes and heading hold act as for a Policy; ``obs_noise`` draws the same noise in observation
units and hands the controller the sensor readings that produce it (divided by the
observation scales); a reading or action the controller refuses (not finite) is a divergence.

Model
-----
* Default: the project's MJCF of ``robot`` (``systems.to_mjcf(robot, morph, ctrl,
  collisions=..., options=...)``; full-body collisions by default, as mcarl/evaluate.py).
* ``mjcf=``: a path (loaded with ``MjSpec.from_file``, so mesh assets resolve) or an XML string
  of any quadruped with one free joint (the base: its body frame is taken as x forward, y left,
  z up) and 12 leg hinge joints. ``options`` (a ``SimOptions`` or a dict of ``OPTION_FIELDS``)
  overrides the model's ``<option>`` values; unset ones stay the model's own. (The project's
  model has MJX-tuned 4 / 8 solver iterations: with impratio 100 they do not converge in
  MuJoCo C and pump energy into the contacts -- a zero-action Go2 hops and falls within 3 s --
  so raise ``iterations`` / ``ls_iterations``, e.g. to MuJoCo's defaults 100 / 50.)
* The model's actuators (and sensors reading them, and keyframes) are deleted and 12
  ``general`` PD position actuators are added, in FR, FL, RR, RL x (hip, thigh, calf) order, on
  the mapped joints: gain ``Kp*ms``, bias ``(0, -Kp*ms, -Kd*ms)``, force-limited to the torque
  limits (Kp, Kd, ms = motor strength and the limits from the control vector: ``ctrl`` or the
  spec's). MuJoCo evaluates the PD law at every physics step, as the MJX env does (the
  project's MJCF has exactly these actuators already; they are rebuilt the same way).
* ``model_edit(spec)`` may change the ``MjSpec`` after that (joint damping, geom sizes, masses,
  options, ...); the model is compiled once afterwards, so derived quantities are consistent.

Joint map
---------
The policy's joints are ``LEG_JOINTS`` = ``{LEG}_{hip,thigh,calf}_joint`` (also the names of
menagerie's Unitree models), Unitree conventions (abduction +x; thigh and knee +y, knee negative
in stance). ``joint_map`` maps any of them to the model's joint (the rest keep their name):
``{"FR_thigh_joint": "fr_pitch"}``; a leading ``-`` flips the sign (``"-fr_pitch"``: model angle
= -policy angle); the dict form ``{"name": "fr_knee", "sign": -1, "offset": 0.3}`` also shifts
the zero (model angle = sign * policy angle + offset). A path to a JSON / YAML file of that dict
is accepted too (``load_joint_map``).

Bad input raises a ValueError before any rollout: joints that cannot be mapped (named, with the
model's hinge joints listed), not exactly 12 distinct mapped hinge joints, other joints besides
them and the free joint, no free joint, no floor (no collidable geom at world level that can
touch the robot).

Control and observation (as mcarl/envs/joystick.py, from the policy's env config)
---------------------------------------------------------------------------------
One policy step = ``substeps = policy_dt / timestep`` physics steps (ValueError unless an
integer within 1e-6), policy_dt = ``sim_dt * decimation`` of the training config (0.02 s).
Action ``a`` -> ``clip(a, +-clip_actions)`` -> the applied action (with the config's
``action_filter`` alpha < 1 the env's low-pass alpha * a + (1 - alpha) * the previous applied
action, 0 at the start; the state's last action is the applied one); PD target = ``q_default +
action_scale * (hip_scale on hips) * applied`` (float32, as the env), held for the whole
policy step (with a ``latency``, below: from physics step round(latency / timestep) of the
policy step, counting from 0). Observations are built with the env's own functions
(``observations.state_obs`` / ``history_init`` / ``history_push``): ``state`` from the base
quaternion and velocities of the free joint (angular velocity in the base frame,
gravity projected into it) and the mapped joints; ``history`` filled with copies of the first
observation; ``clock`` (gait frequency > 0) sin(2 pi (phase + offset_i)) with the
phase starting at 0 and advancing by ``frequency * dt`` per step; ``morph`` / ``ctrl`` the
vectors (the spec's true ones or the user's) normalised with the training preset's ranges;
``robot_id`` the one-hot of ``robot``. The policy is jitted once and applied once per step to
the whole batch (every env of every command and model).

Deployment effects (both off by default, as the env's nominal factors; a number for every model
or a list with one per model):

* ``latency`` (s): the previous PD target is held for the first ``round(latency / timestep)``
  physics steps of each policy step (the model's own timestep), the new one for the rest, as
  the env's ``factors.latency`` (joystick.py; at the first step the previous target is the
  default pose). 0 <= latency <= the policy step; training draws 0-20 ms.
* ``obs_noise`` (k >= 0): uniform noise of k x the training config's amplitudes
  (``observations.noise_amplitudes`` with the noise on: legged_gym's noise_scales x noise_level
  x obs scale; angular velocity, gravity, joint positions and velocities; none on the command
  and the last action) is added to ``state`` before the env's clip, drawn per env and step from
  ``seed`` (the same draws for every model); the history holds the noisy observations, as in
  training. ``noise_sensors`` (default all of ``NOISE_SENSORS``: ang_vel, gravity, dof_pos,
  dof_vel) picks the sensors that get it; the others' entries of the same draws are dropped,
  so a run with one sensor's noise sees exactly that sensor's noise of the all-sensor run
  (which sensor's noise a policy tolerates, paired).

Terrain
-------
The models' floor is a plane. ``rough_terrain(amplitude)`` is a ``model_edit`` that makes it
uneven ground: every collidable unrotated plane of the worldbody becomes one height field
(heights uniform in +-amplitude on a 0.2 m grid, linear in between, flat within 0.5 m of the
start; the plane's contact parameters kept), the same heights for every robot and command of a
seed. The start height over a height field is measured by ray casts (``mj_geomDistance`` has
no height-field distance), the fall and contact tests read the floor height at the start, so
they hold on ground whose mean height is the start's (as ``rough_terrain``'s).
``slope(degrees)`` makes the floor a ramp rising along +x by turning gravity instead of the
floor (so the start, the height and the tilt tests stay as they are; the policy's gravity
input is the IMU's, the body-frame direction of the turned gravity); the two compose. The
policies never see the ground (no height scan); they train on the flat floor or, with
``env.terrain``, on uneven ground and (``terrain.slope``) on ramps made the same way.

Initial state
-------------
Base level at the model's xy start, the default pose (``q_default``), plus a uniform joint-angle
noise of +-``joint_noise`` (default: the training config's ``init.joint_noise``) drawn per env
index from ``seed`` (the same draws for every command and model: paired comparisons); the base
height is computed from the model itself: default pose, ``mj_kinematics``, then the base is
moved so that the lowest collidable robot point (``mj_geomDistance`` to the floor geoms) is 1 mm
above the floor; zero velocities. ``init_qpos`` / ``init_qvel`` replace the standing qpos /
the zero qvel: [nq] for every env, [num_envs, nq] per env index or [commands, num_envs, nq]
per env (the joint noise is added on top: pass ``joint_noise=0`` to start exactly there).

Metrics (per command; the definitions of mcarl/evaluate.py, ``evaluate.per_env_stats``)
----------------------------------------------------------------------------------------
Fall = base height above the floor below ``min_height`` (0.15 m), tilt of the base z axis above
``max_tilt_deg`` (60 deg), or divergence (non-finite qpos / qvel / action, or a MuJoCo warning
BADQACC / BADQPOS / BADQVEL / BADCTRL: MuJoCo resets such data by itself, so the state after it
is not used); with ``contact_bodies`` (``evaluate`` only; e.g. ``("trunk", "hip")``, what
``mcarl.evaluate``'s MuJoCo C backend passes from the env's ``termination.contact_bodies``) also
a geom of those bodies below the floor: its lowest point (spheres, capsules, cylinders, boxes,
ellipsoids; the env's geometric test, ``envs.contacts.lowest_point_z``) under the floor height,
whatever the geom's collision flags. The bodies are found through the joint map, so any MJCF
works: "trunk" = the free joint's body, "hip" / "thigh" / "calf" = the bodies the four hip /
thigh / calf joints move. A fallen env is no longer stepped. Valid steps = steps t >=
round(settle_seconds / dt) before the fall. Per env: forward speed = mean body-frame vx over
the valid steps (0 if it fell before: it counts as standing), lateral drift = mean body-frame
vy, yaw-rate error = mean |w_z - cmd_wz|, heading change = unwrapped world yaw at the last
valid step minus at the first (deg, + = left). Per command: mean +- std (population) over envs,
fall rate, mean time to fall (s, of the envs that fell; None if none fell), the fall causes
(per env the first of "diverged", "height", "tilt", "contact" whose test fired at the fall
step) and the body-contact rate: the fraction of envs in which a geom of ``watch_bodies``
(default trunk and hips, the env's termination bodies) was below the floor at some policy step
up to and including the fall step (or to the end), whether or not that ends the episode. With
the default ``contact_bodies=()`` a robot dragging a hip or its nose along the floor is not a
fall by the height and tilt rule; the contact rate shows it (bench/robustness.py reports it
beside the fall rate).

Smoothness, what an operator checks before a policy goes on hardware (per env over the same
valid steps, None if fewer than ``SMOOTH_MIN_S`` seconds of them): the PD-target rate = RMS
over steps and the 12 joints of the change of the PD target between policy steps (rad per
step), and the vibration = the fraction of the joint-velocity power (per joint, mean removed)
above ``VIBRATION_HZ`` (10 Hz; a 3 Hz trot and its first two harmonics lie below it, the
policy's 25 Hz Nyquist above). A policy that walks by vibrating scores near 1 (every policy
of runs/long2 ... long_zero did on Mini Cheetah's model: 0.85-0.93), a clean gait below 0.1.
And the torque saturation: the share of the valid time (counted per physics step) that the
most saturated of the 12 motors spends at a bound of its PD actuator's forcerange (the torque
limit sim2sim gives it; a limit a user MJCF sets on the joint, ``actuatorfrcrange``, clamps
after ``actuator_force`` and is not seen), and which joint that is: a gait that asks more than
the motors give, as on a robot whose joints are damped beyond its torque budget. Stepping one
physics step at a time for the count cost nothing measurable (4 robots x 4 commands x 4 envs,
4 s: median 3.62 s against 3.71 s for ``mj_step(nstep=...)``, the same speeds to 1e-4).

Pushes (``push=Push(time_s, speed, angle_deg=None)``): at ``time_s`` the base's horizontal
velocity jumps by ``speed`` m/s, the envs of a command pushed from spread directions (n = 4:
forward, left, back, right) unless ``angle_deg`` fixes one; the metrics are the same (a fall
after the push is a fall; the speeds include the recovery).

Heading hold (``heading_hold=gain``): the deployed stack's outer loop, as an operator runs it:
the policy observes the yaw-rate command plus ``gain * wrap(heading asked for - heading
measured)`` (clipped at +-1 rad/s; the heading from the base quaternion, an IMU's yaw), the
heading asked for being the start heading plus the yaw-rate command times the time. The
metrics still compare with the command given, so a policy's own yaw bias shows without it
and what is left of it with it.

Speed: every env has its own MjData; ``threads`` workers step chunks of envs in a
``ThreadPoolExecutor`` (``mj_step`` releases the GIL). Optional MP4 of one env (``video=``) via
mcarl/render.py (needs EGL or OSMesa; skipped with a message otherwise).

Measured (2 shared CPU cores): 1024 envs x 8 s (bench/robustness.py, 16 cells x 4 robots x 4
commands x 4 envs) in 36-44 s. MJX vs MuJoCo C on the same Go1 model, options and initial
state (tests/test_sim2sim.py): joints within 4e-3 rad and the base within 0.7 mm over 2 s;
without the joints' dry friction (frictionloss) the two agree to 1e-7 rad, with it they part by
~1e-4 rad at each stick-slip transition. The 489-iteration CPU quickstart policy on Go1
(feet-only and full-body contacts, 4 envs at 0 / 0.5 / 1 / 1.5 m/s) fell at the same commands
in both (all envs at 1.5 m/s, about 2 s in) and walked at the same speeds (within 0.02 m/s)
where it did not fall. With the env's action latency pinned at 10 ms and ``latency=0.01``
here, a quickstart policy's (runs/mix05) MJX and MuJoCo C trajectories agree within 0.0044 rad
and 1.3 mm over 2 s; at 0 or 20 ms here they are 0.13-0.15 rad apart.
"""
from __future__ import annotations

import concurrent.futures
import copy
import dataclasses
import functools
import json
import math
import os
import sys
import time
import types
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple

import mujoco
import numpy as np

from mcarl.envs import contacts
from mcarl.systems.specs import JOINTS, LEGS

__all__ = ["sim2sim", "evaluate", "prepare_model", "Sim2SimModel", "Sim2SimResult",
           "CommandStats", "JointRef", "Push", "parse_joint_map", "load_joint_map", "initial_obs",
           "parse_commands", "trace", "LEG_JOINTS", "DEFAULT_COMMANDS", "OPTION_FIELDS",
           "BundlePolicy", "load_bundle"]

LEG_JOINTS: Tuple[str, ...] = tuple(f"{leg}_{j}_joint" for leg in LEGS for j in JOINTS)
DEFAULT_COMMANDS = ((0.0, 0.0, 0.0), (0.5, 0.0, 0.0), (1.0, 0.0, 0.0), (1.5, 0.0, 0.0))
MIN_HEIGHT = 0.15      # m, base height above the floor below which an env has fallen
MAX_TILT_DEG = 60.0    # deg between the base z axis and the world z axis
VIBRATION_HZ = 10.0    # Hz, the joint-velocity power above it is the vibration
SMOOTH_MIN_S = 1.0     # s of valid steps the smoothness and saturation metrics need
CLEARANCE = 1e-3       # m, lowest robot point above the floor at the start
OPTION_FIELDS = ("timestep", "iterations", "ls_iterations", "impratio", "cone")
NOISE_SENSORS = ("ang_vel", "gravity", "dof_pos", "dof_vel")  # ``evaluate(noise_sensors=...)``
CONTACT_BODIES = ("trunk", "hip", "thigh", "calf")  # ``evaluate(contact_bodies=...)``
WATCH_BODIES = ("trunk", "hip")  # ``evaluate(watch_bodies=...)`` default: the env's termination
FALL_CAUSES = ("diverged", "height", "tilt", "contact")  # the order the fall tests are read in
PD_PREFIX = "mcarl_pd_"
_HIP_MASK = np.array([1.0, 0.0, 0.0] * 4, np.float32)


def action_scales(ctrl_vecs) -> np.ndarray:
    """Per-joint rad per action unit [..., 12] (float32) of control vectors [..., 8]:
    action_scale, times hip_scale on the hip joints (the env's PD-target rule)."""
    c = np.asarray(ctrl_vecs, np.float32)
    return c[..., 2:3] * (1.0 + _HIP_MASK * (c[..., 3:4] - 1.0))


def low_pass(a, last_a, alpha: float) -> np.ndarray:
    """The env's action filter (joystick.py, ``action_filter``): alpha * a + (1 - alpha) *
    last_a in float32, ``a`` itself when alpha is 1."""
    if alpha >= 1.0:
        return a
    return (alpha * np.asarray(a, np.float32) + (1.0 - alpha) * np.asarray(last_a, np.float32)
            ).astype(np.float32)


_BAD_WARNINGS = tuple(int(w) for w in (
    mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_BADCTRL))
_CONES = {"pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL, "elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC}

# --------------------------------------------------------------------------------------------
# Joint map


@dataclasses.dataclass(frozen=True)
class JointRef:
    """One policy joint in the model: model angle = ``sign`` * policy angle + ``offset``."""

    name: str
    sign: float = 1.0
    offset: float = 0.0


def load_joint_map(path: str) -> Dict[str, Any]:
    """A joint map from a JSON or YAML file (``.json``, ``.yaml``, ``.yml``)."""
    with open(path) as f:
        text = f.read()
    if path.lower().endswith((".yaml", ".yml")):
        import yaml

        data = yaml.safe_load(text)
    else:
        data = json.loads(text)
    if not isinstance(data, dict):
        raise ValueError(f"joint map {path!r}: expected a mapping of joint names, got "
                         f"{type(data).__name__}")
    return data


def _joint_ref(ours: str, v) -> JointRef:
    if isinstance(v, str):
        v = v.strip()
        if v.startswith("-"):
            return JointRef(v[1:].strip(), -1.0)
        return JointRef(v.lstrip("+").strip())
    if isinstance(v, Mapping):
        unknown = set(v) - {"name", "sign", "offset"}
        if "name" not in v or unknown:
            raise ValueError(f"joint_map[{ours!r}]: a dict needs 'name' (and optionally 'sign', "
                             f"'offset'); got keys {sorted(v)}")
        sign = float(v.get("sign", 1.0))
        if sign not in (1.0, -1.0):
            raise ValueError(f"joint_map[{ours!r}]: sign must be +1 or -1, got {sign}")
        offset = float(v.get("offset", 0.0))
        if not math.isfinite(offset):
            raise ValueError(f"joint_map[{ours!r}]: offset must be finite, got {offset}")
        return JointRef(str(v["name"]), sign, offset)
    if isinstance(v, JointRef):
        return v
    raise ValueError(f"joint_map[{ours!r}]: expected a joint name, '-name' or a dict "
                     f"{{name, sign, offset}}; got {v!r}")


def parse_joint_map(joint_map=None) -> Tuple[JointRef, ...]:
    """The 12 ``JointRef`` of the policy's joints (``LEG_JOINTS`` order) from a joint map: None
    (the default names), a dict (see the module docstring) or a JSON / YAML file path."""
    if joint_map is None:
        joint_map = {}
    elif isinstance(joint_map, (str, os.PathLike)):
        joint_map = load_joint_map(os.fspath(joint_map))
    if not isinstance(joint_map, Mapping):
        raise ValueError(f"joint_map must be None, a dict or a file path; got "
                         f"{type(joint_map).__name__}")
    unknown = sorted(set(joint_map) - set(LEG_JOINTS))
    if unknown:
        raise ValueError(f"joint_map: unknown policy joints {unknown}; the keys must be among "
                         f"{LEG_JOINTS}")
    return tuple(_joint_ref(j, joint_map[j]) if j in joint_map else JointRef(j)
                 for j in LEG_JOINTS)


# --------------------------------------------------------------------------------------------
# Model


@dataclasses.dataclass(eq=False)
class Sim2SimModel:
    """A compiled model with the policy's PD actuators and everything needed to drive it."""

    name: str
    robot: str                 # the policy convention (default pose, robot_id, vectors)
    source: str                # "mcarl:<robot> (collisions=...)" or the MJCF path / "<string>"
    spec: Any                  # the edited mujoco.MjSpec (for rendering)
    model: mujoco.MjModel
    joints: Tuple[JointRef, ...]
    qpos_adr: np.ndarray       # [12] model qpos address of each policy joint
    dof_adr: np.ndarray        # [12]
    signs: np.ndarray          # [12]
    offsets: np.ndarray        # [12]
    actuators: np.ndarray      # [12] actuator ids (policy joint order)
    base_body: int
    free_qpos: int             # qpos address of the free joint (pos 3, quat 4)
    free_dof: int              # dof address (linear velocity 3 world, angular 3 local)
    morph: np.ndarray          # [14] what the policy observes (raw)
    ctrl: np.ndarray           # [8] gains / scales / limits used and observed (raw)
    q_default: np.ndarray      # [12] default pose, policy convention
    standing_qpos: np.ndarray  # [nq]
    floor_z: float             # floor height under the standing robot
    # body kind ("trunk", "hip", "thigh", "calf") -> ((geom type, geom ids), ...): the
    # primitive geoms of those bodies, for ``evaluate(contact_bodies=...)``
    body_geoms: Mapping[str, Tuple[Tuple[int, np.ndarray], ...]] = dataclasses.field(
        default_factory=dict)

    def substeps(self, policy_dt: float) -> int:
        """Physics steps per policy step (ValueError unless an integer within 1e-6)."""
        ts = float(self.model.opt.timestep)
        n = policy_dt / ts
        if abs(n - round(n)) > 1e-6 or round(n) < 1:
            raise ValueError(f"{self.name}: the policy step {policy_dt} s is not an integer "
                             f"multiple of the model timestep {ts} s ({n:.6g} steps)")
        return int(round(n))

    def joint_qpos(self, q12) -> np.ndarray:
        """Model joint angles of policy-convention angles ``q12`` [..., 12]."""
        return self.signs * np.asarray(q12, np.float64) + self.offsets

    def options(self) -> Dict[str, Any]:
        o = self.model.opt
        def enum(kind, v):  # mjtCone.mjCONE_ELLIPTIC -> "elliptic"
            return kind(int(v)).name.split("_", 1)[1].lower()

        return dict(timestep=float(o.timestep), integrator=enum(mujoco.mjtIntegrator, o.integrator),
                    solver=enum(mujoco.mjtSolver, o.solver), iterations=int(o.iterations),
                    ls_iterations=int(o.ls_iterations), cone=enum(mujoco.mjtCone, o.cone),
                    impratio=float(o.impratio))


def _option_overrides(options) -> Dict[str, Any]:
    if options is None:
        return {}
    from mcarl.systems.mjcf import SimOptions

    if isinstance(options, SimOptions):
        d = dataclasses.asdict(options)
        d.pop("floor_friction")
        return d
    if not isinstance(options, Mapping):
        raise ValueError(f"options must be None, a SimOptions or a dict of {OPTION_FIELDS}; got "
                         f"{type(options).__name__}")
    unknown = sorted(set(options) - set(OPTION_FIELDS))
    if unknown:
        raise ValueError(f"options: unknown fields {unknown}; allowed {OPTION_FIELDS}")
    d = dict(options)
    if "cone" in d and d["cone"] not in _CONES:
        raise ValueError(f"options.cone must be one of {tuple(_CONES)}, got {d['cone']!r}")
    if "timestep" in d and not float(d["timestep"]) > 0:
        raise ValueError(f"options.timestep must be > 0, got {d['timestep']!r}")
    return d


def _set_options(spec, opts: Mapping[str, Any]) -> None:
    o = spec.option
    for k, v in opts.items():
        if k == "cone":
            o.cone = int(_CONES[v])
        elif k in ("iterations", "ls_iterations"):
            setattr(o, k, int(v))
        else:
            setattr(o, k, float(v))


def _load_spec(mjcf) -> Tuple[Any, str]:
    if isinstance(mjcf, mujoco.MjSpec):
        return mjcf.copy(), "<MjSpec>"
    if isinstance(mjcf, os.PathLike) or (isinstance(mjcf, str) and "<" not in mjcf):
        path = os.fspath(mjcf)
        if not os.path.isfile(path):
            raise ValueError(f"mjcf: no such file {path!r}")
        return mujoco.MjSpec.from_file(path), path
    if isinstance(mjcf, str):
        return mujoco.MjSpec.from_string(mjcf), "<string>"
    raise ValueError(f"mjcf must be a path, an MJCF string or a mujoco.MjSpec; got "
                     f"{type(mjcf).__name__}")


def _strip_actuators(spec) -> None:
    """Delete the model's actuators, the sensors that read actuators and the keyframes (the
    start state is computed here; a keyframe's ctrl would not fit the new actuators)."""
    for s in list(spec.sensors):
        if int(s.objtype) == int(mujoco.mjtObj.mjOBJ_ACTUATOR):
            spec.delete(s)
    for a in list(spec.actuators):
        spec.delete(a)
    for k in list(spec.keys):
        spec.delete(k)


def _joint_names(m, types_) -> List[str]:
    return [m.joint(i).name for i in range(m.njnt) if int(m.jnt_type[i]) in types_]


def _check_joints(m, refs: Sequence[JointRef], label: str) -> Tuple[int, np.ndarray]:
    """(free joint id, [12] model joint ids) or a ValueError naming what is wrong."""
    HINGE = int(mujoco.mjtJoint.mjJNT_HINGE)
    FREE = int(mujoco.mjtJoint.mjJNT_FREE)
    hinges = _joint_names(m, (HINGE,))
    free = [i for i in range(m.njnt) if int(m.jnt_type[i]) == FREE]
    if len(free) != 1:
        raise ValueError(f"{label}: needs exactly one free joint (the floating base); found "
                         f"{len(free)}")
    ids, missing, not_hinge = [], [], []
    for ours, ref in zip(LEG_JOINTS, refs):
        i = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, ref.name)
        if i < 0:
            missing.append(ours if ref.name == ours else f"{ours} -> {ref.name}")
        elif int(m.jnt_type[i]) != HINGE:
            not_hinge.append(f"{ours} -> {ref.name}")
        ids.append(i)
    if missing:
        raise ValueError(
            f"{label}: cannot map the policy joints {missing} (no such joint in the model). "
            f"The model has {len(hinges)} hinge joints (the policy drives 12): {hinges}. Pass "
            f"joint_map={{policy joint: model joint}} (see mcarl.sim2sim.LEG_JOINTS)")
    if not_hinge:
        raise ValueError(f"{label}: mapped joints are not hinge joints: {not_hinge}")
    if len(set(ids)) != 12:
        dup = sorted({refs[k].name for k, i in enumerate(ids) if ids.count(i) > 1})
        raise ValueError(f"{label}: 12 distinct hinge joints needed, the joint map gives "
                         f"{len(set(ids))} (several policy joints on {dup})")
    others = [m.joint(i).name for i in range(m.njnt) if i not in ids and i != free[0]]
    if others:
        raise ValueError(f"{label}: joints besides the free joint and the 12 mapped leg joints "
                         f"are not supported: {others}; the model has {len(hinges)} hinge "
                         f"joints: {hinges}")
    return free[0], np.asarray(ids)


def _contact_geoms(m, base_body: int):
    """(floor geoms, robot geoms that can touch one of them) of a compiled model."""
    root = int(m.body_rootid[base_body])
    world = [g for g in range(m.ngeom) if int(m.body_weldid[m.geom_bodyid[g]]) == 0
             and (m.geom_contype[g] or m.geom_conaffinity[g])]
    robot = [g for g in range(m.ngeom) if int(m.body_rootid[m.geom_bodyid[g]]) == root]
    pairs = {(int(a), int(b)) for a, b in zip(m.pair_geom1, m.pair_geom2)}

    def touch(f, r):
        filt = (m.geom_contype[f] & m.geom_conaffinity[r]) | (m.geom_contype[r] &
                                                              m.geom_conaffinity[f])
        return bool(filt) or (f, r) in pairs or (r, f) in pairs

    floors = [f for f in world if any(touch(f, r) for r in robot)]
    feet = [r for r in robot if any(touch(f, r) for f in floors)]
    return floors, feet


def _body_geoms(m, base_body: int, jids) -> Dict[str, Tuple[Tuple[int, np.ndarray], ...]]:
    """Per body kind (``CONTACT_BODIES``), the primitive geoms of its bodies grouped by type:
    "trunk" the free joint's body, "hip" / "thigh" / "calf" the bodies of the 4 legs' joints
    of that kind (``jids`` in ``LEG_JOINTS`` order)."""
    out = {}
    for kind in CONTACT_BODIES:
        bodies = ({base_body} if kind == "trunk" else
                  {int(m.jnt_bodyid[j]) for j in jids[CONTACT_BODIES.index(kind) - 1::3]})
        groups: Dict[int, List[int]] = {}
        for g in range(m.ngeom):
            t = int(m.geom_type[g])
            if int(m.geom_bodyid[g]) in bodies and t in contacts.SUPPORTED_GEOMS:
                groups.setdefault(t, []).append(g)
        out[kind] = tuple((t, np.asarray(ids)) for t, ids in sorted(groups.items()))
    return out


def _standing_qpos(m, free_qpos: int, qadr, q_joint, floors, feet, label):
    """Level base at the model's xy start, joints ``q_joint``, lowest robot point 1 mm above
    the floor (``mj_geomDistance``; plane floors only where the model has any)."""
    d = mujoco.MjData(m)
    qpos = m.qpos0.copy()
    qpos[free_qpos + 3:free_qpos + 7] = (1.0, 0.0, 0.0, 0.0)
    qpos[qadr] = q_joint
    planes = [f for f in floors if int(m.geom_type[f]) == int(mujoco.mjtGeom.mjGEOM_PLANE)]
    floors = planes or floors
    if not planes and any(int(m.geom_type[f]) == int(mujoco.mjtGeom.mjGEOM_HFIELD)
                          for f in floors):
        return _standing_qpos_hfield(m, d, qpos, free_qpos, floors, feet, label)
    fromto = np.zeros(6)
    floor_z = 0.0
    qpos[free_qpos + 2] += float(m.stat.extent)  # start clear of the floor
    for _ in range(2):  # exact for planes in one pass; a second pass refines other floors
        d.qpos[:] = qpos
        mujoco.mj_kinematics(m, d)
        best = math.inf
        for f in floors:
            for g in feet:
                dist = mujoco.mj_geomDistance(m, d, f, g, 10.0 * float(m.stat.extent) + 10.0,
                                              fromto)
                if dist < best:
                    best, floor_z = dist, float(fromto[2])
        if not math.isfinite(best):
            raise ValueError(f"{label}: cannot compute the standing height (no distance between "
                             "the robot's collision geoms and the floor)")
        qpos[free_qpos + 2] += CLEARANCE - best
    return qpos, floor_z


def _standing_qpos_hfield(m, d, qpos, free_qpos: int, floors, feet, label):
    """``_standing_qpos`` over a height field (``mj_geomDistance`` does not measure distances
    to one): the gap of each robot geom (of ``contacts.SUPPORTED_GEOMS``) is its lowest point
    (``contacts.lowest_point_z``) minus the floor's height straight below it (a ray cast on
    the floor geoms); exact on level ground under the feet, as the start of
    ``rough_terrain``."""
    geoms = [g for g in feet if int(m.geom_type[g]) in contacts.SUPPORTED_GEOMS]
    if not geoms:
        raise ValueError(f"{label}: cannot compute the standing height over a height field (no "
                         "sphere, capsule, cylinder, box or ellipsoid among the robot's "
                         "collision geoms)")
    d.qpos[:] = qpos
    mujoco.mj_kinematics(m, d)
    top = float(np.max(d.geom_xpos[geoms, 2])) + 1.0
    down = np.array([0.0, 0.0, -1.0])
    best, floor_z = math.inf, 0.0
    for g in geoms:
        low = float(contacts.lowest_point_z(d.geom_xpos[g], d.geom_xmat[g].reshape(3, 3),
                                            m.geom_size[g], int(m.geom_type[g]), xp=np))
        pnt = np.array([d.geom_xpos[g, 0], d.geom_xpos[g, 1], top])
        hits = [h for h in (_ray_geom(m, d, f, pnt, down) for f in floors) if h >= 0]
        if hits and low - (top - min(hits)) < best:
            floor_z = top - min(hits)
            best = low - floor_z
    if not math.isfinite(best):
        raise ValueError(f"{label}: cannot compute the standing height (the floor is not below "
                         "the robot)")
    qpos = qpos.copy()
    qpos[free_qpos + 2] += CLEARANCE - best
    return qpos, floor_z


def _ray_geom(m, d, g: int, pnt, vec) -> float:
    """Distance along ``vec`` from ``pnt`` to geom ``g`` (-1: no hit)."""
    t = int(m.geom_type[g])
    if t == int(mujoco.mjtGeom.mjGEOM_HFIELD):
        return float(mujoco.mj_rayHfield(m, d, g, pnt, vec))
    if t == int(mujoco.mjtGeom.mjGEOM_MESH):
        return float(mujoco.mj_rayMesh(m, d, g, pnt, vec))
    return float(mujoco.mju_rayGeom(d.geom_xpos[g], d.geom_xmat[g], m.geom_size[g], pnt, vec,
                                    t))


def prepare_model(robot: str = "go1", *, mjcf=None, joint_map=None, morph=None, ctrl=None,
                  options=None, collisions: str = "all", frictionloss: bool = True,
                  model_edit: Optional[Callable[[Any], Any]] = None,
                  name: Optional[str] = None) -> Sim2SimModel:
    """Build the MuJoCo C model the policy runs on (see the module docstring).

    Args:
      robot: the policy's robot convention (go1 | go2 | a1 | mini_cheetah): default pose,
        robot_id and the true morph / ctrl vectors; with ``mjcf=None`` also the model.
      mjcf: None (the project's model of ``robot``), a path, an MJCF string or an MjSpec.
      joint_map: see ``parse_joint_map`` (ignored names keep the policy's names).
      morph, ctrl: vectors (14 / 8, SI) observed by the policy; ``ctrl`` also sets the PD gains,
        motor strength and torque limits; ``morph`` edits the project's model (not a user MJCF).
      options: a ``SimOptions`` or a dict of ``OPTION_FIELDS`` (timestep, iterations,
        ls_iterations, impratio, cone).
      collisions: "all" or "feet" (the project's model only).
      frictionloss: the project's model only: write the spec's joint dry friction (default:
        the vendor-grade joint model, whatever the training env had).
      model_edit: ``f(spec)`` applied to the ``MjSpec`` after the PD actuators are added and
        before the compile (may return a replacement spec).
    """
    from mcarl import systems
    from mcarl.systems import morphology

    spec_r = systems.get_spec(robot)
    m_true, c_true = morphology.robot_vectors(spec_r)
    mv = m_true if morph is None else morphology.check_vector(morph, "morph")
    cv = c_true if ctrl is None else morphology.check_vector(ctrl, "ctrl")
    opts = _option_overrides(options)
    if mjcf is None:
        from mcarl.systems.mjcf import SimOptions

        sim_opt = SimOptions(**opts) if opts else None
        spec = mujoco.MjSpec.from_string(systems.to_mjcf(spec_r, morph, ctrl, collisions,
                                                         frictionloss=frictionloss,
                                                         options=sim_opt))
        source = f"mcarl:{spec_r.name} (collisions={collisions}" + (
            ")" if frictionloss else ", no joint frictionloss)")
    else:
        spec, source = _load_spec(mjcf)
        _set_options(spec, opts)
    label = name or (spec_r.name if mjcf is None else source)
    refs = parse_joint_map(joint_map)
    _strip_actuators(spec)

    # validate on the model without actuators, before anything else is built
    probe = spec.compile()
    free, jids = _check_joints(probe, refs, label)
    floors, feet = _contact_geoms(probe, int(probe.jnt_bodyid[free]))
    if not floors or not feet:
        raise ValueError(f"{label}: no floor: no collidable geom at world level (e.g. a plane "
                         "with contype/conaffinity matching the robot's geoms) that the robot "
                         "can touch")

    gain = cv[0] * cv[4]
    bias_q, bias_qd = -cv[0] * cv[4], -cv[1] * cv[4]
    for k, (leg_joint, ref) in enumerate(zip(LEG_JOINTS, refs)):
        tau = float(cv[5 + k % 3])
        spec.add_actuator(
            name=PD_PREFIX + leg_joint[:-len("_joint")], target=ref.name,
            trntype=mujoco.mjtTrn.mjTRN_JOINT, dyntype=mujoco.mjtDyn.mjDYN_NONE,
            gaintype=mujoco.mjtGain.mjGAIN_FIXED, biastype=mujoco.mjtBias.mjBIAS_AFFINE,
            gainprm=[gain] + [0.0] * 9, biasprm=[0.0, bias_q, bias_qd] + [0.0] * 7,
            gear=[1.0, 0, 0, 0, 0, 0], ctrllimited=mujoco.mjtLimited.mjLIMITED_FALSE,
            actlimited=mujoco.mjtLimited.mjLIMITED_FALSE,
            forcelimited=mujoco.mjtLimited.mjLIMITED_TRUE, forcerange=[-tau, tau])
    if model_edit is not None:
        out = model_edit(spec)
        spec = spec if out is None else out
    m = spec.compile()
    free, jids = _check_joints(m, refs, label)  # a model_edit may have broken it
    base = int(m.jnt_bodyid[free])
    floors, feet = _contact_geoms(m, base)
    if not floors or not feet:
        raise ValueError(f"{label}: no floor after model_edit")
    acts = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR,
                                       PD_PREFIX + j[:-len("_joint")]) for j in LEG_JOINTS])
    signs = np.array([r.sign for r in refs])
    offsets = np.array([r.offset for r in refs])
    q_default = np.asarray(spec_r.default_qpos(), np.float64)
    qadr = m.jnt_qposadr[jids].astype(int)
    fq = int(m.jnt_qposadr[free])
    qpos, floor_z = _standing_qpos(m, fq, qadr, signs * q_default + offsets, floors, feet, label)
    return Sim2SimModel(
        name=label, robot=spec_r.name, source=source, spec=spec, model=m, joints=refs,
        qpos_adr=qadr, dof_adr=m.jnt_dofadr[jids].astype(int), signs=signs, offsets=offsets,
        actuators=acts, base_body=base, free_qpos=fq, free_dof=int(m.jnt_dofadr[free]),
        morph=np.asarray(mv, np.float64), ctrl=np.asarray(cv, np.float64), q_default=q_default,
        standing_qpos=qpos, floor_z=floor_z, body_geoms=_body_geoms(m, base, jids))


def rough_terrain(amplitude: float, *, spacing: float = 0.2, half_size: float = 15.0,
                  flat_half_width: float = 0.5, seed: int = 0) -> Callable[[Any], None]:
    """A ``model_edit`` that turns the model's floor into uneven ground (module docstring,
    "Terrain"): every collidable unrotated plane of the worldbody becomes one height field over
    [-half_size, half_size]^2 (beyond it there is no floor: a robot walking off falls) holding
    the ground of ``mcarl.envs.terrain`` (heights uniform in [-amplitude, +amplitude] m on a
    lattice of ``spacing`` m, linear between the lattice points
    as MuJoCo interpolates a height field, flat within ``flat_half_width`` m of the origin in
    x and y, where the robot starts), the ground ``env.terrain`` trains on, drawn from
    ``seed``. The plane's friction, priority, solref / solimp and collision flags stay. The
    same arguments give the same ground, for every robot, command and policy.

    legged_gym's rough terrain draws heights in +-5 cm (``random_uniform_terrain``,
    min_height -0.05, max_height 0.05, downsampled_scale 0.2: a 0.2 m grid, as here)."""
    from mcarl.envs import terrain

    if not (math.isfinite(amplitude) and amplitude > 0):
        raise ValueError(f"rough_terrain: amplitude must be > 0 m, got {amplitude}")
    for name, v in (("spacing", spacing), ("half_size", half_size)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"rough_terrain: {name} must be > 0 m, got {v}")
    if not 0 <= flat_half_width < half_size:
        raise ValueError(f"rough_terrain: flat_half_width must lie in [0, half_size = "
                         f"{half_size}) m, got {flat_half_width}")
    half_size = spacing * round(half_size / spacing)
    n, data, elevation, z0 = terrain.hfield_window(half_size, seed, amplitude, spacing,
                                                   flat_half_width)

    def edit(spec):
        planes = [g for g in spec.worldbody.geoms if g.type == mujoco.mjtGeom.mjGEOM_PLANE
                  and (g.contype or g.conaffinity) and _level(g)]
        if not planes:
            raise ValueError("rough_terrain: the model has no collidable level plane at world "
                             "level (an unrotated plane geom of the worldbody) to replace")
        name = "mcarl_rough_terrain"
        # size: x / y half-extents, elevation range, base depth below the lowest point
        spec.add_hfield(name=name, size=[half_size, half_size, elevation, 0.1],
                        nrow=n, ncol=n, userdata=data.tolist())
        for g in planes:
            g.type = mujoco.mjtGeom.mjGEOM_HFIELD
            g.hfieldname = name
            pos = np.array(g.pos, np.float64)
            pos[:2] = 0.0  # the window is centred on the lattice's origin
            pos[2] += z0  # data 0 .. 1 -> heights -amplitude .. +amplitude
            g.pos = pos
    return edit


def slope(degrees: float) -> Callable[[Any], None]:
    """A ``model_edit`` that makes the floor a ramp of ``degrees`` rising along the world's +x
    axis (the direction the robots start facing): > 0 uphill, < 0 downhill. The floor stays
    where it is and gravity is turned instead, by ``degrees`` about the world y axis
    (``opt.gravity`` = |g| (-sin a, 0, -cos a)): the same physics as a ramp under upright
    gravity, with the floor's geometry, the standing start and the height and tilt tests (both
    against the floor) unchanged. The policy's gravity input is the IMU's, the body-frame
    direction of that gravity, so the robot feels the ramp as it would on hardware. A robot
    whose heading drifts by psi meets the ramp's gradient at cos(psi) of it, as on a real ramp.
    It composes with ``rough_terrain`` (uneven ground on the ramp).

    legged_gym's slope terrain rises to 0.4 rad (23 deg) over its curriculum; a 10 % grade
    (5.7 deg) is a typical wheelchair-ramp limit."""
    if not (math.isfinite(degrees) and abs(degrees) < 45.0):
        raise ValueError(f"slope: degrees must lie in (-45, 45), got {degrees}")
    a = math.radians(degrees)

    def edit(spec):
        g = float(np.linalg.norm(np.asarray(spec.option.gravity, np.float64)))
        if g == 0.0:
            raise ValueError("slope: the model has no gravity (option gravity 0 0 0) to turn")
        spec.option.gravity = [-g * math.sin(a), 0.0, -g * math.cos(a)]
    return edit


def _level(g) -> bool:
    """An MjSpec geom's orientation is the identity (its z axis the world's); given as a
    quaternion (MJCF's default): a plane oriented by euler / axisangle / zaxis is not
    replaced."""
    return (g.alt.type == mujoco.mjtOrientation.mjORIENTATION_QUAT
            and abs(abs(float(np.asarray(g.quat)[0])) - 1.0) < 1e-9)


# --------------------------------------------------------------------------------------------
# Policy side: observations and actions (the env's functions, jitted once)


@functools.lru_cache(maxsize=8)
def _policy_step_fn(obs_json: str, history_len: int, gait_offsets: Optional[Tuple[float, ...]]):
    """jit(fn(policy, raw, history, first, phase, fixed, noise) -> (obs, action)) for a batch
    [N]; ``noise`` [N, 45] is added to the state observation before its clip."""
    import jax
    import jax.numpy as jnp

    from mcarl.api import config_from_dict
    from mcarl.envs import observations as obslib

    obs_cfg = config_from_dict(json.loads(obs_json))
    no_noise = np.zeros(obslib.STATE_SIZE, np.float32)

    def state(w, g, c, q, qd, a):
        return obslib.state_obs(w, g, c, q, qd, a, obs_cfg, no_noise, None)

    def fn(policy, raw, history, first, phase, fixed, noise):
        s = jax.vmap(state)(raw["w_base"], raw["gravity"], raw["command"], raw["q_rel"],
                            raw["qdot"], raw["last_action"])
        # noise [N, 45] (zeros: none): added before the clip, as observations.state_obs does
        # (the clip at obs.clip = 100 leaves every noiseless entry as it is)
        s = jnp.clip(s + noise, -obs_cfg.clip, obs_cfg.clip)
        init = jax.vmap(lambda x: obslib.history_init(x, history_len))(s)
        hist = jnp.where(first, init, jax.vmap(obslib.history_push)(history, s))
        obs = dict(fixed, state=s, history=hist)
        if gait_offsets is not None:
            ph = jnp.mod(phase[:, None] + jnp.asarray(gait_offsets, jnp.float32), 1.0)
            obs["clock"] = jnp.sin(2.0 * jnp.pi * ph)
        return obs, policy.apply(obs)

    return jax.jit(fn)


class _PolicyIO:
    """The training env config's view of the policy: dt, history, clock, scaling, vectors."""

    def __init__(self, policy):
        from mcarl.api import _jsonable
        from mcarl.envs import observations as obslib

        if not (hasattr(policy, "apply") and hasattr(policy, "spec")
                and hasattr(policy, "config")):
            raise ValueError(f"policy must be a mcarl Policy (mcarl.load_policy); got "
                             f"{type(policy).__name__}")
        if "privileged" in policy.spec.used_keys:
            raise ValueError("sim2sim runs the deployed student path; this policy reads the "
                             "privileged env factors (load it with policy_path='student')")
        self.policy = policy
        cfg = policy.config.env
        self.cfg = cfg
        self.dt = float(cfg.sim_dt) * int(cfg.decimation)
        self.history_len = int(cfg.history_len)
        self.state_size = obslib.STATE_SIZE
        want = dict(policy.spec.obs_shapes).get("history")
        if want is not None and want[0] != self.history_len:
            raise ValueError(f"policy: config history_len {self.history_len} != the network's "
                             f"{want[0]}")
        self.clip_actions = float(cfg.clip_actions)
        self.action_filter = float(cfg.get("action_filter", 1.0))
        self.gait_frequency = float(cfg.gait.frequency)
        offsets = (tuple(float(o) for o in cfg.gait.offsets) if self.gait_frequency > 0
                   else None)
        self.fn = _policy_step_fn(json.dumps(_jsonable(cfg.obs.to_dict()), sort_keys=True),
                                  self.history_len, offsets)
        # the training noise amplitudes (as if obs.add_noise): obs_noise k scales them
        obs_on = copy.deepcopy(cfg.obs)
        obs_on.add_noise = True
        self.noise_amp = obslib.noise_amplitudes(obs_on)
        self.no_noise = (f"the policy's training config has no noise to scale (obs.noise_level"
                         f" = {cfg.obs.noise_level})")
        self.joint_noise = float(cfg.init.joint_noise)
        self.step = int(policy.step)
        self.label = None

    def applied(self, a, last_a) -> np.ndarray:
        """The applied actions [N, 12] of the clipped ones (``low_pass`` with the env config's
        ``action_filter``)."""
        return low_pass(a, last_a, self.action_filter)

    def targets(self, B: "_Batch", a) -> np.ndarray:
        """PD targets [N, 12] (policy convention) of the applied actions: the spec's default
        pose and action scales of each env's model."""
        return B.q_default + B.scale * a

    def fixed_obs(self, morphs, ctrls, robots) -> Dict[str, np.ndarray]:
        """morph / ctrl (normalised with the training preset) and robot_id of each env."""
        from mcarl.envs.config import ROBOTS
        from mcarl.systems import morphology

        r = morphology.ranges(self.cfg.morph_preset)
        ids = np.zeros((len(robots), len(ROBOTS)), np.float32)
        ids[np.arange(len(robots)), [ROBOTS.index(rb) for rb in robots]] = 1.0
        return dict(
            morph=np.asarray(morphology.normalise(np.asarray(morphs, np.float32), r.morph_low,
                                                  r.morph_high), np.float32),
            ctrl=np.asarray(morphology.normalise(np.asarray(ctrls, np.float32), r.ctrl_low,
                                                 r.ctrl_high), np.float32),
            robot_id=ids)


class BundlePolicy:
    """A deploy bundle (``mcarl.export_policy`` / launch/export.py) as a sim2sim policy.

    The bundle's own ``controller.py`` (the NumPy controller copied into it at export) is
    imported from the bundle directory and steps every env, with the bundle's weights,
    normaliser, scales, default pose and clock: what runs on the robot is what runs here, so a
    bundle that was damaged or edited after export shows it in MuJoCo C (``deploy.check`` only
    replays the readings recorded at export). ``robot``, ``morph`` and ``ctrl`` (the manifest's
    vectors, MORPH_FIELDS / CTRL_FIELDS order) build the model with the bundle's PD gains and
    limits; ``step`` is the checkpoint the bundle came from. Loading executes the bundle's
    controller.py: run only bundles you trust."""

    def __init__(self, path: str):
        import importlib.util

        from mcarl.systems import morphology

        path = os.fspath(path)
        code = os.path.join(path, "controller.py")
        if not os.path.isfile(code):
            raise ValueError(f"bundle {path!r}: no controller.py (not an mcarl deploy bundle; "
                             "make one with launch/export.py)")
        name = f"mcarl_bundle_controller_{abs(hash(os.path.abspath(path)))}"
        spec = importlib.util.spec_from_file_location(name, code)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        self.path, self.controller = path, mod
        self.bundle = mod.load(path)  # ValueError on another format or missing arrays
        man = self.bundle.manifest
        try:
            self.robot = str(man["robot"])
            vec = man["vectors"]
            self.morph = np.array([vec["morph"][f] for f in morphology.MORPH_FIELDS])
            self.ctrl = np.array([vec["ctrl"][f] for f in morphology.CTRL_FIELDS])
            self.step = int(man["source"]["checkpoint_step"])
            self.io = _BundleIO(self)  # reads the manifest's noise, layout and scales
        except (KeyError, TypeError) as err:
            raise ValueError(f"bundle {path!r}: policy.json lacks {err}") from None
        # one step at a standing reading: a damaged bundle (weights of the wrong shape, NaN
        # weights) fails here, by name, not as falls in every env of a rollout
        b = self.bundle
        try:
            _, a, _ = mod.step(b, mod.reset(b), np.zeros(3), np.array([0.0, 0.0, -1.0]),
                               b.q_default, np.zeros(12), np.zeros(3))
        except Exception as err:
            raise ValueError(f"bundle {path!r}: its controller fails on a standing reading "
                             f"({type(err).__name__}: {err})") from None
        if np.shape(a) != (12,):
            raise ValueError(f"bundle {path!r}: its controller returns an action of shape "
                             f"{np.shape(a)}, not (12,)")

    def __repr__(self):
        return f"BundlePolicy({self.path!r}, robot={self.robot!r}, step={self.step})"

    def model_kwargs(self, robot: Optional[str] = None, morph=None, ctrl=None) -> Dict[str, Any]:
        """``prepare_model``'s robot / morph / ctrl for this bundle: its robot (another one is a
        ValueError) and its vectors unless given."""
        if robot is not None and robot != self.robot:
            raise ValueError(f"robot: {robot!r}, but the bundle {self.path!r} is "
                             f"{self.robot!r}'s (its default pose, gains and vectors); omit "
                             "robot or export a bundle for that robot")
        return dict(robot=self.robot, morph=self.morph if morph is None else morph,
                    ctrl=self.ctrl if ctrl is None else ctrl)


def load_bundle(path: str) -> BundlePolicy:
    """A deploy bundle directory as a sim2sim policy (``BundlePolicy``)."""
    return BundlePolicy(path)


class _BundleIO:
    """The bundle's view for ``evaluate``: its manifest's timing, clock, noise and clip, and its
    controller's ``step`` per env (the carry of each env is its ``ControllerState``; the
    "history" entry ``fn`` hands back is the list of them)."""

    def __init__(self, bp: BundlePolicy):
        b = bp.bundle
        man = b.manifest
        self.policy, self.ctl, self.bundle = bp, bp.controller, b
        self.dt = float(b.dt)
        self.history_len = int(b.history_len)
        self.state_size = int(bp.controller.STATE_SIZE)
        self.clip_actions = float(man["control"]["clip_actions"])
        clock = man["observation"].get("clock")
        self.gait_frequency = float(clock["frequency"]) if clock else 0.0
        # the bundle's sensor noise (training's half-widths, sensor units) in state-observation
        # units, as _PolicyIO.noise_amp; evaluate's draws are divided back into sensor units
        hw = man["training"]["sensor_noise_half_width"]
        sc = man["observation"]["scales"]
        lay = {k: slice(*v) for k, v in man["observation"]["state_layout"].items()}
        self.sensor_scale = np.ones(self.state_size, np.float32)
        self.noise_amp = np.zeros(self.state_size, np.float32)
        for k, h, scale in (("ang_vel", "ang_vel_rad_s", sc["ang_vel"]),
                            ("gravity", "gravity", 1.0),
                            ("dof_pos", "dof_pos_rad", sc["dof_pos"]),
                            ("dof_vel", "dof_vel_rad_s", sc["dof_vel"])):
            self.sensor_scale[lay[k]] = scale
            self.noise_amp[lay[k]] = float(hw[h]) * scale
        self.lay = lay
        self.no_noise = ("the bundle's training had no sensor noise to scale (policy.json "
                         "training.sensor_noise_half_width is 0)")
        from mcarl.envs.config import default_config

        self.joint_noise = float(man["training"].get("init_joint_noise",
                                                     default_config().init.joint_noise))
        self.step = bp.step
        self.label = os.path.abspath(bp.path)

    def fixed_obs(self, morphs, ctrls, robots) -> Dict[str, np.ndarray]:
        return {}  # the bundle holds its own morph-encoder input

    def applied(self, a, last_a) -> np.ndarray:
        """The controller's actions as they are: its ``step`` already applied the bundle's
        action filter."""
        del last_a
        return a

    def targets(self, B: "_Batch", a) -> np.ndarray:
        """The bundle's PD targets: its own default pose and action scales."""
        return self.bundle.q_default + self.bundle.scale * a

    def fn(self, policy, raw, history, first, phase, fixed, noise):
        """(obs with the envs' controller states as "history", actions [N, 12]); ``first``
        (a bool or one per env) starts an env's controller from ``reset``. An env whose
        controller refuses its readings or action as not finite gets a NaN action
        (``evaluate`` counts it as diverged); any other error is raised."""
        del policy, phase, fixed  # the controller keeps its own clock
        n = len(raw["command"])
        first = np.broadcast_to(np.asarray(first, bool), (n,))
        prev = history if isinstance(history, list) else [None] * n
        states = [self.ctl.reset(self.bundle) if first[i] else prev[i] for i in range(n)]
        if any(st is None for st in states):
            raise ValueError("_BundleIO.fn: an env continues without a controller state")
        sn = np.divide(np.asarray(noise, np.float64), self.sensor_scale,
                       out=np.zeros(np.shape(noise)), where=self.sensor_scale != 0)
        lay = self.lay
        gyro = raw["w_base"] + sn[:, lay["ang_vel"]]
        grav = raw["gravity"] + sn[:, lay["gravity"]]
        q = raw["q"] + sn[:, lay["dof_pos"]]
        qd = raw["qdot"] + sn[:, lay["dof_vel"]]
        acts = np.full((n, 12), np.nan, np.float32)
        for i in range(n):
            try:
                states[i], acts[i], _ = self.ctl.step(self.bundle, states[i], gyro[i], grav[i],
                                                      q[i], qd[i], raw["command"][i])
            except ValueError as err:
                if "not finite" not in str(err):
                    raise
                # NaN action: diverged
        return {"history": states}, acts


def _policy_io(policy):
    return policy.io if isinstance(policy, BundlePolicy) else _PolicyIO(policy)


def _quat_to_mat(q):
    """[N, 4] unit quaternions (w, x, y, z) -> [N, 3, 3] rotation matrices (body -> world)."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


# layout of one env's raw state row (filled by the physics workers)
_POS, _QUAT, _LIN, _ANG, _Q, _QD = (slice(0, 3), slice(3, 7), slice(7, 10), slice(10, 13),
                                    slice(13, 25), slice(25, 37))
_RAW = 37


def _read(mm: Sim2SimModel, d, out) -> bool:
    """Write one env's raw state into ``out`` [37]; False (nothing written) if not finite."""
    qpos, qvel = d.qpos, d.qvel
    if not (np.all(np.isfinite(qpos)) and np.all(np.isfinite(qvel))):
        return False
    fq, fd = mm.free_qpos, mm.free_dof
    out[_POS] = qpos[fq:fq + 3]
    out[_QUAT] = qpos[fq + 3:fq + 7]
    out[_LIN] = qvel[fd:fd + 3]
    out[_ANG] = qvel[fd + 3:fd + 6]
    out[_Q] = mm.signs * (qpos[mm.qpos_adr] - mm.offsets)
    out[_QD] = mm.signs * qvel[mm.dof_adr]
    return True


def _kinematics(raw, down=None):
    """(body-frame linear velocity, body-frame angular velocity, gravity in the body frame,
    unit quaternion) of raw state rows [N, 37]. ``down`` [N, 3]: each env's unit gravity
    direction in the world (the model's ``opt.gravity``; None: (0, 0, -1)); the body-frame
    gravity is what an IMU reads, R^T down (on a ``slope`` model it is not -R^T e_z)."""
    quat = raw[:, _QUAT] / np.linalg.norm(raw[:, _QUAT], axis=1, keepdims=True)
    R = _quat_to_mat(quat)
    v_base = np.einsum("nji,nj->ni", R, raw[:, _LIN])  # R^T v
    if down is None:
        gravity = -R[:, 2, :]                          # R^T (0, 0, -1)
    else:
        gravity = np.einsum("nji,nj->ni", R, down)     # R^T down
    return v_base, raw[:, _ANG], gravity, quat


def _gravity_direction(m) -> np.ndarray:
    """The unit direction of a model's gravity (``opt.gravity``); (0, 0, -1) without one."""
    g = np.asarray(m.opt.gravity, np.float64)
    norm = float(np.linalg.norm(g))
    return g / norm if norm > 0 else np.array([0.0, 0.0, -1.0])


class _Batch:
    """Every env of every (model, command): MjData, commands, vectors, the raw state rows."""

    def __init__(self, io: _PolicyIO, models: Sequence[Sim2SimModel], commands, num_envs: int,
                 seed: int, joint_noise: float, init_qpos=None, init_qvel=None,
                 hold_steps: Optional[Sequence[int]] = None):
        self.io, self.models = io, list(models)
        C, n = len(commands), num_envs
        self.C, self.n = C, n
        self.model_of = np.repeat(np.arange(len(models)), C * n)
        self.N = len(self.model_of)
        self.commands = np.tile(np.repeat(np.asarray(commands, np.float32), n, axis=0),
                                (len(models), 1))
        self.substeps = [mm.substeps(io.dt) for mm in models]
        # action latency: physics steps of each policy step the previous target still holds
        self.hold = [0] * len(models) if hold_steps is None else [int(h) for h in hold_steps]
        rng = np.random.default_rng(seed)
        noise = (rng.uniform(-joint_noise, joint_noise, (n, 12)) if joint_noise > 0
                 else np.zeros((n, 12)))
        self.datas, self.raw = [], np.zeros((self.N, _RAW))
        for i in range(self.N):
            mm = self.models[self.model_of[i]]
            c, e = (i // n) % C, i % n
            d = mujoco.MjData(mm.model)
            d.qpos[:] = _per_env(init_qpos, "init_qpos", mm.model.nq, c, e, C, n,
                                 mm.standing_qpos)
            d.qvel[:] = _per_env(init_qvel, "init_qvel", mm.model.nv, c, e, C, n,
                                 np.zeros(mm.model.nv))
            d.qpos[mm.qpos_adr] += mm.signs * noise[e]
            d.ctrl[mm.actuators] = mm.joint_qpos(mm.q_default)
            mujoco.mj_forward(mm.model, d)
            if not _read(mm, d, self.raw[i]):
                raise ValueError(f"{mm.name}: the initial state is not finite")
            self.datas.append(d)
        self.q_default = np.stack([self.models[k].q_default for k in self.model_of]
                                  ).astype(np.float32)
        # each env's gravity direction (the IMU's reference; a slope model's is tilted)
        self.down = np.stack([_gravity_direction(self.models[k].model) for k in self.model_of])
        # the robots' control-parameter vectors (8; not MuJoCo's actuator inputs data.ctrl)
        ctrl_vecs = np.stack([self.models[k].ctrl for k in self.model_of]).astype(np.float32)
        self.scale = action_scales(ctrl_vecs)
        self.signs = np.stack([self.models[k].signs for k in self.model_of])
        self.offsets = np.stack([self.models[k].offsets for k in self.model_of])
        self.fixed = io.fixed_obs([self.models[k].morph for k in self.model_of], ctrl_vecs,
                                  [self.models[k].robot for k in self.model_of])
        # torque saturation: each model's 12 force ranges (the PD actuators' forcerange; +-inf
        # where an actuator is not force-limited), and per env and motor the physics steps of
        # its last policy step spent at a bound of that range
        self.limits = []
        for mm in self.models:
            fr = mm.model.actuator_forcerange[mm.actuators].astype(np.float64)
            limited = mm.model.actuator_forcelimited[mm.actuators].astype(bool)
            self.limits.append((np.where(limited, fr[:, 0], -np.inf),
                                np.where(limited, fr[:, 1], np.inf)))
        self.at_limit = np.zeros((self.N, 12))

    def raw_obs(self, last_action, commands=None) -> Dict[str, np.ndarray]:
        """The policy's state inputs of every env (float32) from the raw rows; ``commands``
        [N, 3] replaces the envs' commands (heading hold)."""
        v_base, w_base, gravity, _ = _kinematics(self.raw, self.down)
        cmd = self.commands if commands is None else np.asarray(commands, np.float32)
        return dict(w_base=w_base.astype(np.float32), gravity=gravity.astype(np.float32),
                    command=cmd,
                    q=self.raw[:, _Q].astype(np.float32),
                    q_rel=self.raw[:, _Q].astype(np.float32) - self.q_default,
                    qdot=self.raw[:, _QD].astype(np.float32),
                    last_action=np.asarray(last_action, np.float32))

    def push(self, i: int, angle: float, speed: float) -> None:
        """Add ``speed`` m/s to env i's base velocity, ``angle`` rad from its heading."""
        mm, d = self.models[self.model_of[i]], self.datas[i]
        yaw = float(_yaw(d.qpos[None, mm.free_qpos + 3:mm.free_qpos + 7])[0])
        d.qvel[mm.free_dof] += speed * math.cos(yaw + angle)
        d.qvel[mm.free_dof + 1] += speed * math.sin(yaw + angle)

    def touching(self, groups_per_model, floor_z) -> np.ndarray:
        """[N] bool: a geom of ``groups_per_model[k]`` ((type, ids), ...) of env i's model k
        has its lowest point below ``floor_z[i]``."""
        low = np.full(self.N, np.inf)
        for k, groups in enumerate(groups_per_model):
            envs = np.flatnonzero(self.model_of == k)
            if not groups or not len(envs):
                continue
            xpos = np.stack([self.datas[i].geom_xpos for i in envs])
            xmat = np.stack([self.datas[i].geom_xmat for i in envs]).reshape(len(envs), -1, 3, 3)
            size = self.models[k].model.geom_size
            for t, ids in groups:
                z = contacts.lowest_point_z(xpos[:, ids], xmat[:, ids], size[ids], t, xp=np)
                low[envs] = np.minimum(low[envs], z.min(axis=1))
        return low < floor_z

    def step_envs(self, idx, targets, bad) -> None:
        """Advance envs ``idx`` one policy step with the model's actuator inputs ``targets``
        [N, 12] (PD position targets, written to ``data.ctrl`` after the model's ``hold``
        latency steps); marks divergence in ``bad``; counts in ``at_limit`` the physics steps
        at which each motor's force sat at its limit (runs in worker threads: mj_step releases
        the GIL)."""
        for i in idx:
            k = self.model_of[i]
            mm = self.models[k]
            m, d, acts, (lo, hi) = mm.model, self.datas[i], mm.actuators, self.limits[k]
            hold, n = self.hold[k], self.substeps[k]
            sat = self.at_limit[i]
            sat[:] = 0.0
            for s in range(n):  # one physics step at a time: the force of each is counted
                if s == hold:  # until then data.ctrl holds the previous policy step's targets
                    d.ctrl[acts] = targets[i]
                mujoco.mj_step(m, d)
                f = d.actuator_force[acts]
                sat += (f <= lo) | (f >= hi)
            if hold >= n:
                d.ctrl[acts] = targets[i]
            if any(d.warning[w].number for w in _BAD_WARNINGS) or not _read(mm, d, self.raw[i]):
                bad[i] = True


def _per_env(x, name, size, c, e, C, n, default):
    """Env (command c, env e)'s row of an initial-state argument: None (``default``), [size],
    [num_envs, size] or [commands, num_envs, size]."""
    if x is None:
        return default
    a = np.asarray(x, np.float64)
    shapes = {(size,): lambda: a, (n, size): lambda: a[e], (C, n, size): lambda: a[c, e]}
    if a.shape not in shapes:
        raise ValueError(f"{name}: need shape ({size},), (num_envs={n}, {size}) or (commands={C}, "
                         f"num_envs={n}, {size}); got {a.shape}")
    row = shapes[a.shape]()
    if not np.all(np.isfinite(row)):
        raise ValueError(f"{name}: must be finite")
    return row


def _chunks(idx: np.ndarray, k: int) -> List[np.ndarray]:
    return [c for c in np.array_split(idx, k) if len(c)]


# --------------------------------------------------------------------------------------------
# Pushes


@dataclasses.dataclass(frozen=True)
class Push:
    """A shove: at ``time_s`` the base's horizontal velocity changes by ``speed`` m/s.

    Direction: ``angle_deg`` (0 = the base's forward axis, 90 = its left, in the heading frame
    at that moment) for every env, or with ``angle_deg=None`` spread over the envs of a command:
    env e of n is pushed at 360 e / n deg (n = 4: forward, left, back, right), so a fall rate
    covers every direction. The change is added to the free joint's world-frame linear
    velocity, as legged_gym's ``_push_robots`` writes the root velocity (it sets it; adding
    keeps the commanded motion, so a push is a disturbance on top of the gait).
    """

    time_s: float
    speed: float
    angle_deg: Optional[float] = None

    def check(self, seconds: float) -> None:
        for f in ("time_s", "speed"):
            v = getattr(self, f)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"push.{f} must be a finite number, got {v!r}")
        if not 0 < self.time_s < seconds:
            raise ValueError(f"push.time_s must be in (0, seconds={seconds:g}), got "
                             f"{self.time_s!r}")
        if self.speed < 0:
            raise ValueError(f"push.speed must be >= 0 (m/s), got {self.speed!r}")
        if self.angle_deg is not None and not (isinstance(self.angle_deg, (int, float))
                                               and math.isfinite(self.angle_deg)):
            raise ValueError(f"push.angle_deg must be None or a finite number, got "
                             f"{self.angle_deg!r}")

    def angles(self, n: int) -> np.ndarray:
        """[n] push directions (rad, heading frame) of the n envs of a command."""
        if self.angle_deg is not None:
            return np.full(n, math.radians(self.angle_deg))
        return 2.0 * np.pi * np.arange(n) / n


HEADING_HOLD_MAX = 1.0  # rad/s, the largest yaw-rate correction of the heading hold


def _yaw(quat) -> np.ndarray:
    """World yaw (rad) of [N, 4] unit quaternions (w, x, y, z): mcarl/evaluate.py's."""
    from mcarl.evaluate import yaw_of_quat

    return yaw_of_quat(quat)


def heading_hold_commands(commands, yaw, yaw_start, t: float, gain: float, xp=np):
    """The commands a heading-holding operator sends: the yaw-rate command plus
    ``clip(gain * wrap(yaw_start + cmd_wz t - yaw), +-HEADING_HOLD_MAX)``, the heading the
    command asks for since the start against the measured one (an IMU's yaw), as legged_gym's
    ``heading_command`` mode turns a heading into a yaw-rate command (gain 0.5, clip +-1).
    ``xp``: the array namespace (numpy here; ``jax.numpy`` in ``api.rollout``'s scan)."""
    cmd = xp.asarray(commands, xp.float32)
    err = yaw_start + cmd[:, 2] * t - yaw
    err = xp.mod(err + xp.pi, 2.0 * xp.pi) - xp.pi
    corr = xp.clip(gain * err, -HEADING_HOLD_MAX, HEADING_HOLD_MAX)
    wz = (cmd[:, 2:] + corr[:, None]).astype(cmd.dtype)
    return xp.concatenate([cmd[:, :2], wz], axis=1)


def _one_per_model(x, name: str, n_models: int, is_item: Callable[[Any], bool],
                   what: str) -> list:
    """``x`` for every model, or a list of ``n_models`` items, one per model; ``is_item`` tells
    an item, ``what`` names it in the error."""
    if is_item(x):
        return [x] * n_models
    if isinstance(x, np.ndarray) and x.ndim == 1:
        x = x.tolist()
    if isinstance(x, Sequence) and not isinstance(x, str):
        out = list(x)
        if len(out) != n_models:
            raise ValueError(f"{name}: a list needs one {what} per model ({n_models}), got "
                             f"{len(out)}")
        bad = [v for v in out if not is_item(v)]
        if not bad:
            return out
        raise ValueError(f"{name}: expected a {what} in the list, got {bad[0]!r}")
    raise ValueError(f"{name} must be a {what} or a list of them (one per model); got {x!r}")


def _pushes(push, n_models: int, seconds: float) -> List[Optional[Push]]:
    """One ``Push`` or None per model from evaluate's ``push`` argument."""
    out = _one_per_model(push, "push", n_models, lambda p: p is None or isinstance(p, Push),
                         "Push or None")
    for p in out:
        if p is not None:
            p.check(seconds)
    return out


# --------------------------------------------------------------------------------------------
# Results


@dataclasses.dataclass
class CommandStats:
    """Metrics of one command over ``num_envs`` envs (see the module docstring)."""

    command: Tuple[float, float, float]
    speed_mean: float
    speed_std: float
    vy_mean: float
    vy_std: float
    yaw_rate_error: float
    heading_change_deg: float
    heading_change_std_deg: float
    fall_rate: float
    time_to_fall_s: Optional[float]  # mean over the envs that fell; None if none fell
    num_envs: int
    per_env: Dict[str, List[Any]]    # speed, error (|vx - cmd vx|), vy, yaw_rate_error,
    #                                  heading_change_deg, fell,
    #                                  fall_time_s (None: did not fall), diverged,
    #                                  fall_cause (None or one of FALL_CAUSES), touched
    #                                  (a watch_bodies geom below the floor up to and
    #                                  including the fall step), touch_time_s (None: never)
    touch_rate: Optional[float] = None  # fraction of envs with ``touched`` (None: not watched)
    fall_causes: Dict[str, int] = dataclasses.field(default_factory=dict)  # cause -> envs
    # smoothness (module docstring): means over the envs with enough valid steps (None: none;
    # results written before these existed); per env in per_env "target_rate", "vibration"
    target_rate: Optional[float] = None  # rad per policy step, RMS
    vibration: Optional[float] = None    # fraction of joint-velocity power above VIBRATION_HZ
    # share of the valid time the most saturated motor held its torque limit (mean over envs
    # with enough valid steps; per env in per_env "torque_saturation", its "saturated_joint")
    torque_saturation: Optional[float] = None


@dataclasses.dataclass
class Sim2SimResult:
    """Per-command metrics of one model; ``to_dict()`` (JSON-ready), ``markdown()``."""

    name: str
    robot: str
    source: str
    commands: List[CommandStats]
    settings: Dict[str, Any]
    video: Optional[str] = None
    qpos: Optional[np.ndarray] = None  # evaluate(record=True): [T + 1, commands, envs, nq]

    def to_dict(self) -> Dict[str, Any]:
        """Everything but the recorded qpos, JSON-ready (NaN / inf -> None)."""
        return _clean({f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                       if f.name != "qpos"})

    def markdown(self, title: bool = True) -> str:
        watch = self.settings.get("watch_bodies", WATCH_BODIES)  # older results: the default
        heads = ["cmd (vx, vy, wz)", "vx (m/s)", "vy (m/s)", "yaw-rate err (rad/s)",
                 "heading change (deg)", "fall rate", "time to fall (s)", "fall causes",
                 (" / ".join(watch) if watch else "body") + " on floor",
                 "PD-target rate (rad)", "vibration", "torque at limit (worst motor)"]
        lines = []
        if title:
            s = self.settings
            lines += [f"**{self.name}** ({self.source}; MuJoCo C, timestep {s['timestep']} s x "
                      f"{s['substeps']}, {s['cone']} cone, impratio {s['impratio']:g}; "
                      f"{s['num_envs']} envs, {s['seconds']:g} s, settle "
                      f"{s['settle_seconds']:g} s"
                      + (f"; latency {s['latency'] * 1e3:g} ms" if s.get("latency") else "")
                      + (f"; obs noise x{s['obs_noise']:g}" if s.get("obs_noise") else "")
                      + (f" ({', '.join(s['noise_sensors'])})" if s.get("obs_noise") and tuple(
                          s.get("noise_sensors", NOISE_SENSORS)) != NOISE_SENSORS else "")
                      + ")", ""]
        lines += ["| " + " | ".join(heads) + " |", "|" + "|".join("---" for _ in heads) + "|"]
        for c in self.commands:
            cmd = ", ".join(f"{v:g}" for v in c.command)
            ttf = "-" if c.time_to_fall_s is None else f"{c.time_to_fall_s:.2f}"
            touch = "-" if c.touch_rate is None else f"{c.touch_rate:.2f}"
            rate = "-" if c.target_rate is None else f"{c.target_rate:.3f}"
            vib = "-" if c.vibration is None else f"{c.vibration:.2f}"
            sat = "-" if c.torque_saturation is None else f"{c.torque_saturation:.2f}"
            lines.append(
                f"| ({cmd}) | {c.speed_mean:.2f} ± {c.speed_std:.2f} | {c.vy_mean:+.2f} ± "
                f"{c.vy_std:.2f} | {c.yaw_rate_error:.2f} | {c.heading_change_deg:+.1f} ± "
                f"{c.heading_change_std_deg:.1f} | {c.fall_rate:.2f} | {ttf} | "
                f"{causes_text(c.fall_causes)} | {touch} | {rate} | {vib} | {sat} |")
        return "\n".join(lines) + "\n"

    __str__ = markdown


def _clean(x):
    """JSON-ready: NumPy scalars / arrays -> Python, NaN / inf -> None, tuples -> lists."""
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return _clean({f.name: getattr(x, f.name) for f in dataclasses.fields(x)})
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return _clean(x.tolist())
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    return x


def check_body_kinds(field: str, kinds) -> None:
    """``kinds`` must be a sequence of ``CONTACT_BODIES`` names; the error names ``field``."""
    if isinstance(kinds, str):
        raise ValueError(f"{field}: {kinds!r} is a string; allowed a sequence of "
                         f"{CONTACT_BODIES}, e.g. ({kinds!r},)")
    bad_kinds = [b for b in kinds if b not in CONTACT_BODIES]
    if bad_kinds:
        raise ValueError(f"{field}: unknown {bad_kinds}; allowed a sequence of "
                         f"{CONTACT_BODIES}")


def causes_text(causes: Mapping[str, int]) -> str:
    """``{"contact": 3, "tilt": 1}`` -> ``"contact 3, tilt 1"`` (FALL_CAUSES order); "-" if none."""
    parts = [f"{k} {causes[k]}" for k in FALL_CAUSES if causes.get(k)]
    return ", ".join(parts) or "-"


def smoothness(target, qd, start: int, end, dt: float):
    """Per env (PD-target rate RMS in rad per step, vibration fraction), None where the valid
    steps ``[start, end)`` span less than ``SMOOTH_MIN_S``: ``target`` / ``qd`` [T, n, 12]
    (the target chosen before, the joint velocity after, each policy step), ``end`` [n]."""
    rate, vib = [], []
    for i, e in enumerate(np.asarray(end, int)):
        if (e - start) * dt < SMOOTH_MIN_S:
            rate.append(None)
            vib.append(None)
            continue
        d = np.diff(target[start:e, i], axis=0)
        rate.append(float(np.sqrt(np.mean(np.square(d)))))
        v = qd[start:e, i] - qd[start:e, i].mean(axis=0)
        power = np.square(np.abs(np.fft.rfft(v, axis=0))).sum(axis=1)
        freq = np.fft.rfftfreq(len(v), dt)
        total = float(power.sum())
        vib.append(float(power[freq > VIBRATION_HZ].sum() / total) if total > 0 else 0.0)
    return rate, vib


def torque_saturation(at_limit, valid_steps, dt: float):
    """Per env (the share of the valid time its most saturated motor spent at its torque
    limit, that motor's joint name or None if none reached it), (None, None) where fewer than
    ``SMOOTH_MIN_S`` seconds are valid: ``at_limit`` [n, 12] the per-step shares of physics
    steps at the limit summed over the ``valid_steps`` [n] valid policy steps (``evaluate``)."""
    share, joint = [], []
    for row, v in zip(np.asarray(at_limit, np.float64), np.asarray(valid_steps, int)):
        if v * dt < SMOOTH_MIN_S:
            share.append(None)
            joint.append(None)
            continue
        j = int(np.argmax(row))
        share.append(float(row[j] / v))
        joint.append(LEG_JOINTS[j] if row[j] > 0 else None)  # None: no motor saturated
    return share, joint


def _mean_known(xs):
    xs = [x for x in xs if x is not None]
    return float(np.mean(xs)) if xs else None


def _command_stats(cmd, stats, fall_time, diverged, cause=None, touch_time=None,
                   smooth=None, saturation=None) -> CommandStats:
    """``cause``: [n] index into FALL_CAUSES at the fall (-1: none); ``touch_time``: [n] s of
    the first watched-body floor contact (NaN: none), None where no body was watched;
    ``smooth``: ``smoothness``'s (rates, vibrations) or None; ``saturation``:
    ``torque_saturation``'s (shares, joints) or None."""
    fell = np.asarray(stats["fell"], bool)
    ft = [float(t) if f else None for f, t in zip(fell, fall_time)]
    n = len(fell)
    cause = np.full(n, -1) if cause is None else np.asarray(cause)
    names = [FALL_CAUSES[c] if f and c >= 0 else None for f, c in zip(fell, cause)]
    touched = None if touch_time is None else np.isfinite(np.asarray(touch_time, float))
    out = CommandStats(
        command=tuple(float(v) for v in cmd),
        speed_mean=float(np.mean(stats["speed"])), speed_std=float(np.std(stats["speed"])),
        vy_mean=float(np.mean(stats["vy"])), vy_std=float(np.std(stats["vy"])),
        yaw_rate_error=float(np.mean(stats["yaw_rate_error"])),
        heading_change_deg=float(np.mean(stats["heading_change_deg"])),
        heading_change_std_deg=float(np.std(stats["heading_change_deg"])),
        fall_rate=float(np.mean(fell)),
        time_to_fall_s=float(np.mean(fall_time[fell])) if fell.any() else None,
        num_envs=int(len(fell)),
        per_env=dict(speed=stats["speed"].tolist(), error=stats["error"].tolist(),
                     vy=stats["vy"].tolist(),
                     yaw_rate_error=stats["yaw_rate_error"].tolist(),
                     heading_change_deg=stats["heading_change_deg"].tolist(),
                     fell=fell.tolist(), fall_time_s=ft, diverged=list(map(bool, diverged)),
                     fall_cause=names,
                     touched=None if touched is None else touched.tolist(),
                     touch_time_s=None if touched is None else [
                         float(t) if h else None for h, t in zip(touched, touch_time)]),
        touch_rate=None if touched is None else float(np.mean(touched)),
        fall_causes={k: names.count(k) for k in FALL_CAUSES if names.count(k)},
        **({} if smooth is None else dict(target_rate=_mean_known(smooth[0]),
                                          vibration=_mean_known(smooth[1]))))
    if smooth is not None:
        out.per_env.update(target_rate=list(smooth[0]), vibration=list(smooth[1]))
    if saturation is not None:
        out.torque_saturation = _mean_known(saturation[0])
        out.per_env.update(torque_saturation=list(saturation[0]),
                           saturated_joint=list(saturation[1]))
    return out


# --------------------------------------------------------------------------------------------
# Rollout


def parse_commands(commands) -> np.ndarray:
    """[C, 3] commands from (vx, vy, wz) triples and / or bare vx numbers."""
    out = []
    for c in commands:
        c = np.atleast_1d(np.asarray(c, np.float64))
        if c.shape == (1,):
            c = np.array([c[0], 0.0, 0.0])
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise ValueError(f"commands: each must be vx or (vx, vy, wz), finite; got {c!r}")
        out.append(c)
    if not out:
        raise ValueError("commands: need at least one command")
    return np.stack(out)


def _check_count(name, v, low=1):
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
        raise ValueError(f"{name} must be an int >= {low}; got {v!r}")


def _per_model(x, name: str, n_models: int, unit: str) -> List[float]:
    """One finite number >= 0 per model from a number or a sequence of ``n_models`` numbers."""
    def number(v):
        return (isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
                and math.isfinite(float(v)))

    out = [float(v) for v in _one_per_model(x, name, n_models, number,
                                            f"finite number ({unit})")]
    if min(out) < 0:
        raise ValueError(f"{name} must be >= 0 ({unit}); got {x!r}")
    return out


def latency_steps(models: Sequence[Sim2SimModel], latency, policy_dt: float) -> List[int]:
    """Physics steps each model holds the previous PD target for: round(latency / timestep),
    the env's rule (factors.latency_substeps) with the model's timestep; ValueError when a
    latency is negative or longer than the policy step."""
    from mcarl.envs import factors as faclib

    lat = _per_model(latency, "latency", len(models), "s")
    for mm, v in zip(models, lat):
        if v > policy_dt + 1e-9:
            raise ValueError(f"latency: {v:g} s for {mm.name}; allowed 0 to the policy step "
                             f"{policy_dt:g} s (the training range is at most one step)")
    # the env's own rounding (float32), so a tie gives the same step count
    return [int(faclib.latency_substeps(v, float(mm.model.opt.timestep)))
            for mm, v in zip(models, lat)]


def _noise_sensors(sensors) -> tuple:
    """``noise_sensors`` checked: a non-empty sequence of ``NOISE_SENSORS`` names."""
    if isinstance(sensors, str):
        raise ValueError(f"noise_sensors: {sensors!r} is a string; allowed a sequence of "
                         f"{NOISE_SENSORS}, e.g. ({sensors!r},)")
    sensors = tuple(sensors)
    bad = [x for x in sensors if x not in NOISE_SENSORS]
    if bad or not sensors:
        raise ValueError(f"noise_sensors: {'unknown ' + repr(bad) if bad else 'empty'}; "
                         f"allowed a non-empty sequence of {NOISE_SENSORS}")
    return tuple(x for x in NOISE_SENSORS if x in sensors)


def _noise_sensors_per_model(x, n_models: int) -> List[tuple]:
    """``noise_sensors`` of each model: one sequence of names (every model) or a list of
    ``n_models`` sequences (one per model)."""
    if x is None:
        return [NOISE_SENSORS] * n_models
    if isinstance(x, str):
        return [_noise_sensors(x)]  # raises: a string is not a sequence of names
    x = list(x)
    if not x or all(isinstance(v, str) for v in x):  # (an empty one raises: "empty")
        return [_noise_sensors(x)] * n_models
    if len(x) != n_models:
        raise ValueError(f"noise_sensors: a sequence of {NOISE_SENSORS} names (every model) or "
                         f"a list of one such sequence per model ({n_models}), got {x!r}")
    return [_noise_sensors(v) for v in x]


def noise_mask(sensors: Sequence[str] = NOISE_SENSORS) -> np.ndarray:
    """[45] float32: 1 on the ``state`` entries of ``sensors`` (observations.STATE_LAYOUT),
    0 elsewhere."""
    from mcarl.envs import observations as obslib

    mask = np.zeros(obslib.STATE_SIZE, np.float32)
    for x in _noise_sensors(sensors):
        mask[obslib.STATE_LAYOUT[x]] = 1.0
    return mask


def evaluate(policy, models: Sequence[Sim2SimModel], commands=DEFAULT_COMMANDS, *,
             num_envs: int = 4, seconds: float = 8.0, settle_seconds: float = 2.0,
             seed: int = 0, threads: int = 2, joint_noise: Optional[float] = None,
             init_qpos=None, init_qvel=None, min_height: float = MIN_HEIGHT,
             max_tilt_deg: float = MAX_TILT_DEG, video: Optional[str] = None,
             video_model: int = 0, video_command: int = -1,
             record: bool = False, push=None,
             heading_hold: Optional[float] = None,
             contact_bodies: Sequence[str] = (), latency=0.0,
             obs_noise=0.0,
             noise_sensors: Sequence[str] = NOISE_SENSORS,
             watch_bodies: Sequence[str] = WATCH_BODIES) -> List[Sim2SimResult]:
    """Run ``policy`` on every model x command x env in one batch; one result per model.

    The policy is applied once per policy step to all ``len(models) * len(commands) *
    num_envs`` envs; physics runs in ``threads`` worker threads. ``video``: MP4 path of env 0
    of ``models[video_model]`` under ``commands[video_command]``. ``record``: keep the model
    qpos of every env after every step in ``Sim2SimResult.qpos`` ([T + 1, commands, num_envs,
    nq], row 0 the initial state; a fallen env's last state repeats). ``push``: a ``Push``
    (every model), a list of ``Push`` / None (one per model), or None. ``heading_hold``: a
    gain (1/s) of the operator's heading loop (``heading_hold_commands``): the policy then
    observes the yaw-rate command plus the correction; the metrics still compare with the
    command given. None: the policy observes the command as given. ``contact_bodies``: body
    kinds of ``CONTACT_BODIES`` whose geoms below the floor count as a fall (the env's
    ``termination.contact_bodies``); () (default): the height and tilt tests only.
    ``watch_bodies``: body kinds whose geoms below the floor are recorded per env (``touched``,
    ``touch_time_s``, ``CommandStats.touch_rate``) without ending the episode; a model with no
    primitive geom on them gets ``touch_rate`` None.
    ``latency`` (s) and ``obs_noise`` (x the training amplitudes): the deployment effects of
    the module docstring, a number or one per model; ``noise_sensors``: the sensors of
    ``NOISE_SENSORS`` that get the noise, one sequence of names (every model) or one per
    model.
    """
    from mcarl import evaluate as ev

    _check_count("num_envs", num_envs)
    _check_count("threads", threads)
    if not models:
        raise ValueError("evaluate: need at least one model")
    cmds = parse_commands(commands)
    if not (math.isfinite(seconds) and math.isfinite(settle_seconds)
            and 0 <= settle_seconds < seconds):
        raise ValueError(f"need 0 <= settle_seconds < seconds; got {settle_seconds}, {seconds}")
    pushes = _pushes(push, len(models), seconds)
    check_body_kinds("contact_bodies", contact_bodies)
    check_body_kinds("watch_bodies", watch_bodies)

    def geom_groups(kinds):
        return [tuple(grp for kind in kinds for grp in mm.body_geoms.get(kind, ()))
                for mm in models]
    touch_groups = geom_groups(contact_bodies)
    watch_groups = geom_groups(watch_bodies)
    same_watch = tuple(contact_bodies) == tuple(watch_bodies)
    watched = np.array([bool(g) for g in watch_groups])
    for mm, groups in zip(models, touch_groups):
        if contact_bodies and not groups:
            raise ValueError(f"{mm.name}: no sphere / capsule / cylinder / box / ellipsoid geom "
                             f"on the bodies {tuple(contact_bodies)} (contact_bodies)")
    if heading_hold is not None and not (isinstance(heading_hold, (int, float))
                                         and not isinstance(heading_hold, bool)
                                         and math.isfinite(heading_hold) and heading_hold > 0):
        raise ValueError(f"heading_hold must be None or a gain > 0 (1/s), got {heading_hold!r}")
    io = _policy_io(policy)
    if isinstance(policy, BundlePolicy):
        other = [mm.name for mm in models if mm.robot != policy.robot]
        if other:
            raise ValueError(f"models {other} are not {policy.robot!r}'s, the robot of the "
                             f"bundle {policy.path!r} (its default pose, scales and vectors): "
                             f"prepare_model({policy.robot!r}, ...)")
    jn = io.joint_noise if joint_noise is None else float(joint_noise)
    if jn < 0:
        raise ValueError(f"joint_noise must be >= 0, got {jn}")
    hold = latency_steps(models, latency, io.dt)
    lat = _per_model(latency, "latency", len(models), "s")  # (validated by latency_steps)
    noise_k = _per_model(obs_noise, "obs_noise", len(models), "x the training amplitudes")
    if max(noise_k) > 0 and not np.any(io.noise_amp > 0):
        raise ValueError(f"obs_noise: {io.no_noise}; pass obs_noise=0")
    sensors = _noise_sensors_per_model(noise_sensors, len(models))
    t_start = time.time()
    B = _Batch(io, models, cmds, num_envs, seed, jn, init_qpos, init_qvel, hold_steps=hold)
    N, dt = B.N, io.dt
    # observation noise: per-env half-widths [N, 45]; one draw per (command, env) and step,
    # the same for every model
    masks = np.stack([noise_mask(x) for x in sensors])  # [models, 45]
    noise_amp = (np.asarray(noise_k)[B.model_of][:, None]
                 * io.noise_amp[None, :] * masks[B.model_of])
    noise_rng = np.random.default_rng([int(seed), 1]) if np.any(noise_amp > 0) else None
    zero_noise = np.zeros((N, io.state_size), np.float32)

    def noise():
        if noise_rng is None:
            return zero_noise
        u = noise_rng.uniform(-1.0, 1.0, (B.C * B.n, io.state_size))
        return (np.tile(u, (len(models), 1)) * noise_amp).astype(np.float32)
    T = int(round(seconds / dt))
    settle = int(round(settle_seconds / dt))
    cos_tilt = math.cos(math.radians(max_tilt_deg))
    floor_z = np.array([models[k].floor_z for k in B.model_of])
    # pushes: the policy step before which each env's base velocity jumps (-1: never)
    push_step = np.full(N, -1)
    push_angle = np.zeros(N)
    push_speed = np.zeros(N)
    for k, p in enumerate(pushes):
        if p is None:
            continue
        sl = slice(k * B.C * B.n, (k + 1) * B.C * B.n)
        push_step[sl] = int(round(p.time_s / dt))
        push_angle[sl] = np.tile(p.angles(B.n), B.C)
        push_speed[sl] = p.speed
    vid = None
    if video is not None:
        vid = (video_model * B.C + (video_command % B.C)) * B.n
        vid_q = [B.datas[vid].qpos.copy()]
    qpos_rec = [[d.qpos.copy() for d in B.datas]] if record else None

    rec = {k: np.zeros((T, N)) for k in ("vx", "vy", "wz")}
    rec["quat"] = np.zeros((T, N, 4))
    rec_target = np.zeros((T, N, 12), np.float32)
    rec_qd = np.zeros((T, N, 12), np.float32)
    # per env and motor, the share of each valid policy step's physics steps at the torque
    # limit, summed over the valid steps (from the settle to the fall, excluded, or the end)
    sat_sum = np.zeros((N, 12))
    substeps = np.array([B.substeps[k] for k in B.model_of], np.float64)[:, None]
    fell_at = np.full(N, -1)
    cause_at = np.full(N, -1)  # index into FALL_CAUSES
    touch_at = np.full(N, -1)  # first policy step with a watched geom below the floor
    diverged = np.zeros(N, bool)
    alive = np.ones(N, bool)
    phase = np.zeros(N, np.float32)
    dphase = np.float32(io.gait_frequency * dt)
    last_a = np.zeros((N, 12), np.float32)
    history = np.zeros((N, io.history_len, io.state_size), np.float32)
    pool = concurrent.futures.ThreadPoolExecutor(threads) if threads > 1 else None
    yaw0 = _yaw(_kinematics(B.raw)[3])

    def commands_at(t):  # the commands the policy observes before policy step t
        if heading_hold is None:
            return None
        return heading_hold_commands(B.commands, _yaw(_kinematics(B.raw)[3]), yaw0, t * dt,
                                     float(heading_hold))

    try:
        obs, act = io.fn(policy, B.raw_obs(last_a, commands_at(0)), history, True, phase,
                         B.fixed, noise())
        for t in range(T):
            a = io.applied(np.clip(np.asarray(act, np.float32), -io.clip_actions,
                                   io.clip_actions), last_a)
            bad = alive & ~np.all(np.isfinite(a), axis=1)
            a = np.where(np.isfinite(a), a, 0.0).astype(np.float32)
            target = io.targets(B, a)
            model_targets = B.signs * target.astype(np.float64) + B.offsets
            run = np.flatnonzero(alive & ~bad)
            for i in run[push_step[run] == t]:
                B.push(i, push_angle[i], push_speed[i])
            if pool is None:
                B.step_envs(run, model_targets, bad)
            else:
                list(pool.map(lambda c: B.step_envs(c, model_targets, bad),
                              _chunks(run, 2 * threads)))
            v_base, w_base, _, quat = _kinematics(B.raw)
            low = B.raw[:, _POS][:, 2] - floor_z < min_height
            # tilt against the floor's normal, the world z axis (also on a slope model)
            tilted = 1.0 - 2.0 * (quat[:, 1] ** 2 + quat[:, 2] ** 2) < cos_tilt
            fall = alive & (bad | low | tilted)
            touch = np.zeros(N, bool)
            if watched.any():
                touch = alive & ~bad & B.touching(watch_groups, floor_z)
                touch_at[touch & (touch_at < 0)] = t
            contact = np.zeros(N, bool)
            if contact_bodies:
                contact = touch if same_watch else alive & ~bad & B.touching(touch_groups,
                                                                             floor_z)
                fall |= contact
            diverged |= alive & bad
            for i, test in reversed(list(enumerate((bad, low, tilted, contact)))):
                cause_at[fall & test] = i  # the first test in FALL_CAUSES order wins
            fell_at[fall] = t
            alive &= ~fall
            if t >= settle:
                sat_sum[alive] += B.at_limit[alive] / substeps[alive]
            rec["vx"][t], rec["vy"][t], rec["wz"][t] = v_base[:, 0], v_base[:, 1], w_base[:, 2]
            rec["quat"][t] = quat
            rec_target[t], rec_qd[t] = target, B.raw[:, _QD]
            if vid is not None:
                vid_q.append(B.datas[vid].qpos.copy() if alive[vid] else vid_q[-1])
            if record:
                qpos_rec.append([d.qpos.copy() if alive[i] else qpos_rec[-1][i]
                                 for i, d in enumerate(B.datas)])
            if t == T - 1:
                break
            if not alive.any():  # everything fell: the rest of the record repeats
                for k in rec:
                    rec[k][t + 1:] = rec[k][t]
                if vid is not None:
                    vid_q += [vid_q[-1]] * (T - 1 - t)
                if record:
                    qpos_rec += [qpos_rec[-1]] * (T - 1 - t)
                break
            last_a = a
            phase = np.mod(phase + dphase, np.float32(1.0)).astype(np.float32)
            obs, act = io.fn(policy, B.raw_obs(last_a, commands_at(t + 1)), obs["history"], False,
                             phase, B.fixed, noise())
    finally:
        if pool is not None:
            pool.shutdown()
    wall = time.time() - t_start

    dones = np.zeros((T, N))
    dones[fell_at[fell_at >= 0], np.flatnonzero(fell_at >= 0)] = 1.0
    fall_time = (fell_at + 1) * dt
    results = []
    for k, mm in enumerate(models):
        per_cmd = []
        for c in range(B.C):
            sl = slice((k * B.C + c) * B.n, (k * B.C + c + 1) * B.n)
            stats = ev.per_env_stats(
                rec["vx"][:, sl], dones[:, sl], dones[:, sl], np.full(B.n, cmds[c, 0]), dt,
                settle_seconds, vy=rec["vy"][:, sl], wz=rec["wz"][:, sl],
                cmd_wz=np.full(B.n, cmds[c, 2]), quat=rec["quat"][:, sl])
            touch_time = np.where(touch_at[sl] >= 0, (touch_at[sl] + 1) * dt, np.nan)
            # valid steps: from the settle to the fall (excluded) or the end
            end = np.where(fell_at[sl] >= 0, fell_at[sl], T)
            smooth = smoothness(rec_target[:, sl], rec_qd[:, sl], settle, end, dt)
            sat = torque_saturation(sat_sum[sl], end - settle, dt)
            per_cmd.append(_command_stats(cmds[c], stats, fall_time[sl], diverged[sl],
                                          cause_at[sl], touch_time if watched[k] else None,
                                          smooth, sat))
        settings = dict(mm.options(), substeps=B.substeps[k], policy_dt=dt, num_envs=num_envs,
                        seconds=float(seconds), settle_seconds=float(settle_seconds),
                        seed=int(seed), joint_noise=jn, min_height=float(min_height),
                        max_tilt_deg=float(max_tilt_deg), policy_step=io.step,
                        bundle=io.label,
                        push=None if pushes[k] is None else dataclasses.asdict(pushes[k]),
                        heading_hold=None if heading_hold is None else float(heading_hold),
                        latency=lat[k], latency_substeps=hold[k], obs_noise=noise_k[k],
                        noise_sensors=list(sensors[k]),
                        contact_bodies=list(contact_bodies), watch_bodies=list(watch_bodies),
                        batch_envs=N, threads=int(threads), wall_s=round(wall, 2))
        qpos = None
        if record:
            rows = slice(k * B.C * B.n, (k + 1) * B.C * B.n)
            qpos = np.array([[q for q in step[rows]] for step in qpos_rec]).reshape(
                len(qpos_rec), B.C, B.n, mm.model.nq)
        results.append(Sim2SimResult(name=mm.name, robot=mm.robot, source=mm.source,
                                     commands=per_cmd, settings=settings, qpos=qpos))
    if vid is not None:
        results[video_model].video = _write_video(models[video_model], np.stack(vid_q), dt,
                                                  video)
    return results


def _write_video(mm: Sim2SimModel, qpos, dt, path) -> Optional[str]:
    """MP4 of a qpos trajectory (mcarl/render.py); None with a message if there is no GL."""
    from mcarl import render

    try:
        render.ensure_gl_backend()
        scene = render.scene_model(mm.spec, width=480, height=360)
        frames = render.iter_frames(scene, qpos, width=480, height=360, fps=25, dt=dt,
                                    camera=dict(body=mm.base_body))
        return str(render.write_video(frames, path, fps=25))
    except Exception as err:  # no GL, no ffmpeg, a model the scene cannot decorate, ...
        print(f"mcarl.sim2sim: no video written ({type(err).__name__}: {err})", file=sys.stderr)
        return None


def initial_obs(policy, model: Sim2SimModel, qpos=None, qvel=None,
                command=(0.0, 0.0, 0.0)) -> Dict[str, np.ndarray]:
    """The observation dict (one env, no batch axis) the policy gets at step 0 in sim2sim for
    the state (``qpos`` [nq], ``qvel`` [nv]; default: standing, at rest) and ``command``."""
    io = _PolicyIO(policy)
    B = _Batch(io, [model], parse_commands([command]), 1, 0, 0.0, qpos, qvel)
    obs, _ = io.fn(policy, B.raw_obs(np.zeros((1, 12))),
                   np.zeros((1, io.history_len, io.state_size), np.float32), True,
                   np.zeros(1, np.float32), B.fixed, np.zeros((1, io.state_size), np.float32))
    return {k: np.asarray(v)[0] for k, v in obs.items()}


TRACE_KEYS = ("gyro", "gravity", "q", "qd", "command", "action", "q_target", "height")


def trace(policy, model: Sim2SimModel, commands=DEFAULT_COMMANDS, *, seconds: float = 2.0,
          seed: int = 0, joint_noise: Optional[float] = None) -> Dict[str, np.ndarray]:
    """What the deployed policy read and did, step by step: one env per command on ``model``
    (the rollout of ``evaluate``: no latency, pushes or noise), as arrays [commands, T, ...]:
    ``gyro`` (base-frame angular velocity), ``gravity`` (unit, base frame), ``q`` / ``qd``
    (the policy's joints, its order and signs), ``command`` -- the sensor readings the policy
    observed before step t -- and ``action`` (clipped), ``q_target`` (the PD target) it chose
    from them, and the base ``height`` above the floor after step t. An env that falls keeps
    stepping (this is a record, not an evaluation); ValueError if its state stops being
    finite. ``mcarl.export`` stores one as a deploy bundle's check.npz."""
    io = _PolicyIO(policy)
    cmds = parse_commands(commands)
    jn = float(io.cfg.init.joint_noise) if joint_noise is None else float(joint_noise)
    B = _Batch(io, [model], cmds, 1, seed, jn)
    T = int(round(seconds / io.dt))
    if T < 1:
        raise ValueError(f"trace: seconds={seconds} is less than one policy step ({io.dt} s)")
    rec = {k: [] for k in TRACE_KEYS}
    history = np.zeros((B.N, io.history_len, io.state_size), np.float32)
    phase = np.zeros(B.N, np.float32)
    dphase = np.float32(io.gait_frequency * io.dt)
    last_a = np.zeros((B.N, 12), np.float32)
    zero_noise = np.zeros((B.N, io.state_size), np.float32)
    everyone = np.arange(B.N)
    for t in range(T):
        _, w_base, gravity, _ = _kinematics(B.raw, B.down)
        obs, act = io.fn(policy, B.raw_obs(last_a), history, t == 0, phase, B.fixed,
                         zero_noise)
        a = io.applied(np.clip(np.asarray(act, np.float32), -io.clip_actions, io.clip_actions),
                       last_a)
        target = io.targets(B, a)
        rec["gyro"].append(w_base.copy())
        rec["gravity"].append(gravity.copy())
        rec["q"].append(B.raw[:, _Q].copy())
        rec["qd"].append(B.raw[:, _QD].copy())
        rec["command"].append(B.commands.copy())
        rec["action"].append(a)
        rec["q_target"].append(target.astype(np.float32))
        bad = np.zeros(B.N, bool)
        B.step_envs(everyone, B.signs * target.astype(np.float64) + B.offsets, bad)
        if bad.any() or not np.all(np.isfinite(a)):
            raise ValueError(f"trace: {model.name}: the state diverged at policy step {t} "
                             f"(commands {cmds[bad].tolist()})")
        rec["height"].append(B.raw[:, _POS][:, 2] - model.floor_z)
        history, last_a = np.asarray(obs["history"]), a
        phase = np.mod(phase + dphase, np.float32(1.0)).astype(np.float32)
    return {k: np.swapaxes(np.stack(v), 0, 1) for k, v in rec.items()}


def sim2sim(policy, robot: Optional[str] = None, *, mjcf=None, joint_map=None, morph=None,
            ctrl=None,
            commands=DEFAULT_COMMANDS, num_envs: int = 4, seconds: float = 8.0,
            settle_seconds: float = 2.0, seed: int = 0, options=None,
            collisions: str = "all", frictionloss: bool = True, model_edit=None,
            video: Optional[str] = None, video_command: int = -1, threads: int = 2,
            init_qpos=None, init_qvel=None, joint_noise: Optional[float] = None,
            min_height: float = MIN_HEIGHT, max_tilt_deg: float = MAX_TILT_DEG,
            record: bool = False, push: Optional[Push] = None,
            heading_hold: Optional[float] = None, latency: float = 0.0,
            obs_noise: float = 0.0,
            noise_sensors: Sequence[str] = NOISE_SENSORS,
            contact_bodies: Sequence[str] = (),
            watch_bodies: Sequence[str] = WATCH_BODIES) -> Sim2SimResult:
    """Run the deployed ``policy`` in MuJoCo C on one model; per-command metrics.

    ``policy``: a ``Policy`` (``mcarl.load_policy``), or a deploy bundle (``load_bundle(path)``
    or the bundle directory's path), run through the bundle's own NumPy controller.
    ``prepare_model`` arguments (robot, mjcf, joint_map, morph, ctrl, options, collisions,
    frictionloss, model_edit) build the model, ``evaluate`` arguments the rollout (latency,
    obs_noise, noise_sensors, contact_bodies and watch_bodies included); see the module
    docstring. ``robot`` defaults to "go1" for a Policy; for a bundle it is the bundle's robot
    (another one is a ValueError) and ``morph`` / ``ctrl`` default to the bundle's vectors.
    """
    if isinstance(policy, (str, os.PathLike)):
        policy = load_bundle(policy)
    vectors = (policy.model_kwargs(robot, morph, ctrl) if isinstance(policy, BundlePolicy)
               else dict(robot="go1" if robot is None else robot, morph=morph, ctrl=ctrl))
    mm = prepare_model(**vectors, mjcf=mjcf, joint_map=joint_map, options=options,
                       collisions=collisions, frictionloss=frictionloss, model_edit=model_edit)
    return evaluate(policy, [mm], commands, num_envs=num_envs, seconds=seconds,
                    settle_seconds=settle_seconds, seed=seed, threads=threads,
                    joint_noise=joint_noise, init_qpos=init_qpos, init_qvel=init_qvel,
                    min_height=min_height,
                    max_tilt_deg=max_tilt_deg, video=video, video_command=video_command,
                    record=record, push=push, heading_hold=heading_hold, latency=latency,
                    obs_noise=obs_noise, noise_sensors=noise_sensors,
                    contact_bodies=contact_bodies, watch_bodies=watch_bodies)[0]


class _CallableModule(types.ModuleType):
    """``mcarl.sim2sim`` is this module once imported; calling it calls ``sim2sim``."""

    def __call__(self, *args, **kwargs):
        return sim2sim(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableModule
