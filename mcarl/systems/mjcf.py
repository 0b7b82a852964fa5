"""RobotSpec (+ optional morphology / control overrides) -> MJCF string -> MjModel -> brax System.

The XML is generated from the spec at call time (no files on disk). Overrides are applied to the
spec in NumPy with the rules of rules.py *before* writing the XML, so MuJoCo C compiling
``to_mjcf(robot, morph, ctrl)`` is the ground truth for ``edit.apply(load_system(robot), morph,
ctrl)``.

Model layout (all robots)
-------------------------
* worldbody: plane geom "floor", a light; body "trunk" (freejoint "root", box geom "trunk",
  site "imu"); per leg LEG in FR, FL, RR, RL: bodies "{LEG}_hip" (joint "{LEG}_hip_joint", axis
  +x), "{LEG}_thigh" ("{LEG}_thigh_joint", +y), "{LEG}_calf" ("{LEG}_calf_joint", +y) and
  "{LEG}_foot" (welded to the calf, own mass, sphere geom "{LEG}_foot"). Geoms of a link are
  named after its body.
* 12 ``general`` actuators "{LEG}_{hip,thigh,calf}" in joint order: PD position servos,
  ctrl = joint target (not ctrl-limited), force-limited to +-torque limit.
* Options tuned for MJX: timestep 0.005, Euler (joint damping integrated implicitly), Newton
  with few iterations, pyramidal cones (``SimOptions``: timestep, cone and impratio can be set,
  e.g. for sim-to-sim checks).
* Joints carry the spec's damping, armature and frictionloss (the vendor-grade joint model,
  specs.py); ``frictionloss=False`` leaves the dry friction out (no friction rows in MJX).
* Collisions: only floor-robot pairs exist (floor contype 1 / conaffinity 0, robot geoms
  contype 0). ``collisions="feet"`` (default): only the feet have conaffinity 1;
  ``collisions="all"``: trunk, hip, thigh and calf geoms too (full-body contact).
  The floor has priority 1, so its friction (1.0, legged_gym's terrain friction, LG_BASE) is
  used for every contact; condim 3.
* Keyframe "home": the default pose at the standing height of the (overridden) morphology, with
  ctrl = the default pose.
"""
from __future__ import annotations

import dataclasses
from typing import Optional

import mujoco
import numpy as np

from mcarl.systems import morphology as _morph
from mcarl.systems import rules
from mcarl.systems.specs import JOINTS, LEG_SIGNS, LEGS, RobotSpec, get_spec

COLLISIONS = ("feet", "all")
CONES = ("pyramidal", "elliptic")


@dataclasses.dataclass(frozen=True)
class SimOptions:
    """MuJoCo <option> values (MJX-friendly, like mujoco_playground's go1_mjx_feetonly, PG_XML).

    iterations 4 / ls_iterations 8: an upper bound (the solve exits early on convergence); with
    impratio 1 standing converges within 1 iteration (Go2 after 8 s: 0.2278 m with 1 / 5, 4 / 8
    and 50 / 50), with impratio 100 1 / 5 was 6 mm off the converged stance and 4 / 8 exact.
    All four robots stand (tests/test_systems_physics.py) and MJX matches MuJoCo C to ~1e-6
    over 50 steps.
    """

    timestep: float = 0.005  # paper sim dt (= legged_gym / walk-these-ways)
    iterations: int = 4
    ls_iterations: int = 8
    floor_friction: float = 1.0
    # frictional-to-normal impedance ratio. MuJoCo's default 1: with 100 (menagerie, MEN_GO2_MJX)
    # MuJoCo C creeps far less in stance, but MJX 3.17 (pyramidal, 4 iterations) flipped the
    # Unitree robots over within 2 s and departed from C by 0.2 in qpos after 50 steps, so it is
    # left at 1; the cost is a slow stance creep of the soft friction (Go2 under Kp 20 sinks
    # 0.241 -> 0.228 m between 2 s and 8 s while its feet slide outward ~3 cm).
    impratio: float = 1.0
    cone: str = "pyramidal"  # or "elliptic" (menagerie's vendor-grade models, with impratio 100)

    def __post_init__(self):
        if self.cone not in CONES:
            raise ValueError(f"SimOptions.cone must be one of {CONES}, got {self.cone!r}")
        if not self.timestep > 0:
            raise ValueError(f"SimOptions.timestep must be > 0, got {self.timestep!r}")


