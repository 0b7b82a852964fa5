"""Left-right mirror symmetry of the joystick env: the map of observations and actions under a
reflection of the world in the robot's sagittal (x-z) plane.

The generated robots are mirror-symmetric but for the Unitree trunks' URDF inertials (Go1's
COM 2 mm and A1's 2.2 mm off the mid-plane in y, small products of inertia; Go2's products
only; Mini Cheetah exact): the legs are generated from one leg's data, mirrored in y
(systems/mjcf.py). So if the robot in state s is driven by action a, the mirrored robot in
state M_s(s) driven by M_a(a) moves as the mirror image (tests/test_symmetry.py, in MuJoCo C,
with those trunks made symmetric). A policy with pi(M_s s) = M_a pi(s)
therefore has no preferred side: it cannot drift or turn one way more than the other on a
symmetric robot. Nothing in PPO asks for that, and our policies turn 10-70 deg in 8 s walking
straight, each seed its own way (a bias, not a model asymmetry: the sign varies between
independent runs; docs/results_notes.md). The learner's mirror loss (``ppo.mirror_coef``,
ppo/train.py) pulls pi(M_s s) towards M_a pi(s) on the rollout's states, as rsl_rl's symmetry
extension does (``mirror_loss_coeff``; Mittal et al. 2024, "Symmetry Considerations for
Learning Task Symmetric Robot Policies").

The maps (joint order FR, FL, RR, RL x (hip, thigh, calf), Unitree signs: every abduction axis
+x, thigh and knee axes +y):

* joints (positions relative to the default pose, velocities, actions): the left and right
  legs swap (FR <-> FL, RR <-> RL) and the abduction angle changes sign; thigh and knee keep
  theirs. The default pose is itself mirror-symmetric (left abduction +0.1, right -0.1), so the
  relative angles mirror the same way.
* base angular velocity (an axial vector): (wx, wy, wz) -> (-wx, wy, -wz).
* gravity in the base frame, base linear velocity: (x, y, z) -> (x, -y, z).
* command (vx, vy, wz) -> (vx, -vy, -wz).
* gait clock sin(2 pi phi_i): the feet swap as the legs do (for the trot, pace, bound or
  pronk offsets the mirrored clock is the same clock half a period, or no time, later: a
  state the env visits).
* privileged: the trunk COM shift's y changes sign (the shift is added to the base robot's
  COM, so on Go1 / A1 the mirror of a shift d_y is -d_y - 2 c_y, c_y = 2 mm; the map takes
  -d_y: 0.04 of the normalised range), the 12 motor strengths swap as the legs do, the base linear velocity as above; every other factor (friction, restitution, payload,
  joint damping / friction / armature scales per joint type, latency, contact softness, the
  body factors: per joint type or link, the same on the four legs, the leg COM shift already
  outward-positive) is a scalar of the whole robot and stays.
* morph vector: the hip limits, one [lower, upper] for all four legs in Unitree signs,
  become [-upper, -lower] (a sampled range not centred on 0 is the mirror image of another
  one); every other field (lengths, masses, thigh / calf limits) stays. ctrl vector, robot
  id: properties of the whole robot, unchanged.

The privileged and morph entries are normalised to [-1, 1] by their ranges (observations.py,
joystick.py), so a sign change of a physical value x is applied as x -> -x in physical units
(a range not centred on 0 maps it to another normalised value).
"""
from __future__ import annotations

from typing import Callable, Dict, Mapping

import jax.numpy as jnp
import numpy as np

from mcarl.envs import observations as obslib
from mcarl.systems import morphology

