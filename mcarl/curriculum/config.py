"""Curriculum configuration: defaults per kind and validation (in Python, before any compile).

A config is an ``ml_collections.ConfigDict`` (what :func:`default_config` returns), a dataclass, a
``dict``, or anything else whose fields can be read by attribute or key. :func:`resolve` reads it
once into a frozen :class:`Resolved` record of plain Python numbers; everything jitted closes over
that record, so no config value is ever traced.

Command grid (shared by every kind)
-----------------------------------
Commands are ``(vx, vy, wz)`` in m/s, m/s, rad/s (x forward, y left, z up). The bin grid covers
the *max* box and is split into ``n_bins = (n_vx, n_vy, n_wz)`` equal cells.

* Paper, Table "HACL Parameters": design space (20, 10, 20) = 4000 bins; vx initial [-1, 1], max
  [-6, 6]; wz initial [-1, 1], max [-5, 5]; "bin size 0.5" for vx and wz.
* The paper's numbers disagree for vx: bin size 0.5 over [-6, 6] gives 24 bins, not 20. We keep
  the bin *counts* (so "total bins 4000", "RNN input 4000" and "output 8000" hold) and derive the
  widths: **vx 12 / 20 = 0.6 m/s, wz 10 / 20 = 0.5 rad/s** (the paper's 0.5 holds for wz).
* vy has no range in the paper. We take legged_gym's ``lin_vel_y = [-1, 1]`` m/s (rudin2022,
  ``LeggedRobotCfg.commands.ranges``) split into 10 bins of 0.2 m/s, and since the paper gives no
  vy curriculum the vy *initial* range defaults to the whole vy max range.
* A bin belongs to the initial box when its centre lies inside it. With 0.6 m/s vx cells the
  initial vx box [-1, 1] therefore opens the four cells covering [-1.2, 1.2] (centres +-0.3,
  +-0.9); for wz the cells align with [-1, 1] exactly (centres +-0.25, +-0.75).

Bin id convention: C order over (vx, vy, wz): ``id = (ix * n_vy + iy) * n_wz + iz``.

Kind-specific sections (only the one for ``kind`` is read):

* ``hacl``  -- see :mod:`mcarl.curriculum.hacl`.
* ``grid``  -- walk-these-ways ``RewardThresholdCurriculum`` (Margolis et al.); thresholds
  lin 0.8 (walk-these-ways ``Cfg.curriculum_thresholds.tracking_lin_vel``), ang 0.7 (the brief's
  figure; the walk-these-ways base config default is 0.5), weight step 0.2 and weights clipped to
  [0, 1] (``RewardThresholdCurriculum.update``), neighbourhood one cell in every direction.
* ``range`` -- legged_gym ``update_command_curriculum`` (rudin2022): widen vx by 0.5 m/s on both
  sides when the mean linear tracking reward exceeds 0.8 of its max; legged_gym widens vx only,
  so the wz step defaults to 0 (set ``wz_step`` > 0 to also widen wz on the angular reward).
* ``uniform`` -- no parameters: uniform over the max box.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import ml_collections

KINDS = ("hacl", "grid", "range", "uniform")
AXES = ("vx", "vy", "wz")


def default_config(kind: str = "hacl") -> ml_collections.ConfigDict:
    """The defaults for ``kind`` (paper values for HACL; cited baseline values otherwise)."""
    if kind not in KINDS:
        raise ValueError(f"curriculum config field 'kind' must be one of {KINDS}, got {kind!r}")
    cfg = ml_collections.ConfigDict()
    cfg.kind = kind
    cfg.n_bins = (20, 10, 20)          # paper: design space (20, 10, 20), 4000 bins
    cfg.vx_max = (-6.0, 6.0)           # paper: vx max
    cfg.vy_max = (-1.0, 1.0)           # legged_gym lin_vel_y (paper gives none)
    cfg.wz_max = (-5.0, 5.0)           # paper: wz max
    cfg.vx_init = (-1.0, 1.0)          # paper: vx initial
    cfg.vy_init = (-1.0, 1.0)          # no vy curriculum in the paper: whole vy range
    cfg.wz_init = (-1.0, 1.0)          # paper: wz initial
    # Every kind's section is present, so switching is just ``cfg.kind = ...`` (e.g. from the
    # command line); only the section named by ``kind`` is read.
    cfg.hacl = ml_collections.ConfigDict(dict(
        hidden=128,           # paper: RNN hidden size 128, 1 layer
        lr=1e-3,              # paper: Adam, lr 0.001
        alpha=0.2,            # paper: weight update 0.2 * (r_lin_hat + r_ang_hat) / 2
        lin_threshold=0.8,    # frontier: predicted r_lin needed to open neighbours (0.7 at
        #                       the quickstart: more turning bins, no faster ones; results_notes)
        ang_threshold=0.7,    # frontier: predicted r_ang needed to open neighbours
        min_visits=1,         # observations a bin needs before it can open others
        radius=1,             # frontier neighbourhood, in cells along each axis
        replay_len=4,         # iterations of bin-averaged events replayed (TBPTT)
        train_steps=1,        # Adam steps per update
        pred_init=0.5,        # prior prediction of a never-observed bin (head bias init)
        input_bins=256,       # most-visited bins of an iteration fed to the LSTM (cost cap)
        frontier_observed=1,  # 1: the bin's last observed mean must also pass the thresholds
        uniform_mix=0.0,      # sampling p = (1 - mix) W / sum W + mix * uniform over open bins
    ))
    cfg.grid = ml_collections.ConfigDict(dict(
        lin_threshold=0.8, ang_threshold=0.7, step=0.2, radius=1))
    cfg.range = ml_collections.ConfigDict(dict(
        lin_threshold=0.8, ang_threshold=0.8, vx_step=0.5, wz_step=0.0))
    return cfg


@dataclasses.dataclass(frozen=True)
class Resolved:
    """A validated config as plain Python values (hashable; safe to close over in jit)."""

    kind: str
    n_bins: tuple[int, int, int]
    max_low: tuple[float, float, float]
    max_high: tuple[float, float, float]
    init_low: tuple[float, float, float]
    init_high: tuple[float, float, float]
    params: tuple[tuple[str, Any], ...]   # the kind's section, sorted (name, value) pairs

    def p(self, name: str) -> Any:
        return dict(self.params)[name]


def _read(obj: Any, name: str, where: str) -> Any:
    if isinstance(obj, Mapping):
        if name not in obj:
            raise ValueError(f"curriculum config is missing field '{where}{name}'")
        return obj[name]
    if not hasattr(obj, name):
        raise ValueError(f"curriculum config is missing field '{where}{name}'")
    return getattr(obj, name)


def _pair(value: Any, field: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(
            f"curriculum config field '{field}' must be a pair (low, high) of numbers, "
            f"got {value!r}"
        ) from None
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ValueError(
            f"curriculum config field '{field}' must have finite bounds, got {value!r}")
    if not lo < hi:
        raise ValueError(f"curriculum config field '{field}' must have low < high, got {value!r}")
    return lo, hi


def _number(sec: Any, name: str, kind: str, *, low: float, high: float = float("inf"),
            integer: bool = False, low_open: bool = False) -> float | int:
    field = f"{kind}.{name}"
    value = _read(sec, name, f"{kind}.")
    ok_type = isinstance(value, int) if integer else isinstance(value, (int, float))
    if isinstance(value, bool) or not ok_type:
        want = "an integer" if integer else "a number"
        raise ValueError(f"curriculum config field '{field}' must be {want}, got {value!r}")
    # NaN fails every comparison (it would pass the bound test below), inf passes an open top
    bad = (value <= low) if low_open else (value < low)
    if bad or value > high or not math.isfinite(value):
        lb = "(" if low_open else "["
        raise ValueError(
            f"curriculum config field '{field}' must lie in {lb}{low}, {high}], got {value!r}")
    return int(value) if integer else float(value)


_SECTIONS = {
    "hacl": dict(
        hidden=dict(low=1, integer=True), lr=dict(low=0.0, low_open=True),
        alpha=dict(low=0.0, low_open=True), lin_threshold=dict(low=0.0, high=1.0),
        ang_threshold=dict(low=0.0, high=1.0), min_visits=dict(low=0, integer=True),
        radius=dict(low=1, integer=True), replay_len=dict(low=1, integer=True),
        train_steps=dict(low=1, integer=True), pred_init=dict(low=0.0, high=1.0),
        input_bins=dict(low=1, integer=True),
        frontier_observed=dict(low=0, high=1, integer=True),
        uniform_mix=dict(low=0.0, high=1.0)),
    "grid": dict(
        lin_threshold=dict(low=0.0, high=1.0), ang_threshold=dict(low=0.0, high=1.0),
        step=dict(low=0.0, high=1.0, low_open=True), radius=dict(low=1, integer=True)),
    "range": dict(
        lin_threshold=dict(low=0.0, high=1.0), ang_threshold=dict(low=0.0, high=1.0),
        vx_step=dict(low=0.0), wz_step=dict(low=0.0)),
    "uniform": {},
}


def resolve(config: Any) -> Resolved:
    """Validate ``config`` into a :class:`Resolved`; raise ValueError naming the bad field."""
    if isinstance(config, Resolved):
        return config
    kind = _read(config, "kind", "")
    if kind not in KINDS:
        raise ValueError(f"curriculum config field 'kind' must be one of {KINDS}, got {kind!r}")
    n_bins = _read(config, "n_bins", "")
    try:
        n_bins = tuple(n_bins)
    except TypeError:
        n_bins = ()
    if len(n_bins) != 3 or not all(isinstance(n, int) and not isinstance(n, bool) and n >= 1
                                   for n in n_bins):
        raise ValueError(
            "curriculum config field 'n_bins' must be three positive integers (n_vx, n_vy, n_wz), "
            f"got {_read(config, 'n_bins', '')!r}")
    max_box = [_pair(_read(config, f"{a}_max", ""), f"{a}_max") for a in AXES]
    init_box = [_pair(_read(config, f"{a}_init", ""), f"{a}_init") for a in AXES]
    for a, (ml, mh), (il, ih) in zip(AXES, max_box, init_box):
        if il < ml or ih > mh:
            raise ValueError(
                f"curriculum config field '{a}_init' must lie inside '{a}_max' {(ml, mh)}, "
                f"got {(il, ih)}")
    params: dict[str, Any] = {}
    if _SECTIONS[kind]:
        sec = _read(config, kind, "")
        for name, spec in _SECTIONS[kind].items():
            params[name] = _number(sec, name, kind, **spec)
    return Resolved(
        kind=kind, n_bins=tuple(int(n) for n in n_bins),
        max_low=tuple(b[0] for b in max_box), max_high=tuple(b[1] for b in max_box),
        init_low=tuple(b[0] for b in init_box), init_high=tuple(b[1] for b in init_box),
        params=tuple(sorted(params.items())))
