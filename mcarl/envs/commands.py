"""Command samplers: pure functions ``key -> (command[3], bin_id)``.

A command is (vx, vy, wz): base-frame forward and lateral velocity (m/s) and yaw rate (rad/s).
The env draws one at every episode start (and optionally every ``command.resample_s`` seconds);
a curriculum replaces them through ``env.set_commands``. ``bin_id`` (int32) names the cell of a
(vx, vy, wz) grid the command falls in, so episode-end tracking rewards can be binned.
"""
from __future__ import annotations

from typing import Callable, Sequence, Tuple

import jax
import jax.numpy as jnp
import numpy as np

CommandSampler = Callable[[jax.Array], Tuple[jax.Array, jax.Array]]


def bin_index(command, low, high, bins) -> jax.Array:
    """Ravelled index of the grid cell of ``command`` [..., 3] on ``bins`` equal cells per axis
    over [low, high] (C order: vx slowest, wz fastest); values on or outside the edges clip to
    the outer cells. The one command binning of the project (the curriculum's ``bin_of`` is
    this function on its grid)."""
    low, high = jnp.asarray(low, jnp.float32), jnp.asarray(high, jnp.float32)
    nb = np.asarray(bins, np.int32)
    cell_width = jnp.where(high > low, high - low, 1.0) / nb
    cell = jnp.floor((command - low) / cell_width).astype(jnp.int32)
    cell = jnp.clip(cell, 0, nb - 1)
    return ((cell[..., 0] * nb[1] + cell[..., 1]) * nb[2] + cell[..., 2]).astype(jnp.int32)


def make_uniform_sampler(low: Sequence[float], high: Sequence[float],
                         bins: Sequence[int] = (1, 1, 1)) -> CommandSampler:
    """Commands uniform in the box [low, high] (per axis), with their grid bin id."""
    lo = np.asarray(low, np.float32)
    hi = np.asarray(high, np.float32)
    if lo.shape != (3,) or hi.shape != (3,):
        raise ValueError(f"command low/high: need 3 values each, got {low!r}, {high!r}")
    if np.any(lo > hi):
        raise ValueError(f"command low/high: min > max in {low!r} / {high!r}")

    def sample(key):
        cmd = jax.random.uniform(key, (3,), jnp.float32, lo, hi)
        return cmd, bin_index(cmd, lo, hi, bins)

    return sample
