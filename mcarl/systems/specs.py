"""One ``RobotSpec`` record per quadruped: every figure the MJCF generator needs, each cited.

A new quadruped is one new record in ``_SPECS`` (see docs/systems.md, "Add a fifth quadruped").

Conventions (docs/architecture.md)
----------------------------------
* Leg order FR, FL, RR, RL; per leg (hip = abduction, thigh, calf); Unitree signs for every robot:
  abduction axis +x, thigh and calf axes +y (positive thigh swings the foot backward, the knee
  angle is negative in stance). Mini Cheetah's URDF uses -y for thigh/knee; its angles, limits
  and default pose are converted here (thigh and knee signs flipped; a range [a, b] becomes
  [-b, -a]).
* Leg-link records hold the **FL** (front-left) values in the link frame. Mirroring (the
  Unitree URDF rule, robots.md section 5): right legs negate the y of the hip offset, the
  hip->thigh offset and every link COM; rear legs negate the x of the hip offset and of the hip
  link COM. Products of inertia are not stored (see below), so no inertia sign flips are needed.
* Leg-link inertias are the **diagonal of the URDF inertia in the link frame**: the products of
  inertia are dropped (they are <= 15 % of the diagonal for every link here). This keeps each
  leg body's principal frame equal to its link frame, so stretching a link along its axis (the
  morphology edit, rules.py) stays a per-axis operation that MuJoCo C and the JAX edit agree on
  exactly. The trunk keeps its full URDF inertia (``fullinertia``): the trunk is only ever
  mass-scaled, which leaves its principal frame unchanged.
* Rotor links (the Go1 / Go2 URDFs carry 0.089 kg rotor bodies) are not separate bodies: their
  spin inertia enters as joint armature and their mass is merged into the link that carries
  them (``with_rotor``: the thigh rotor sits in the hip link, the calf rotor in the thigh link,
  as in the manufacturer's URDF and menagerie's Go1, MEN_GO1 hip 0.68 = 0.591 + 0.089). The
  abduction rotor is fixed to the trunk and, as in menagerie, dropped.

Actuators and joints (the "vendor-grade" joint model, on by default in every generated MJCF):
passive joint damping, dry friction (frictionloss) and armature are those of the public
vendor-grade MJCF models (menagerie MEN_GO1 / MEN_GO2 / MEN_A1: damping 1 on the abduction and
2 on thigh and knee, armature 0.01, frictionloss 0.2), Mini Cheetah's from Cheetah-Software
(CS: damping 0.01, dry friction 0.2, armature J*N^2). URDFs carry zero damping and friction;
the env randomises all three around these nominal values (envs/factors.py).

Source keys are those of shared/robots/robots.md (UR_GO1, UR_GO2, LG, CS, WTW_MC, WTW_CFG, ...).
"""
from __future__ import annotations

import dataclasses
from typing import Mapping, Tuple

LEGS: Tuple[str, ...] = ("FR", "FL", "RR", "RL")
JOINTS: Tuple[str, ...] = ("hip", "thigh", "calf")
# leg -> (x sign, y sign) of the hip joint origin in the trunk frame.
LEG_SIGNS: Mapping[str, Tuple[float, float]] = {
    "FR": (1.0, -1.0),
    "FL": (1.0, 1.0),
    "RR": (-1.0, -1.0),
    "RL": (-1.0, 1.0),
}

Vec3 = Tuple[float, float, float]


@dataclasses.dataclass(frozen=True)
class Link:
    """Mass properties of one leg link (FL values, link frame, principal axes = link axes)."""

    mass: float  # kg
    com: Vec3  # m, in the link (body) frame
    inertia: Vec3  # kg m^2, (ixx, iyy, izz) about the COM


