"""Command curricula behind one interface (docs/architecture.md, "curriculum <-> learner").

    cur = make_curriculum(default_config("hacl"))        # or "grid", "range", "uniform"
    cstate = cur.init(key)
    commands, bin_ids = cur.sample(cstate, key, n)        # [n, 3] (vx, vy, wz), [n] int32
    cstate = cur.update(cstate, bin_ids, r_lin, r_ang, mask)   # once per training iteration
    cur.weights(cstate)          # [B] distribution over bins
    cur.command_range(cstate)    # [3, 2] (low, high) of the box commands are drawn from

All functions are pure, jit, and run inside ``lax.scan`` without recompiling (the carry's pytree
structure and dtypes are fixed). ``n`` in ``sample`` is static. Rewards passed to ``update`` are the
episode-mean tracking rewards divided by their max (in [0, 1]).

Kinds: ``hacl`` (:mod:`.hacl`, the paper's history-aware curriculum), ``grid`` (:mod:`.grid`,
walk-these-ways reward-threshold grid), ``range`` (:mod:`.box`, legged_gym range expansion),
``uniform`` (:mod:`.box`).
"""
from __future__ import annotations

from typing import Any

import numpy as np

from mcarl.curriculum import base, box, grid, hacl, synthetic
from mcarl.curriculum.base import BinGrid, Curriculum, CurriculumState, bin_of
from mcarl.curriculum.config import KINDS, Resolved, default_config, resolve

_MAKERS = {"hacl": hacl.make_hacl, "grid": grid.make_grid, "range": box.make_range,
           "uniform": box.make_uniform}


def make_curriculum(config: Any) -> Curriculum:
    """Build the curriculum for ``config.kind``; raises ValueError on an invalid config."""
    cfg = resolve(config)
    return _MAKERS[cfg.kind](cfg)


def bin_grid(config: Any) -> BinGrid:
    return BinGrid.from_config(resolve(config))


def bin_centers(config: Any) -> np.ndarray:
    """[B, 3] (vx, vy, wz) centre of every bin, in bin-id order."""
    return bin_grid(config).centers()


def bin_ids_of(config: Any, commands) -> Any:
    """[n, 3] commands -> [n] int32 bin ids (jnp; jit-safe)."""
    return bin_of(bin_grid(config), commands)


__all__ = [
    "KINDS", "BinGrid", "Curriculum", "CurriculumState", "Resolved", "base", "bin_centers",
    "bin_grid", "bin_ids_of", "bin_of", "box", "default_config", "grid", "hacl",
    "make_curriculum", "resolve", "synthetic",
]
