"""Fixed-rule grid curriculum in the style of walk-these-ways (Margolis et al., "Walk These Ways",
``go1_gym/envs/base/curriculum.py: RewardThresholdCurriculum``); our own implementation.

Rule (per update, with the iteration's episode-end events):

* an event is a *success* when ``r_lin > lin_threshold`` (0.8) and ``r_ang > ang_threshold`` (0.7),
  rewards normalised to [0, 1] (walk-these-ways compares the episode-mean reward with
  threshold x reward scale, the same thing);
* every bin within ``radius`` cells (along each axis, the bin itself included) of a bin with at
  least one success gains ``step`` (0.2) weight, clipped to [0, 1]. walk-these-ways uses a
  ``local_range`` in command units (0.55 for vx, vy, wz) and adds 0.2 once per successful event
  that has the bin in range; we add it once per update (the clip at 1 makes the two agree once a
  bin is mastered) and measure the neighbourhood in cells;
* weights are unnormalised scores in [0, 1]; sampling uses ``p = w / sum(w)`` and draws the
  command uniform inside the cell. Initially the bins whose centre lies in the initial box have
  weight 1, all others 0 (walk-these-ways ``set_to(low, high, value=1.0)``).

``CurriculumState.weights`` holds the normalised distribution; the unnormalised scores are the
``model`` field (``GridModel.score``).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from mcarl.curriculum import base
from mcarl.curriculum.config import Resolved


@struct.dataclass
class GridModel:
    score: jax.Array   # [B] unnormalised weights in [0, 1]


def make_grid(cfg: Resolved) -> base.Curriculum:
    grid = base.BinGrid.from_config(cfg)
    lin_thr, ang_thr = cfg.p("lin_threshold"), cfg.p("ang_threshold")
    step, radius = cfg.p("step"), cfg.p("radius")
    init_open = grid.box_mask(cfg.init_low, cfg.init_high)
    if not init_open.any():
        raise ValueError("curriculum config fields '*_init' contain no bin centre; widen the box")

    def finish(state, score):
        open_ = score > 0
        low, high = base.open_box(grid, open_)
        return state.replace(weights=base.normalised(score), open=open_, low=low, high=high,
                             model=GridModel(score=score))

    def init(key) -> base.CurriculumState:
        del key  # deterministic
        score = jnp.asarray(init_open, jnp.float32)
        st = base.empty_state(grid, score, init_open, grid.low, grid.high, GridModel(score))
        return finish(st, score)

    def sample(state, key, n: int):
        return base.sample_in_bins(grid, state.weights, key, n)

    def update(state, bin_ids, r_lin, r_ang, mask):
        count, m_lin, m_ang = base.bin_stats(grid, bin_ids, r_lin, r_ang, mask)
        success = mask & (r_lin > lin_thr) & (r_ang > ang_thr)
        ids = jnp.clip(bin_ids.astype(jnp.int32), 0, grid.size - 1)
        succ_bin = jax.ops.segment_max(success.astype(jnp.int32), ids, num_segments=grid.size) > 0
        gain = base.dilate(grid, succ_bin, radius)
        score = jnp.clip(state.model.score + step * gain.astype(jnp.float32), 0.0, 1.0)
        return finish(base.record_observations(state, count, m_lin, m_ang), score)

    return base.Curriculum(
        kind="grid", config=cfg, grid=grid, init=init, sample=sample, update=update,
        weights=lambda s: s.weights, command_range=base.command_range)