def with_rotor(link: Link, rotor_mass: float, rotor_pos: Vec3, rotor_inertia: Vec3) -> Link:
    """``link`` with a rotor (point mass at ``rotor_pos`` in the link frame, own diagonal
    inertia ``rotor_inertia``) merged in: mass added, COM moved, diagonal inertia about the new
    COM by the parallel-axis rule (products of inertia dropped, as for every leg link)."""
    m0, mr = link.mass, rotor_mass
    m = m0 + mr
    c0, pr = link.com, rotor_pos
    com = tuple((m0 * a + mr * b) / m for a, b in zip(c0, pr))

    def shifted(inertia, mass, p):
        d = [p[i] - com[i] for i in range(3)]
        return tuple(inertia[i] + mass * (sum(x * x for x in d) - d[i] * d[i]) for i in range(3))

    i0 = shifted(link.inertia, m0, c0)
    i1 = shifted(rotor_inertia, mr, pr)
    return Link(m, com, tuple(a + b for a, b in zip(i0, i1)))


@dataclasses.dataclass(frozen=True)
class Trunk:
    """Trunk (base) mass properties: full inertia (ixx, iyy, izz, ixy, ixz, iyz) about the COM."""

    mass: float
    com: Vec3
    inertia: Tuple[float, float, float, float, float, float]
    box_half: Vec3  # collision / visual box half extents, m
    imu_pos: Vec3  # "imu" site position in the trunk frame, m


@dataclasses.dataclass(frozen=True)
class RobotSpec:
    """Everything the MJCF generator needs for one quadruped (SI units, Unitree conventions)."""

    name: str
    why_source: str  # which source the record follows and why
    sources: Mapping[str, str]  # field -> source key(s) of robots.md
    # kinematics
    hip_xy: Tuple[float, float]  # |x|, |y| of the abduction joint origins in the trunk frame
    hip_to_thigh: float  # lateral hip(abduction) -> thigh joint offset, m
    thigh_length: float  # thigh joint -> calf (knee) joint, m (along -z at zero angles)
    calf_length: float  # knee -> foot centre, m (along -z at zero angles)
    foot_radius: float  # foot collision sphere, m
    # mass properties
    trunk: Trunk
    hip: Link
    thigh: Link
    calf: Link
    foot_mass: float  # kg; foot inertia is that of a solid sphere, 2/5 m r^2 (rules.py)
    # joint limits, Unitree convention (rad): same range on all four legs
    hip_range: Tuple[float, float]
    thigh_range: Tuple[float, float]
    calf_range: Tuple[float, float]
    # drive
    torque_limits: Vec3  # hip, thigh, calf (N m)
    armature: Vec3  # reflected rotor inertia J*N^2 per joint (kg m^2)
    damping: Vec3  # passive joint damping (N m s / rad)
    frictionloss: Vec3  # dry friction (N m)
    # RL control defaults (the true control vector)
    kp: float
    kd: float
    action_scale: float
    hip_scale: float
    motor_strength: float
    # default standing pose: left abduction (right = -), front thigh, rear thigh, calf
    default_pose: Tuple[float, float, float, float]
    # primitive-geom radii (approximations of the link meshes, not cited figures)
    hip_radius: float = 0.04
    thigh_radius: float = 0.02
    calf_radius: float = 0.012

    def __post_init__(self):
        for f in ("hip_to_thigh", "thigh_length", "calf_length", "foot_radius"):
            if not getattr(self, f) > 0:
                raise ValueError(f"RobotSpec.{f} must be > 0, got {getattr(self, f)}")
        if not self.calf_radius < self.foot_radius:
            raise ValueError(
                "RobotSpec.calf_radius must be < foot_radius (the foot must be the lowest point)"
            )
        for f in ("hip_range", "thigh_range", "calf_range"):
            lo, hi = getattr(self, f)
            if not lo < hi:
                raise ValueError(f"RobotSpec.{f} must have lower < upper, got {(lo, hi)}")

    def default_qpos(self) -> Tuple[float, ...]:
        """12 joint angles of the default pose, order FR, FL, RR, RL x (hip, thigh, calf)."""
        abd, front, rear, calf = self.default_pose
        out = []
        for leg in LEGS:
            sx, sy = LEG_SIGNS[leg]
            out += [abd * sy, front if sx > 0 else rear, calf]
        return tuple(out)


