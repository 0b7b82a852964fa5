"""Morphology (14) and control (8) vectors of the paper's Table 1: layouts, presets, sampling.

Vector layouts
--------------
``MORPH_FIELDS`` (units): lengths (m) hip_to_thigh (lateral abduction->thigh offset),
thigh_to_calf (thigh length), calf_to_foot (calf length to the foot centre); per-link masses (kg,
the same on all four legs) thigh, calf, hip, foot, and the base (trunk) mass; joint limits (rad,
Unitree signs, the same on all four legs) hip/thigh/calf lower and upper.

``CTRL_FIELDS``: stiffness Kp (N m/rad), damping Kd (N m s/rad), action_scale (rad per unit
action), hip_scale (extra factor on the hip actions, walk-these-ways' hip_scale_reduction),
motor_strength (multiplies Kp and Kd), hip/thigh/calf torque limits (N m).

action_scale and hip_scale are not model quantities: the env applies them
(target = default + action * action_scale, x hip_scale on hip joints).

Presets
-------
* ``"paper"``: Table 1 exactly (the default). Caveats (docs/systems.md): hip_to_thigh [0, 0.08]
  and calf_to_foot [0, 0.213] start at 0 m (URDF-frame artefacts; a 0 m calf is not a leg);
  thigh upper [2.6, 4.189] and calf upper [-0.916, 2.6] mix sign conventions (Mini Cheetah's
  knee axis is flipped in its URDF); and several true robot values fall outside
  (``outside_preset``): e.g. Go2 hip_to_thigh 0.0955 > 0.08, Go1 thigh range [-0.686, 4.501],
  A1 limits by rounding (-0.80285 > -0.803).
* ``"span"``: spans the four robots' true vectors (``robot_vectors``) with a margin of
  10 % of the spread + 5 % of the largest magnitude per field; masses and lengths clipped at 0.
"""
from __future__ import annotations

from typing import Dict, Tuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mcarl.systems import specs as _specs

MORPH_FIELDS: Tuple[str, ...] = (
    "hip_to_thigh_length", "thigh_to_calf_length", "calf_to_foot_length",
    "thigh_mass", "calf_mass", "hip_mass", "foot_mass", "base_mass",
    "hip_lower", "hip_upper", "thigh_lower", "thigh_upper", "calf_lower", "calf_upper",
)
MORPH_UNITS: Tuple[str, ...] = ("m",) * 3 + ("kg",) * 5 + ("rad",) * 6
CTRL_FIELDS: Tuple[str, ...] = (
    "stiffness", "damping", "action_scale", "hip_scale", "motor_strength",
    "hip_torque", "thigh_torque", "calf_torque",
)
CTRL_UNITS: Tuple[str, ...] = ("N m/rad", "N m s/rad", "rad", "1", "1", "N m", "N m", "N m")
N_MORPH, N_CTRL = len(MORPH_FIELDS), len(CTRL_FIELDS)
MORPH_INDEX: Dict[str, int] = {f: i for i, f in enumerate(MORPH_FIELDS)}
CTRL_INDEX: Dict[str, int] = {f: i for i, f in enumerate(CTRL_FIELDS)}
PRESETS: Tuple[str, ...] = ("paper", "span")

# Paper Table 1 ("Morphological and control parameters used for vector generation").
_PAPER_MORPH = np.array([
    [0.0, 0.08], [0.2, 0.213], [0.0, 0.213],
    [0.634, 1.152], [0.064, 0.166], [0.510, 0.696], [0.0, 0.06], [3.3, 6.921],
    [-1.6, -0.803], [0.803, 1.6], [-2.6, -1.047], [2.6, 4.189], [-2.723, -2.6], [-0.916, 2.6],
])
_PAPER_CTRL = np.array([
    [20.0, 30.0], [0.35, 0.55], [0.20, 0.45], [0.3, 0.5], [0.9, 1.1],
    [16.0, 34.0], [16.0, 34.0], [24.0, 46.0],
])


@struct.dataclass
class Ranges:
    """Uniform sampling box for the two vectors: [low, high] per field (build with make_ranges)."""

    morph_low: jax.Array  # [14]
    morph_high: jax.Array  # [14]
    ctrl_low: jax.Array  # [8]
    ctrl_high: jax.Array  # [8]


def make_ranges(morph_low, morph_high, ctrl_low, ctrl_high) -> Ranges:
    """Validated Ranges: right lengths, finite, low <= high (ValueError naming the field)."""
    out = {}
    for name, x, fields in (
        ("morph_low", morph_low, MORPH_FIELDS), ("morph_high", morph_high, MORPH_FIELDS),
        ("ctrl_low", ctrl_low, CTRL_FIELDS), ("ctrl_high", ctrl_high, CTRL_FIELDS),
    ):
        a = np.asarray(x, dtype=np.float64)
        if a.shape != (len(fields),):
            raise ValueError(f"Ranges.{name} must have shape ({len(fields)},), got {a.shape}")
        if not np.all(np.isfinite(a)):
            bad = [fields[i] for i in np.flatnonzero(~np.isfinite(a))]
            raise ValueError(f"Ranges.{name} must be finite; non-finite fields: {bad}")
        out[name] = a
    for kind, fields in (("morph", MORPH_FIELDS), ("ctrl", CTRL_FIELDS)):
        lo, hi = out[f"{kind}_low"], out[f"{kind}_high"]
        for i in np.flatnonzero(lo > hi):
            raise ValueError(
                f"Ranges.{kind}: low must be <= high for field {fields[i]!r}, "
                f"got [{lo[i]}, {hi[i]}]"
            )
    return Ranges(**{k: jnp.asarray(v, dtype=jnp.float32) for k, v in out.items()})


