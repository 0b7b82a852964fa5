"""Box curricula: commands uniform in a box; bins are only reported (for logging / HACL parity).

``range`` -- game-inspired range expansion in the style of legged_gym (Rudin et al. 2022,
``legged_robot.py: update_command_curriculum``; our own implementation):
  when the mean normalised linear tracking reward of the iteration's episode-end events exceeds
  ``lin_threshold`` (0.8 of its max), widen the vx range by ``vx_step`` (0.5 m/s) on both sides,
  clipped to the max box. legged_gym only widens vx; ``wz_step`` (default 0) optionally widens wz
  the same way on the angular reward (``ang_threshold``). vy stays at its initial range. The box
  starts at the config's initial box exactly (not snapped to bins). An update without events
  changes nothing. legged_gym tests the rule once per max-episode-length of env steps and divides
  episode reward sums by the max episode length; here it is tested at every ``update`` (every
  training iteration) on whatever normalised rewards the learner passes.

``uniform`` -- uniform over the max box; never changes.

For both, ``CurriculumState.weights`` is the exact distribution over bins that uniform sampling in
the box induces (the product over axes of each cell's overlap with the box over the box width),
and ``sample`` returns the bin containing each command.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from mcarl.curriculum import base
from mcarl.curriculum.config import Resolved


def _make_box(cfg: Resolved, kind: str) -> base.Curriculum:
    grid = base.BinGrid.from_config(cfg)
    max_low = jnp.asarray(cfg.max_low, jnp.float32)
    max_high = jnp.asarray(cfg.max_high, jnp.float32)
    if kind == "range":
        start_low, start_high = cfg.init_low, cfg.init_high
        lin_thr, ang_thr = cfg.p("lin_threshold"), cfg.p("ang_threshold")
        step = (cfg.p("vx_step"), 0.0, cfg.p("wz_step"))
    else:
        start_low, start_high = cfg.max_low, cfg.max_high

    def with_box(state, low, high):
        w = base.box_bin_probs(grid, low, high)
        return state.replace(weights=w, open=w > 0, low=low, high=high)

    def init(key) -> base.CurriculumState:
        del key  # deterministic
        low = jnp.asarray(start_low, jnp.float32)
        high = jnp.asarray(start_high, jnp.float32)
        st = base.empty_state(grid, jnp.zeros((grid.size,)), jnp.zeros((grid.size,), bool),
                              low, high)
        return with_box(st, low, high)

    def sample(state, key, n: int):
        commands = jax.random.uniform(key, (n, 3), jnp.float32, state.low, state.high)
        return commands, base.bin_of(grid, commands)

    def update(state, bin_ids, r_lin, r_ang, mask):
        count, m_lin, m_ang = base.bin_stats(grid, bin_ids, r_lin, r_ang, mask)
        new = base.record_observations(state, count, m_lin, m_ang)
        if kind == "uniform":
            return new
        m = mask.astype(jnp.float32)
        n = jnp.sum(m)
        mean_lin = jnp.sum(m * r_lin) / jnp.maximum(n, 1.0)
        mean_ang = jnp.sum(m * r_ang) / jnp.maximum(n, 1.0)
        grow = jnp.stack([mean_lin > lin_thr, jnp.zeros((), bool), mean_ang > ang_thr]) & (n > 0)
        delta = jnp.where(grow, jnp.asarray(step, jnp.float32), 0.0)
        low = jnp.maximum(state.low - delta, max_low)
        high = jnp.minimum(state.high + delta, max_high)
        return with_box(new, low, high)

    return base.Curriculum(
        kind=kind, config=cfg, grid=grid, init=init, sample=sample, update=update,
        weights=lambda s: s.weights, command_range=base.command_range)


def make_range(cfg: Resolved) -> base.Curriculum:
    return _make_box(cfg, "range")


def make_uniform(cfg: Resolved) -> base.Curriculum:
    return _make_box(cfg, "uniform")