def _f(x) -> str:
    """Exact decimal for XML (round-trips float64)."""
    return " ".join(f"{float(v):.17g}" for v in np.atleast_1d(np.asarray(x, dtype=np.float64)))


@dataclasses.dataclass(frozen=True)
class Resolved:
    """Physical parameters of one model after applying overrides (NumPy, per link type)."""

    spec: RobotSpec
    lengths: np.ndarray  # [3] hip_to_thigh, thigh, calf
    masses: dict  # hip, thigh, calf, foot, trunk
    coms: dict  # hip, thigh, calf (FL values, [3])
    inertias: dict  # hip, thigh, calf, foot ([3] diagonal); trunk ([6] full)
    ranges: np.ndarray  # [3, 2] hip, thigh, calf
    gains: tuple  # per joint type: (gain[3], bias_q[3], bias_qd[3])
    torque: np.ndarray  # [3]
    default_qpos: np.ndarray  # [12]
    height: float


def resolve(robot, morph=None, ctrl=None) -> Resolved:
    """Apply morph[14] / ctrl[8] overrides to a spec with the rules of rules.py (NumPy)."""
    s = get_spec(robot)
    m_true, c_true = _morph.robot_vectors(s)
    m = m_true if morph is None else _morph.check_vector(morph, "morph")
    c = c_true if ctrl is None else _morph.check_vector(ctrl, "ctrl")
    F, C = _morph.MORPH_FIELDS, _morph.CTRL_FIELDS
    for i in range(8):
        if m[i] < 0:
            raise ValueError(f"morph field {F[i]!r} must be >= 0, got {m[i]}")
    for j in range(3):
        if not m[8 + 2 * j] < m[9 + 2 * j]:
            raise ValueError(f"morph fields {F[8 + 2 * j]!r} < {F[9 + 2 * j]!r} required, "
                             f"got {m[8 + 2 * j]} >= {m[9 + 2 * j]}")
    for i in (0, 1, 4, 5, 6, 7):
        if c[i] < 0:
            raise ValueError(f"ctrl field {C[i]!r} must be >= 0, got {c[i]}")
    for i in (1, 2):
        if not m[i] > 0:
            raise ValueError(f"morph field {F[i]!r} must be > 0, got {m[i]}")
    spec_len = np.array([s.hip_to_thigh, s.thigh_length, s.calf_length])
    lengths = m[:3]
    stretch = lengths / spec_len
    links = {"hip": s.hip, "thigh": s.thigh, "calf": s.calf}
    new_mass = {"thigh": m[3], "calf": m[4], "hip": m[5]}
    axis = {"hip": 1, "thigh": 2, "calf": 2}
    sidx = {"hip": 0, "thigh": 1, "calf": 2}
    coms, inertias = {}, {}
    for name, link in links.items():
        ratio = rules.safe_ratio(new_mass[name], link.mass, np)
        k = stretch[sidx[name]]
        coms[name] = rules.stretch_com(np.array(link.com), k, axis[name], np)
        inertias[name] = rules.stretch_inertia(np.array(link.inertia), ratio, k, axis[name], np)
    inertias["foot"] = rules.sphere_inertia(m[6], s.foot_radius, np)
    trunk_ratio = rules.safe_ratio(m[7], s.trunk.mass, np)
    inertias["trunk"] = np.array(s.trunk.inertia) * trunk_ratio
    masses = dict(new_mass, foot=m[6], trunk=m[7])
    gain, bq, bqd = rules.pd_gains(c[0], c[1], c[4], np)
    gains = (np.full(3, gain), np.full(3, bq), np.full(3, bqd))
    q0 = np.array(s.default_qpos())
    height = float(rules.standing_height(q0, lengths[0], lengths[1], lengths[2],
                                         s.foot_radius, np))
    return Resolved(spec=s, lengths=lengths, masses=masses, coms=coms, inertias=inertias,
                    ranges=m[8:14].reshape(3, 2), gains=gains, torque=c[5:8].copy(),
                    default_qpos=q0, height=height)