# Reflected rotor inertia of the Unitree Go1 motor, J = 1.11842e-4 kg m^2 (UR_GO1 rotor links),
# times N^2 with N = 6 (hip, thigh) and 9 (knee) as used by mjlab (MJLAB); the real gear ratios
# are UNVERIFIED (robots.md). Go2's URDF carries the same rotor; A1 has no rotor figure in any
# source read, so the same estimate is used.
_UNITREE_ARMATURE_DERIVED = (1.11842e-4 * 6**2, 1.11842e-4 * 6**2, 1.11842e-4 * 9**2)
# What the vendor-grade MJCF models use (MEN_GO1, MEN_GO2, MEN_A1: 0.01 on every joint). With the
# unverified gear ratios J*N^2 gives 0.004-0.010 (N 6 to 9.5); 0.01 is the value the public
# vendor-grade models run with, and the env randomises it x[0.3, 2.5] (envs/config.py).
_UNITREE_ARMATURE = (0.01, 0.01, 0.01)
# Passive joint damping of the vendor-grade models: MEN_GO1 / MEN_A1 1 (abduction), 2 (thigh,
# knee); MEN_GO2 2 on every joint. URDFs carry 0.
_MEN_DAMPING = (1.0, 2.0, 2.0)
# Unitree rotor body (UR_GO1 rotor links, same in UR_GO2): 0.089 kg, inertia 1.11842e-4 about the
# spin axis (y for thigh and calf rotors), 5.9647e-5 about the others. FL mounting: the thigh
# rotor in the hip link at (0, -0.00015, 0), the calf rotor in the thigh link at (0, -0.03235, 0).
_ROTOR_MASS = 0.089
_ROTOR_INERTIA = (5.9647e-5, 1.11842e-4, 5.9647e-5)
# RL PD gains. walk-these-ways' Kp 20 / Kd 0.5 (WTW_CFG, tuned in Isaac Gym on joints with no
# passive damping) cannot drive a leg with the vendor damping (2 N m s/rad) through a 3 Hz trot
# (measured: peak joint speed 4 rad/s instead of 9-14, sim-to-sim falls, issue 10). Kp 30 is the
# upper end of the paper's Table 1 stiffness range [20, 30] (mujoco_playground and mjlab use 35
# on Go1 with damped MJCF joints, PG / MJLAB); Kd 0.5 as everywhere.
_KP = 30.0
# Action scale (rad of PD target per unit action). With the vendor damping a leg needs ~20 N m
# to swing at 8 rad/s, i.e. a 0.67 rad target error at Kp 30: 2.7 units of action at
# walk-these-ways' 0.25, 1.3 at mujoco_playground's Go1 joystick 0.5 (PG, deployed on a real
# Go1). Measured: a 3M-step quickstart at 0.25 walked only where the sampled damping was low
# (grid: 0.85 m/s at a 1.0 m/s command with damping 0, 0.31 at the vendor damping 2) and its
# legs stood still (joint-angle std 0.006 rad) at 0.5 m/s on the nominal Go1.
_ACTION_SCALE = 0.5