# leg i of the mirrored robot is leg LEG_SWAP[i] of the original (FR, FL, RR, RL)
LEG_SWAP = (1, 0, 3, 2)
JOINT_PERM = np.array([3 * LEG_SWAP[j // 3] + j % 3 for j in range(12)])
JOINT_SIGN = np.tile(np.array([-1.0, 1.0, 1.0], np.float32), 4)


def mirror_joints(x):
    """A [..., 12] joint vector (positions relative to the default pose, velocities, actions)
    of the mirrored robot."""
    return x[..., JOINT_PERM] * JOINT_SIGN


def _state_map():
    """(perm, sign) of the 45-D state observation: mirrored[i] = sign[i] * s[perm[i]]."""
    perm = np.arange(obslib.STATE_SIZE)
    sign = np.ones(obslib.STATE_SIZE, np.float32)
    L = obslib.STATE_LAYOUT
    sign[L["ang_vel"].start + np.array([0, 2])] = -1.0      # wx, wz
    sign[L["gravity"].start + 1] = -1.0                      # gy
    sign[L["command"].start + np.array([1, 2])] = -1.0       # vy, wz
    for part in ("dof_pos", "dof_vel", "last_action"):
        s = L[part].start
        perm[s:s + 12] = s + JOINT_PERM
        sign[s:s + 12] = JOINT_SIGN
    return perm, sign


STATE_PERM, STATE_SIGN = _state_map()


def mirror_state(s):
    """A [..., 45] state observation (or a [..., H, 45] history) of the mirrored robot."""
    return s[..., STATE_PERM] * STATE_SIGN


def mirror_clock(c):
    """The [..., 4] gait clock (one entry per foot) of the mirrored robot."""
    return c[..., np.array(LEG_SWAP)]


def _physical(n, low, high):
    """The physical value of an entry ``morphology.normalise`` mapped from [low, high]."""
    return low + (n + 1.0) * 0.5 * (high - low)


def make_mirror_privileged(factor_ranges: Mapping) -> Callable:
    """The mirror of the privileged vector (observations.privileged_layout of these ranges)."""
    layout, size = obslib.privileged_layout(factor_ranges)
    perm = np.arange(size)
    ms = layout["motor_strength"].start
    perm[ms:ms + 12] = ms + JOINT_PERM
    sign = np.ones(size, np.float32)
    sign[layout["lin_vel"].start + 1] = -1.0
    # the COM shift's y: x -> -x in metres, i.e. n -> normalise(-denormalise(n))
    lo, hi = (np.broadcast_to(np.asarray(v, np.float32), (3,))[1]
              for v in factor_ranges["com_displacement"])
    i_com = layout["com_displacement"].start + 1

    def mirror(p):
        x = _physical(p[..., i_com], lo, hi)  # (an empty range: normalise gives 0 again)
        return (p[..., perm] * sign).at[..., i_com].set(morphology.normalise(-x, lo, hi))

    return mirror


def make_mirror_morph(low, high) -> Callable:
    """The mirror of the normalised morph vector (``morphology.normalise`` by ``low`` /
    ``high``, [14] each): the hip limits (lower, upper) -> (-upper, -lower)."""
    low, high = np.asarray(low, np.float32), np.asarray(high, np.float32)
    i_lo, i_hi = morphology.MORPH_INDEX["hip_lower"], morphology.MORPH_INDEX["hip_upper"]

    def mirror(m):
        x = _physical(m, low, high)
        x = x.at[..., i_lo].set(-x[..., i_hi]).at[..., i_hi].set(-x[..., i_lo])
        return morphology.normalise(x, low, high)

    return mirror


def make_mirror_obs(factor_ranges: Mapping, morph_ranges=None) -> Callable[[Dict], Dict]:
    """obs dict -> the mirrored robot's obs dict (every part the env emits; ctrl and robot_id
    pass through). ``morph_ranges``: (low, high) the morph part is normalised by (the env's
    ``ranges.morph_low`` / ``morph_high``); None leaves the morph part as it is."""
    mirror_priv = make_mirror_privileged(factor_ranges)
    maps = {"state": mirror_state, "history": mirror_state, "clock": mirror_clock,
            "privileged": mirror_priv}
    if morph_ranges is not None:
        maps["morph"] = make_mirror_morph(*morph_ranges)

    def mirror(obs):
        return {k: (maps[k](jnp.asarray(v)) if k in maps else v) for k, v in obs.items()}

    return mirror