def _leg_xml(r: Resolved, leg: str, geom_attr: dict, frictionloss: bool) -> str:
    s = r.spec
    sx, sy = LEG_SIGNS[leg]
    mirror = np.array([1.0, sy, 1.0])
    hip_com = r.coms["hip"] * mirror * np.array([sx, 1.0, 1.0])
    thigh_com = r.coms["thigh"] * mirror
    calf_com = r.coms["calf"] * mirror
    lh, lt, lc = r.lengths

    def joint(j, axis):
        k = JOINTS.index(j)
        fl = f' frictionloss="{_f(s.frictionloss[k])}"' if frictionloss else ""
        return (f'<joint name="{leg}_{j}_joint" type="hinge" axis="{axis}" '
                f'range="{_f(r.ranges[k])}" armature="{_f(s.armature[k])}" '
                f'damping="{_f(s.damping[k])}"{fl}/>')

    def inertial(pos, mass, diag):
        return f'<inertial pos="{_f(pos)}" mass="{_f(mass)}" diaginertia="{_f(diag)}"/>'

    hh = rules.capsule_half_length(lh, np)
    th = rules.capsule_half_length(lt, np)
    cc, ch = rules.calf_capsule(lc, s.foot_radius, np)
    return f"""
      <body name="{leg}_hip" pos="{_f([sx * s.hip_xy[0], sy * s.hip_xy[1], 0.0])}">
        {inertial(hip_com, r.masses["hip"], r.inertias["hip"])}
        {joint("hip", "1 0 0")}
        <geom name="{leg}_hip" type="capsule" size="{_f([s.hip_radius, hh])}" pos="{_f([0, sy * lh / 2, 0])}" zaxis="0 1 0" {geom_attr["hip"]}/>
        <body name="{leg}_thigh" pos="{_f([0.0, sy * lh, 0.0])}">
          {inertial(thigh_com, r.masses["thigh"], r.inertias["thigh"])}
          {joint("thigh", "0 1 0")}
          <geom name="{leg}_thigh" type="capsule" size="{_f([s.thigh_radius, th])}" pos="{_f([0, 0, -lt / 2])}" {geom_attr["thigh"]}/>
          <body name="{leg}_calf" pos="{_f([0.0, 0.0, -lt])}">
            {inertial(calf_com, r.masses["calf"], r.inertias["calf"])}
            {joint("calf", "0 1 0")}
            <geom name="{leg}_calf" type="capsule" size="{_f([s.calf_radius, ch])}" pos="{_f([0, 0, -cc])}" {geom_attr["calf"]}/>
            <body name="{leg}_foot" pos="{_f([0.0, 0.0, -lc])}">
              {inertial([0.0, 0.0, 0.0], r.masses["foot"], r.inertias["foot"])}
              <geom name="{leg}_foot" type="sphere" size="{_f(s.foot_radius)}" {geom_attr["foot"]}/>
            </body>
          </body>
        </body>
      </body>"""