GO1 = RobotSpec(
    name="go1",
    why_source=(
        "unitree_ros URDF (UR_GO1): the manufacturer's description, agreeing with menagerie "
        "and the playground on kinematics, limits and torques; walk-these-ways' Go1 URDF carries "
        "A1 limits and different masses (robots.md section 6)."
    ),
    sources={
        "kinematics": "UR_GO1 (= MEN_GO1, PG, WTW)",
        "foot_radius": "MEN_GO1 foot sphere 0.023 (UR_GO1 collision sphere 0.02)",
        "mass_properties": "UR_GO1 link inertials (FL); products of inertia dropped on legs; "
                           "thigh and calf rotors (UR_GO1 rotor links) merged into hip and "
                           "thigh (with_rotor; MEN_GO1 hip 0.68, thigh 1.009)",
        "limits": "UR_GO1 (= MEN_GO1, PG)",
        "torque_limits": "UR_GO1 (= MEN_GO1, PG forcerange)",
        "armature": "MEN_GO1 0.01 (J*N^2 from the UR_GO1 rotor: 0.004-0.010, N unverified)",
        "damping": "MEN_GO1 1 (abduction), 2 (thigh, knee)",
        "frictionloss": "MEN_GO1 0.2",
        "control": "Kp 30 (paper Table 1 upper; PG / MJLAB 35), Kd 0.5, action_scale 0.5 (PG), "
                   "hip_scale_reduction 0.5 (WTW_CFG)",
        "default_pose": "WTW_CFG (legged_gym convention)",
        "imu": "UR_GO1 imu joint (= PG)",
    },
    hip_xy=(0.1881, 0.04675),
    hip_to_thigh=0.08,
    thigh_length=0.213,
    calf_length=0.213,
    foot_radius=0.023,
    trunk=Trunk(
        mass=5.204,
        com=(0.0223, 0.002, -0.0005),
        inertia=(0.0168128557, 0.063009565, 0.0716547275, -0.0002296769, -0.0002945293,
                 -4.18731e-05),
        box_half=(0.1881, 0.04675, 0.057),  # 0.3762 x 0.0935 x 0.114 (UR_GO1 const.xacro)
        imu_pos=(-0.01592, -0.06659, -0.00617),
    ),
    hip=with_rotor(Link(0.591, (-0.005657, -0.008752, -0.000102),
                        (3.34008405e-4, 6.19101213e-4, 4.0057614e-4)),
                   _ROTOR_MASS, (0.0, -0.00015, 0.0), _ROTOR_INERTIA),
    thigh=with_rotor(Link(0.92, (-0.003342, -0.018054, -0.033451),
                          (4.431760472e-3, 4.485671726e-3, 7.40309489e-4)),
                     _ROTOR_MASS, (0.0, -0.03235, 0.0), _ROTOR_INERTIA),
    calf=Link(0.135862, (0.006197, 0.001408, -0.116695),
              (1.088793059e-3, 1.100428748e-3, 2.4787446e-5)),
    foot_mass=0.06,
    hip_range=(-0.863, 0.863),
    thigh_range=(-0.686, 4.501),
    calf_range=(-2.818, -0.888),
    torque_limits=(23.7, 23.7, 35.55),
    armature=_UNITREE_ARMATURE,
    damping=_MEN_DAMPING,
    frictionloss=(0.2, 0.2, 0.2),
    kp=_KP,
    kd=0.5,
    action_scale=_ACTION_SCALE,
    hip_scale=0.5,
    motor_strength=1.0,
    default_pose=(0.1, 0.8, 1.0, -1.5),
)

GO2 = RobotSpec(
    name="go2",
    why_source=(
        "unitree_ros URDF (UR_GO2): manufacturer's description; menagerie's Go2 calf mass "
        "(0.241352) has no match in it (UNRESOLVED), so the URDF link masses are used."
    ),
    sources={
        "kinematics": "UR_GO2 (= MEN_GO2)",
        "foot_radius": "UR_GO2 0.022 (its -0.002 x offset in the foot frame is dropped)",
        "mass_properties": "UR_GO2 link inertials (FL); products of inertia dropped on legs",
        "limits": "UR_GO2; thigh = intersection of front [-1.5708, 3.4907] and rear "
                  "[-0.5236, 4.5379] ranges (one range for all legs)",
        "torque_limits": "UR_GO2 (calf 45.43; the xacro's 35.55 is a Go1 copy)",
        "armature": "MEN_GO2 0.01",
        "damping": "MEN_GO2 2 (every joint)",
        "frictionloss": "MEN_GO2 0.2",
        "rotors": "UR_GO2 rotor links (0.089 kg) merged into hip and thigh (with_rotor)",
        "control": "Kp 30 (paper Table 1 upper; URLGYM_GO2 20), Kd 0.5, action_scale 0.5 (PG); "
                   "hip_scale 0.5 follows WTW_CFG (unitree_rl_gym has none, i.e. 1.0)",
        "default_pose": "URLGYM_GO2",
        "imu": "UR_GO2 (= MEN_GO2)",
    },
    hip_xy=(0.1934, 0.0465),
    hip_to_thigh=0.0955,
    thigh_length=0.213,
    calf_length=0.213,
    foot_radius=0.022,
    trunk=Trunk(
        mass=6.921,
        com=(0.021112, 0.0, -0.005366),
        inertia=(0.02448, 0.098077, 0.107, 0.00012166, 0.0014849, -3.12e-05),
        box_half=(0.1881, 0.04675, 0.057),
        imu_pos=(-0.02557, 0.0, 0.04232),
    ),
    hip=with_rotor(Link(0.678, (-0.0054, 0.00194, -0.000105), (4.8e-4, 8.84e-4, 5.96e-4)),
                   _ROTOR_MASS, (0.0, -0.00015, 0.0), _ROTOR_INERTIA),
    thigh=with_rotor(Link(1.152, (-0.00374, -0.0223, -0.0327), (5.84e-3, 5.8e-3, 1.03e-3)),
                     _ROTOR_MASS, (0.0, -0.03235, 0.0), _ROTOR_INERTIA),
    calf=Link(0.154, (0.00548, -0.000975, -0.115), (1.08e-3, 1.1e-3, 3.29e-5)),
    foot_mass=0.04,
    hip_range=(-1.0472, 1.0472),
    thigh_range=(-0.5236, 3.4907),
    calf_range=(-2.7227, -0.83776),
    torque_limits=(23.7, 23.7, 45.43),
    armature=_UNITREE_ARMATURE,
    damping=(2.0, 2.0, 2.0),
    frictionloss=(0.2, 0.2, 0.2),
    kp=_KP,
    kd=0.5,
    action_scale=_ACTION_SCALE,
    hip_scale=0.5,
    motor_strength=1.0,
    default_pose=(0.1, 0.8, 1.0, -1.5),
)

