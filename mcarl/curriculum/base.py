"""What every curriculum shares: the command bin grid, the carry, the interface record, helpers.

Bin grid
--------
The max command box ``[lo_a, hi_a]`` for a in (vx, vy, wz) is split into ``n_a`` equal cells of
width ``(hi_a - lo_a) / n_a``; bin ``id = (ix * n_vy + iy) * n_wz + iz`` (C order). Cell
``ix`` of axis a covers ``[lo_a + ix * width_a, lo_a + (ix + 1) * width_a)``.

Sampling (every bin-based kind)
-------------------------------
``bin ~ Categorical(p)`` with ``p = weights / sum(weights)``, then the command is uniform inside
the bin's cell (as walk-these-ways' ``sample_uniform_from_cell``), kept 1e-4 of a cell away from
the cell's edges so that :func:`bin_of` maps every sampled command back to its bin.

Carry
-----
:class:`CurriculumState` is the same record for every kind; ``model`` holds the kind's own pytree
(the HACL network, optimiser and replay; ``()`` for the baselines). Its pytree structure and
dtypes never change across ``update`` calls, so a jitted update fed its own output compiles once.
Sampling takes an explicit key (``sample(cstate, key, n)``), so the carry holds no rng.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from mcarl.curriculum.config import Resolved


@dataclasses.dataclass(frozen=True)
class BinGrid:
    """Static geometry of the command grid (NumPy; closed over by the jitted functions)."""

    n_bins: tuple[int, int, int]
    low: np.ndarray      # [3] max-box lower corner
    high: np.ndarray     # [3] max-box upper corner

    @staticmethod
    def from_config(cfg: Resolved) -> "BinGrid":
        return BinGrid(cfg.n_bins, np.asarray(cfg.max_low, np.float64),
                       np.asarray(cfg.max_high, np.float64))

    @property
    def size(self) -> int:
        return int(np.prod(self.n_bins))

    @property
    def width(self) -> np.ndarray:
        return (self.high - self.low) / np.asarray(self.n_bins)

    def index(self) -> np.ndarray:
        """[B, 3] integer cell index (ix, iy, iz) of every bin id."""
        return np.stack(np.unravel_index(np.arange(self.size), self.n_bins), axis=-1)

    def cell_low(self) -> np.ndarray:
        """[B, 3] lower corner of every cell."""
        return self.low + self.index() * self.width

    def centers(self) -> np.ndarray:
        """[B, 3] centre of every cell, (vx, vy, wz)."""
        return self.cell_low() + 0.5 * self.width

    def axis_centers(self, axis: int) -> np.ndarray:
        return self.low[axis] + (np.arange(self.n_bins[axis]) + 0.5) * self.width[axis]

    def box_mask(self, low, high) -> np.ndarray:
        """[B] bool: bins whose centre lies inside the box [low, high] (inclusive)."""
        c = self.centers()
        return np.all((c >= np.asarray(low) - 1e-9) & (c <= np.asarray(high) + 1e-9), axis=-1)


@struct.dataclass
class CurriculumState:
    """The curriculum carry (immutable pytree).

    weights: [B] float32 sampling distribution over bins (sums to 1; for the ``range`` and
             ``uniform`` kinds the distribution the continuous box sampling induces on bins).
    open:    [B] bool bins that may be sampled.
    low, high: [3] float32 corners of the box commands are drawn from (bin kinds: the bounding
             box of the open cells).
    visits:  [B] int32 episode-end events seen per bin, all updates so far.
    obs_lin, obs_ang: [B] float32 mean observed reward per bin in the last update it was seen.
    step:    int32 updates so far.
    model:   the kind's own pytree (HACL: network, optimiser, hidden state, replay).
    """

    weights: jax.Array
    open: jax.Array
    low: jax.Array
    high: jax.Array
    visits: jax.Array
    obs_lin: jax.Array
    obs_ang: jax.Array
    step: jax.Array
    model: Any = ()


class Curriculum(NamedTuple):
    """The curriculum interface (see docs/architecture.md). All functions are pure and jit."""

    kind: str
    config: Resolved
    grid: BinGrid
    init: Callable[[jax.Array], CurriculumState]
    sample: Callable[[CurriculumState, jax.Array, int], tuple[jax.Array, jax.Array]]
    update: Callable[..., CurriculumState]
    weights: Callable[[CurriculumState], jax.Array]
    command_range: Callable[[CurriculumState], jax.Array]


# --------------------------------------------------------------------------- helpers (jnp)

def bin_of(grid: BinGrid, commands: jax.Array) -> jax.Array:
    """[n, 3] commands -> [n] int32 bin ids (commands outside the max box go to the edge cell);
    ``envs.commands.bin_index`` on this grid."""
    from mcarl.envs.commands import bin_index

    return bin_index(commands, grid.low, grid.high, grid.n_bins)


def sample_in_bins(grid: BinGrid, weights: jax.Array, key: jax.Array, n: int):
    """Draw n bins with p proportional to ``weights``, then a command uniform inside each cell."""
    kb, ku = jax.random.split(key)
    # Inverse-CDF draw (O(n log B); jax.random.categorical would draw n x B Gumbel numbers).
    # A zero-weight bin has an empty CDF interval, so it is never drawn; the final clip guards
    # against float rounding of u * total up to the total.
    w = jnp.maximum(weights, 0.0)
    cdf = jnp.cumsum(w)
    u = jax.random.uniform(kb, (n,), jnp.float32) * cdf[-1]
    bins = jnp.searchsorted(cdf, u, side="right").astype(jnp.int32)
    last_positive = grid.size - 1 - jnp.argmax((w > 0)[::-1]).astype(jnp.int32)
    bins = jnp.minimum(bins, last_positive)
    cell_low = jnp.asarray(grid.cell_low(), jnp.float32)[bins]
    width = jnp.asarray(grid.width, jnp.float32)
    u = jax.random.uniform(ku, (n, 3), jnp.float32)
    # Keep 1e-4 of a cell away from both edges: float32 rounding of low + u * width (and of the
    # inverse map in bin_of) could otherwise put a command on the neighbouring cell's side.
    commands = cell_low + jnp.clip(u, 1e-4, 1.0 - 1e-4) * width
    return commands, bins


def bin_stats(grid: BinGrid, bin_ids, r_lin, r_ang, mask):
    """Per-bin event count [B] (int32) and mean rewards [B] (0 where unobserved)."""
    m = mask.astype(jnp.float32)
    ids = jnp.clip(bin_ids.astype(jnp.int32), 0, grid.size - 1)
    count = jax.ops.segment_sum(m, ids, num_segments=grid.size)
    s_lin = jax.ops.segment_sum(m * r_lin, ids, num_segments=grid.size)
    s_ang = jax.ops.segment_sum(m * r_ang, ids, num_segments=grid.size)
    denom = jnp.maximum(count, 1.0)
    return count, s_lin / denom, s_ang / denom


def dilate(grid: BinGrid, mask: jax.Array, radius: int) -> jax.Array:
    """[B] bool -> [B] bool: bins within ``radius`` cells (Chebyshev, per axis) of a True bin."""
    cube = mask.reshape(grid.n_bins).astype(jnp.float32)
    w = 2 * radius + 1
    out = jax.lax.reduce_window(cube, -jnp.inf, jax.lax.max, (w, w, w), (1, 1, 1),
                                [(radius, radius)] * 3)
    return out.reshape(-1) > 0.5


def open_box(grid: BinGrid, open_mask: jax.Array):
    """Bounding box (low [3], high [3]) of the open cells (the max box if none is open)."""
    cl = jnp.asarray(grid.cell_low(), jnp.float32)
    ch = cl + jnp.asarray(grid.width, jnp.float32)
    m = open_mask[:, None]
    low = jnp.min(jnp.where(m, cl, jnp.inf), axis=0)
    high = jnp.max(jnp.where(m, ch, -jnp.inf), axis=0)
    any_open = jnp.any(open_mask)
    low = jnp.where(any_open, low, jnp.asarray(grid.low, jnp.float32))
    high = jnp.where(any_open, high, jnp.asarray(grid.high, jnp.float32))
    return low, high


def box_bin_probs(grid: BinGrid, low: jax.Array, high: jax.Array) -> jax.Array:
    """[B] probability that a command uniform in the box [low, high] falls in each bin (exact:
    the product over axes of the cell's overlap with the box divided by the box's width)."""
    cl = jnp.asarray(grid.cell_low(), jnp.float32)
    ch = cl + jnp.asarray(grid.width, jnp.float32)
    overlap = jnp.clip(jnp.minimum(ch, high) - jnp.maximum(cl, low), 0.0, None)
    return jnp.prod(overlap / (high - low), axis=-1)


def record_observations(state: CurriculumState, count, mean_lin, mean_ang):
    """Fold one update's per-bin statistics into the carry's visit counter and observed means."""
    seen = count > 0
    return state.replace(
        visits=state.visits + count.astype(jnp.int32),
        obs_lin=jnp.where(seen, mean_lin, state.obs_lin),
        obs_ang=jnp.where(seen, mean_ang, state.obs_ang),
        step=state.step + jnp.int32(1),
    )


def empty_state(grid: BinGrid, weights, open_mask, low, high, model=()) -> CurriculumState:
    b = grid.size
    return CurriculumState(
        weights=jnp.asarray(weights, jnp.float32), open=jnp.asarray(open_mask, bool),
        low=jnp.asarray(low, jnp.float32), high=jnp.asarray(high, jnp.float32),
        visits=jnp.zeros((b,), jnp.int32), obs_lin=jnp.zeros((b,), jnp.float32),
        obs_ang=jnp.zeros((b,), jnp.float32), step=jnp.zeros((), jnp.int32), model=model)


def command_range(state: CurriculumState) -> jax.Array:
    """[3, 2] (low, high) per axis (vx, vy, wz) of the box commands are currently drawn from."""
    return jnp.stack([state.low, state.high], axis=-1)


def normalised(weights: jax.Array) -> jax.Array:
    return weights / jnp.maximum(jnp.sum(weights), 1e-30)