def to_mjcf(robot, morph=None, ctrl=None, collisions: str = "feet", *,
            frictionloss: bool = True, options: Optional[SimOptions] = None,
            foot_floors: bool = False) -> str:
    """MJCF string of ``robot`` (name in ROBOTS or a RobotSpec) with optional overrides.

    morph: [14] (MORPH_FIELDS) or None for the robot's true vector; ctrl: [8] (CTRL_FIELDS) or
    None. collisions: "feet" (only foot-floor contacts) or "all" (trunk/thigh/calf also touch
    the floor). frictionloss: write the spec's joint dry friction (default; adds 12 constraint
    rows in MJX). foot_floors: one more floor plane per foot, ``{LEG}_floor`` (the floor's
    contact parameters), that only that foot touches (the foot no longer touches the floor,
    which the other collision geoms still do): the env's uneven ground moves each foot's plane
    under it (envs/terrain.py); where they stay at z = 0 the model is the flat floor's.
    """
    if collisions not in COLLISIONS:
        raise ValueError(f"collisions must be one of {COLLISIONS}, got {collisions!r}")
    if not isinstance(frictionloss, bool):
        raise ValueError(f"frictionloss must be a bool, got {frictionloss!r}")
    opt = options or SimOptions()
    r = resolve(robot, morph, ctrl)
    s = r.spec
    touch = 'contype="0" conaffinity="1" condim="3" group="3"'
    body_geom = touch if collisions == "all" else 'contype="0" conaffinity="0" group="3"'
    geom_attr = {"hip": body_geom, "thigh": body_geom, "calf": body_geom, "foot": touch}
    floor_attr = (f'size="0 0 0.05" condim="3" priority="1" '
                  f'friction="{_f([opt.floor_friction, 0.005, 0.0001])}"')
    # foot_floors: collision bit 2 << k for foot k and its own floor only
    foot_attr = [touch.replace('conaffinity="1"', f'conaffinity="{2 << k}"') if foot_floors
                 else touch for k in range(len(LEGS))]
    legs = "".join(_leg_xml(r, leg, dict(geom_attr, foot=foot_attr[k]), frictionloss)
                   for k, leg in enumerate(LEGS))
    floors = "".join(f'\n    <geom name="{leg}_floor" type="plane" contype="{2 << k}" '
                     f'conaffinity="0" group="4" {floor_attr}/>'
                     for k, leg in enumerate(LEGS) if foot_floors)
    t = s.trunk
    gain, bq, bqd = r.gains
    acts = []
    for leg in LEGS:
        for k, j in enumerate(JOINTS):
            acts.append(
                f'<general name="{leg}_{j}" joint="{leg}_{j}_joint" gaintype="fixed" '
                f'biastype="affine" gainprm="{_f(gain[k])}" biasprm="{_f([0.0, bq[k], bqd[k]])}" '
                f'ctrllimited="false" forcelimited="true" '
                f'forcerange="{_f([-r.torque[k], r.torque[k]])}"/>')
    acts = "\n    ".join(acts)
    q0 = r.default_qpos
    key_qpos = _f(np.concatenate([[0.0, 0.0, r.height, 1.0, 0.0, 0.0, 0.0], q0]))
    return f"""<mujoco model="{s.name}">
  <compiler angle="radian" autolimits="true" inertiafromgeom="false"/>
  <option timestep="{_f(opt.timestep)}" integrator="Euler" solver="Newton" iterations="{opt.iterations}" ls_iterations="{opt.ls_iterations}" cone="{opt.cone}" impratio="{_f(opt.impratio)}"/>
  <worldbody>
    <light name="sun" pos="0 0 3" dir="0 0 -1" directional="true"/>
    <geom name="floor" type="plane" contype="1" conaffinity="0" {floor_attr}/>{floors}
    <body name="trunk" pos="{_f([0.0, 0.0, r.height])}">
      <freejoint name="root"/>
      <inertial pos="{_f(t.com)}" mass="{_f(r.masses["trunk"])}" fullinertia="{_f(r.inertias["trunk"])}"/>
      <geom name="trunk" type="box" size="{_f(t.box_half)}" {body_geom}/>
      <site name="imu" pos="{_f(t.imu_pos)}"/>{legs}
    </body>
  </worldbody>
  <actuator>
    {acts}
  </actuator>
  <keyframe>
    <key name="home" qpos="{key_qpos}" ctrl="{_f(q0)}"/>
  </keyframe>
</mujoco>
"""


def load_mj_model(robot, morph=None, ctrl=None, collisions: str = "feet", **kwargs) -> mujoco.MjModel:
    """mujoco.MjModel compiled by MuJoCo C from ``to_mjcf(robot, morph, ctrl, collisions)``."""
    return mujoco.MjModel.from_xml_string(to_mjcf(robot, morph, ctrl, collisions, **kwargs))


def load_system(robot, morph=None, ctrl=None, collisions: str = "feet", **kwargs):
    """brax System (an mjx.Model subclass; works with mjx.step) of the generated model."""
    import warnings

    from brax.io import mjcf as brax_mjcf

    mj = load_mj_model(robot, morph, ctrl, collisions, **kwargs)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*Brax System.*")
        return brax_mjcf.load_model(mj)