A1 = RobotSpec(
    name="a1",
    why_source=(
        "legged_gym A1 URDF (LG): the version the RL literature (legged_gym, walk-these-ways "
        "limits) trains on and the one menagerie's masses follow; the current unitree_ros A1 "
        "differs (6.0 kg trunk, 0.1805/0.0838 offsets)."
    ),
    sources={
        "kinematics": "LG a1.urdf (= MEN_A1)",
        "foot_radius": "LG 0.02",
        "mass_properties": "LG link inertials (FR values mirrored to FL); products dropped on legs",
        "limits": "LG (= UR_A1, MEN_A1)",
        "torque_limits": "UR_A1 33.5 on all joints (= MEN_A1, ISAACLAB); the LG URDF's "
                         "20/55/55 is noted in docs",
        "armature": "MEN_A1 0.01 (no A1 rotor figure in any source; rotor masses are in the "
                    "LG link masses)",
        "damping": "MEN_A1 1 (abduction), 2 (thigh, knee)",
        "frictionloss": "MEN_A1 0.2",
        "control": "Kp 30 (paper Table 1 upper; LG_A1_CFG 20), Kd 0.5, action_scale 0.5 (PG); "
                   "hip_scale 0.5 follows WTW_CFG",
        "default_pose": "LG_A1_CFG",
        "imu": "MEN_A1 imu site at the trunk origin",
    },
    hip_xy=(0.183, 0.047),
    hip_to_thigh=0.08505,
    thigh_length=0.2,
    calf_length=0.2,
    foot_radius=0.02,
    trunk=Trunk(
        mass=4.713,
        com=(0.012731, 0.002186, 0.000515),
        inertia=(0.01683993, 0.056579028, 0.064713601, 8.3902e-05, 0.000597679, 2.5134e-05),
        box_half=(0.1335, 0.097, 0.057),  # 0.267 x 0.194 x 0.114 (LG)
        imu_pos=(0.0, 0.0, 0.0),
    ),
    hip=Link(0.696, (-0.003311, 0.000635, 3.1e-05), (4.69246e-4, 8.0749e-4, 5.52929e-4)),
    thigh=Link(1.013, (-0.003237, -0.022327, -0.027326), (5.529065e-3, 5.139339e-3, 1.367788e-3)),
    calf=Link(0.166, (0.006435, 0.0, -0.107388), (2.997972e-3, 3.014022e-3, 3.2426e-5)),
    foot_mass=0.06,
    hip_range=(-0.802851455917, 0.802851455917),
    thigh_range=(-1.0471975512, 4.18879020479),
    calf_range=(-2.69653369433, -0.916297857297),
    torque_limits=(33.5, 33.5, 33.5),
    armature=_UNITREE_ARMATURE,
    damping=_MEN_DAMPING,
    frictionloss=(0.2, 0.2, 0.2),
    kp=_KP,
    kd=0.5,
    action_scale=_ACTION_SCALE,
    hip_scale=0.5,
    motor_strength=1.0,
    default_pose=(0.1, 0.8, 1.0, -1.5),
)