def _vectors_np(robot) -> Tuple[np.ndarray, np.ndarray]:
    s = _specs.get_spec(robot)
    morph = np.array([
        s.hip_to_thigh, s.thigh_length, s.calf_length,
        s.thigh.mass, s.calf.mass, s.hip.mass, s.foot_mass, s.trunk.mass,
        *s.hip_range, *s.thigh_range, *s.calf_range,
    ], dtype=np.float64)
    ctrl = np.array([
        s.kp, s.kd, s.action_scale, s.hip_scale, s.motor_strength, *s.torque_limits,
    ], dtype=np.float64)
    return morph, ctrl


def robot_vectors(robot) -> Tuple[np.ndarray, np.ndarray]:
    """(morph[14], ctrl[8]) true vectors of a robot (name or RobotSpec), float64 NumPy.

    Sources: the RobotSpec record (specs.py cites each figure; control from the robot's RL config:
    WTW_CFG, URLGYM_GO2, LG_A1_CFG, RLR_MC_CFG; torque limits UR_GO1, UR_GO2, UR_A1, WTW_MC).
    """
    return _vectors_np(robot)


def _span_bounds(lo, hi, nonneg):
    margin = 0.1 * (hi - lo) + 0.05 * np.maximum(np.abs(lo), np.abs(hi))
    low, high = lo - margin, hi + margin
    return np.where(nonneg, np.maximum(low, 0.0), low), high


def ranges(preset: str = "paper") -> Ranges:
    """Range preset: "paper" (Table 1, the default) or "span" (the four robots + margin)."""
    if preset == "paper":
        return make_ranges(_PAPER_MORPH[:, 0], _PAPER_MORPH[:, 1],
                           _PAPER_CTRL[:, 0], _PAPER_CTRL[:, 1])
    if preset == "span":
        vecs = [_vectors_np(r) for r in _specs.ROBOTS]
        m = np.stack([v[0] for v in vecs]); c = np.stack([v[1] for v in vecs])
        m_nonneg = np.array([u in ("m", "kg") for u in MORPH_UNITS])
        mlo, mhi = _span_bounds(m.min(0), m.max(0), m_nonneg)
        clo, chi = _span_bounds(c.min(0), c.max(0), np.ones(N_CTRL, bool))
        return make_ranges(mlo, mhi, clo, chi)
    raise ValueError(f"preset must be one of {PRESETS}, got {preset!r}")


def outside_preset(robot, preset="paper") -> Dict[str, Tuple[float, float, float]]:
    """Fields of a robot's true vectors outside a preset: {field: (value, low, high)}.

    ``preset`` is a name in PRESETS or a Ranges.
    """
    r = ranges(preset) if isinstance(preset, str) else preset
    morph, ctrl = _vectors_np(robot)
    out = {}
    for vec, lo, hi, fields in ((morph, r.morph_low, r.morph_high, MORPH_FIELDS),
                                (ctrl, r.ctrl_low, r.ctrl_high, CTRL_FIELDS)):
        lo = np.asarray(lo, np.float64); hi = np.asarray(hi, np.float64)
        # float32 storage of the preset: compare with a relative slack of 1e-6
        tol = 1e-6 * np.maximum(1.0, np.abs(vec))
        for i in np.flatnonzero((vec < lo - tol) | (vec > hi + tol)):
            out[fields[i]] = (float(vec[i]), float(lo[i]), float(hi[i]))
    return out


def sample(key: jax.Array, r: Ranges) -> Tuple[jax.Array, jax.Array]:
    """(morph[14], ctrl[8]) drawn uniformly in [low, high]; pure, vmap over keys for a batch."""
    km, kc = jax.random.split(key)
    morph = jax.random.uniform(km, (N_MORPH,), minval=r.morph_low, maxval=r.morph_high)
    ctrl = jax.random.uniform(kc, (N_CTRL,), minval=r.ctrl_low, maxval=r.ctrl_high)
    return morph, ctrl


def normalise(x, low, high):
    """Affine map of [low, high] to [-1, 1]; fields with low == high map to 0."""
    x, low, high = jnp.asarray(x), jnp.asarray(low), jnp.asarray(high)
    span = high - low
    ok = span > 0
    return jnp.where(ok, 2.0 * (x - low) / jnp.where(ok, span, 1.0) - 1.0, 0.0)


def check_vector(x, kind: str) -> np.ndarray:
    """Validate a concrete morph/ctrl vector (shape, finite) in Python; returns float64 NumPy."""
    fields = {"morph": MORPH_FIELDS, "ctrl": CTRL_FIELDS}[kind]
    a = np.asarray(x, dtype=np.float64)
    if a.shape != (len(fields),):
        raise ValueError(f"{kind} must have shape ({len(fields)},) (fields {fields}), got {a.shape}")
    if not np.all(np.isfinite(a)):
        bad = [fields[i] for i in np.flatnonzero(~np.isfinite(a))]
        raise ValueError(f"{kind} must be finite; non-finite fields: {bad}")
    return a
