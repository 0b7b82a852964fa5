"""Uneven ground: a random height lattice read as MuJoCo reads a height field (JAX and NumPy).

Heights. On the square lattice of spacing ``s`` (points (i s, j s), i, j integers) the ground is
``h(i, j) = amplitude * (2 u(i, j, seed) - 1)``: ``u`` a 32-bit integer hash of (i, j, seed)
mapped to [0, 1), so the heights are uniform in [-amplitude, +amplitude], independent from
point to point and from seed to seed (legged_gym's rough terrain: heights uniform in +-5 cm on
a 0.2 m grid, terrain_utils.random_uniform_terrain with downsampled_scale 0.2), and 0 at the
lattice points within ``flat_half_width`` of the origin in x and y (where an episode starts:
the ground is flat over the square of those points, +-0.4 m for 0.5 m and s = 0.2 m). The
lattice has no edge: the ground is defined everywhere, so a robot cannot walk off it.

Between lattice points the ground is MuJoCo's height-field surface: cell (i, j) (x in
[i s, (i+1) s], y in [j s, (j+1) s]) is split along the diagonal from (i, j) to (i+1, j+1)
into two planar triangles (checked against ``mj_rayHfield``: tests/test_env_terrain.py). So
``heights(...)`` on the lattice points of a window is the data of an MuJoCo height field of
that window (``hfield_window``; all but its two pinned far corners), and ``surface(x, y)`` is
that height field's height and normal at (x, y).

``xp``: ``jnp`` (the env, traced) or ``np`` (MuJoCo C models, tests).
"""
from __future__ import annotations

import numpy as np

try:  # the env imports this module with JAX; the MuJoCo C side needs only NumPy
    import jax.numpy as jnp
except ImportError:  # pragma: no cover
    jnp = np

# odd 32-bit multipliers mixing the lattice coordinates and the seed, then the "lowbias32"
# finaliser (Wellons' integer-hash search: xor-shift 16, x 0x7feb352d, xor-shift 15,
# x 0x846ca68b, xor-shift 16)
_MIX = (0x8DA6B343, 0xD8163841, 0xCB1AB31F)
_FIN = (0x7FEB352D, 0x846CA68B)


def _u32(xp, v):
    return xp.asarray(v).astype(xp.uint32)


def hash_uniform(i, j, seed, xp=jnp):
    """u(i, j, seed) in [0, 1) (float32) for integer arrays i, j (int32) and seed (uint32)."""
    if xp is np:  # NumPy warns where uint32 arithmetic wraps on scalars; the wrap is the point
        with np.errstate(over="ignore"):
            return _hash_uniform(i, j, seed, np)
    return _hash_uniform(i, j, seed, xp)


def _hash_uniform(i, j, seed, xp):
    x = (_u32(xp, i) * xp.uint32(_MIX[0]) + _u32(xp, j) * xp.uint32(_MIX[1])
         + _u32(xp, seed) * xp.uint32(_MIX[2]))
    x = x ^ (x >> xp.uint32(16))
    x = x * xp.uint32(_FIN[0])
    x = x ^ (x >> xp.uint32(15))
    x = x * xp.uint32(_FIN[1])
    x = x ^ (x >> xp.uint32(16))
    return (x >> xp.uint32(8)).astype(xp.float32) * xp.float32(1.0 / (1 << 24))


def heights(i, j, seed, amplitude, spacing, flat_half_width, xp=jnp):
    """Ground height (m) at lattice points (i, j) (integer arrays, broadcast together)."""
    h = xp.asarray(amplitude, xp.float32) * (2.0 * hash_uniform(i, j, seed, xp) - 1.0)
    k = int(np.floor(flat_half_width / spacing + 1e-6))  # in integers: the same in JAX and NumPy
    flat = (xp.abs(xp.asarray(i)) <= k) & (xp.abs(xp.asarray(j)) <= k)
    return xp.where(flat, xp.float32(0.0), h).astype(xp.float32)


def surface(x, y, seed, amplitude, spacing, flat_half_width, xp=jnp):
    """(height z, unit normal [..., 3]) of the ground at world (x, y) (arrays, broadcast):
    the planar triangle of MuJoCo's height-field triangulation that holds (x, y)."""
    gx, gy = xp.asarray(x) / spacing, xp.asarray(y) / spacing
    i0, j0 = xp.floor(gx), xp.floor(gy)
    u, v = gx - i0, gy - j0
    i0, j0 = i0.astype(xp.int32), j0.astype(xp.int32)

    def h(di, dj):
        return heights(i0 + di, j0 + dj, seed, amplitude, spacing, flat_half_width, xp)

    h00, h10, h01, h11 = h(0, 0), h(1, 0), h(0, 1), h(1, 1)
    lower = u >= v  # triangle (0,0) (1,0) (1,1); else (0,0) (0,1) (1,1)
    dzdu = xp.where(lower, h10 - h00, h11 - h01)
    dzdv = xp.where(lower, h11 - h10, h01 - h00)
    z = h00 + u * dzdu + v * dzdv
    gx_, gy_ = dzdu / spacing, dzdv / spacing  # slopes dz/dx, dz/dy
    n = xp.stack([-gx_, -gy_, xp.ones_like(gx_)], axis=-1)
    return z, n / xp.linalg.norm(n, axis=-1, keepdims=True)


def hfield_window(half_size, seed, amplitude, spacing, flat_half_width):
    """(nrow = ncol, data [n * n] in [0, 1], elevation range 2 * amplitude, z offset -amplitude)
    of the MuJoCo height field that holds these heights exactly over the square [-half_size,
    half_size]^2 (half_size a multiple of spacing): row r is y = (r - k) s, column c is
    x = (c - k) s, k = half_size / s. MuJoCo rescales a height field's data to [0, 1]; the
    two far corners are pinned at -amplitude and +amplitude so the rescale is the identity
    (they are ``half_size`` from the start)."""
    k = int(round(half_size / spacing))
    idx = np.arange(-k, k + 1)
    jj, ii = np.meshgrid(idx, idx, indexing="ij")  # rows: y index j, columns: x index i
    h = heights(ii, jj, seed, amplitude, spacing, flat_half_width, xp=np).astype(np.float64)
    h[0, 0], h[-1, -1] = -amplitude, amplitude
    return 2 * k + 1, ((h + amplitude) / (2.0 * amplitude)).reshape(-1), 2.0 * amplitude, \
        -amplitude