MINI_CHEETAH = RobotSpec(
    name="mini_cheetah",
    why_source=(
        "Cheetah-Software (CS) MiniCheetah.h for the body and link inertials (the WTW URDF's "
        "body iyy 0.36203 is a 10x typo of CS's 0.036203, and its simple URDF copies the A1 "
        "trunk); the foot from walk-these-ways' mini_cheetah_simple.urdf (WTW_MC: sphere r "
        "0.0175 at 0.19 below the knee), the only source with an explicit foot body."
    ),
    sources={
        "kinematics": "CS MiniCheetah.h (abad (0.19, 0.049), hip->thigh 0.062, thigh 0.209); "
                      "calf->foot 0.19 from WTW_MC simple URDF",
        "foot_radius": "WTW_MC simple URDF 0.0175",
        "mass_properties": "CS (left-leg values, mirrored in y); calf COM -0.061 (CS)",
        "limits": "WTW_MC URDF hip +-1.6, thigh +-2.6, knee +-2.6 (UNVERIFIED on hardware); "
                  "converted to Unitree signs ([a, b] -> [-b, -a], symmetric here)",
        "torque_limits": "WTW_MC URDF 18/18/26 (the robot SPI clamps 17/17/26)",
        "armature": "derived J*N^2, CS rotor J 63e-6, N 6/6/9.33",
        "damping": "CS joint damping 0.01",
        "frictionloss": "CS joint dry friction 0.2",
        "control": "Kp 30 (paper Table 1 upper; RLR_MC_CFG 20), Kd 0.5, action_scale 0.5 (PG), "
                   "hip_scale_reduction 0.5 (RLR_MC_CFG)",
        "default_pose": "RLR_MC_CFG (0.1, -0.8, 1.62) converted to (0.1, 0.8, -1.62)",
        "imu": "trunk origin (no IMU offset in any source)",
    },
    hip_xy=(0.19, 0.049),
    hip_to_thigh=0.062,
    thigh_length=0.209,
    calf_length=0.19,
    foot_radius=0.0175,
    trunk=Trunk(
        mass=3.3,
        com=(0.0, 0.0, 0.0),
        inertia=(0.011253, 0.036203, 0.042673, 0.0, 0.0, 0.0),
        box_half=(0.19, 0.049, 0.05),  # CS body dims 0.38 x 0.098 x 0.1
        imu_pos=(0.0, 0.0, 0.0),
    ),
    hip=Link(0.54, (0.0, 0.036, 0.0), (3.81e-4, 5.60e-4, 4.44e-4)),
    thigh=Link(0.634, (0.0, 0.016, -0.02), (1.983e-3, 2.103e-3, 4.08e-4)),
    # CS calf inertia diag (6, 248, 245)e-6 rotated by RY(pi/2) = (245, 248, 6)e-6 in the link frame
    calf=Link(0.064, (0.0, 0.0, -0.061), (2.45e-4, 2.48e-4, 6e-6)),
    foot_mass=0.0,
    hip_range=(-1.6, 1.6),
    thigh_range=(-2.6, 2.6),
    calf_range=(-2.6, 2.6),
    torque_limits=(18.0, 18.0, 26.0),
    armature=(63e-6 * 6**2, 63e-6 * 6**2, 63e-6 * 9.33**2),
    damping=(0.01, 0.01, 0.01),
    frictionloss=(0.2, 0.2, 0.2),
    kp=_KP,
    kd=0.5,
    action_scale=_ACTION_SCALE,
    hip_scale=0.5,
    motor_strength=1.0,
    default_pose=(0.1, 0.8, 0.8, -1.62),
    calf_radius=0.011,
)

_SPECS: Mapping[str, RobotSpec] = {s.name: s for s in (GO1, GO2, A1, MINI_CHEETAH)}
ROBOTS: Tuple[str, ...] = tuple(_SPECS)


def get_spec(robot) -> RobotSpec:
    """The RobotSpec of ``robot`` (a name in ROBOTS, or a RobotSpec, returned as is)."""
    if isinstance(robot, RobotSpec):
        return robot
    if robot not in _SPECS:
        raise ValueError(f"robot must be one of {ROBOTS} (or a RobotSpec), got {robot!r}")
    return _SPECS[robot]
