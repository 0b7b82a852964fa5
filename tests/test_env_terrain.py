"""The training ground (mcarl/envs/terrain.py) against MuJoCo C's height field.

* ``surface(x, y)`` equals MuJoCo's own height field built from the same lattice
  (``hfield_window``, as ``sim2sim.rough_terrain`` builds it): the height ``mj_rayHfield``
  finds at random points (1e-6 m), and the normal of the triangle there (MuJoCo's contact
  normal of a sphere resting on it).
* JAX and NumPy give the same heights; the heights are uniform in +-amplitude, 0 on the start
  patch, another seed another ground.
"""
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mcarl.envs import terrain

AMP, SPACING, FLAT, HALF, SEED = 0.03, 0.2, 0.5, 3.0, 11


def _hfield_model(seed=SEED, sphere=None):
    n, data, elevation, z0 = terrain.hfield_window(HALF, seed, AMP, SPACING, FLAT)
    spec = mujoco.MjSpec()
    spec.add_hfield(name="t", size=[HALF, HALF, elevation, 0.1], nrow=n, ncol=n,
                    userdata=data.tolist())
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname="t", pos=[0, 0, z0])
    if sphere is not None:
        b = spec.worldbody.add_body(pos=sphere)
        b.add_freejoint()
        b.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.02, 0, 0], mass=1.0)
    return spec.compile()


def test_surface_is_mujocos_height_field():
    m = _hfield_model()
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    rng = np.random.default_rng(0)
    xy = rng.uniform(-HALF + 0.3, HALF - 0.3, (400, 2))
    z, normal = terrain.surface(xy[:, 0], xy[:, 1], SEED, AMP, SPACING, FLAT, xp=np)
    ray = np.array([5.0 - mujoco.mj_rayHfield(m, d, 0, np.array([x, y, 5.0]),
                                              np.array([0.0, 0.0, -1.0])) for x, y in xy])
    np.testing.assert_allclose(z, ray, atol=1e-6)
    assert np.ptp(z) > AMP  # not flat
    # the normal: a sphere touching a triangle at its centre (farther than the radius from
    # its edges) gets MuJoCo's contact normal there
    cells = rng.integers(-12, 12, (20, 2))
    for (ci, cj), lower in zip(cells, rng.integers(0, 2, 20)):
        u, v = (2 / 3, 1 / 3) if lower else (1 / 3, 2 / 3)
        x, y = (ci + u) * SPACING, (cj + v) * SPACING
        zz, nn = terrain.surface(np.array(x), np.array(y), SEED, AMP, SPACING, FLAT, xp=np)
        centre = np.array([x, y, float(zz)]) + (0.02 - 1e-4) * nn  # 0.1 mm into the ground
        ms = _hfield_model(sphere=centre)
        ds = mujoco.MjData(ms)
        mujoco.mj_forward(ms, ds)
        assert ds.ncon >= 1
        for c in ds.contact[:ds.ncon]:
            np.testing.assert_allclose(c.frame[:3], nn, atol=1e-6)
            assert c.dist == pytest.approx(-1e-4, abs=1e-6)


def test_heights_in_jax_and_numpy_and_their_distribution():
    i, j = np.meshgrid(np.arange(-60, 61), np.arange(-60, 61))
    h_np = terrain.heights(i, j, SEED, AMP, SPACING, FLAT, xp=np)
    h_jx = np.asarray(terrain.heights(jnp.asarray(i), jnp.asarray(j), SEED, AMP, SPACING, FLAT))
    np.testing.assert_array_equal(h_np, h_jx)
    patch = (np.abs(i) * SPACING <= FLAT) & (np.abs(j) * SPACING <= FLAT)
    assert np.all(h_np[patch] == 0.0) and np.all(np.abs(h_np) <= AMP)
    rest = h_np[~patch]
    assert np.mean(rest) == pytest.approx(0.0, abs=0.05 * AMP)
    assert np.std(rest) == pytest.approx(AMP / np.sqrt(3), rel=0.03)  # uniform in +-AMP
    # neighbours independent: correlation of adjacent points ~ 0
    assert abs(np.corrcoef(h_np[:, :-1][~patch[:, :-1]], h_np[:, 1:][~patch[:, :-1]])[0, 1]) \
        < 0.05
    other = terrain.heights(i, j, SEED + 1, AMP, SPACING, FLAT, xp=np)
    assert np.mean(np.abs(other - h_np)[~patch]) > 0.5 * AMP
    xs = np.array([0.1, -0.39, 0.3])  # inside the lattice points within FLAT (+-0.4)
    z, n = terrain.surface(xs, xs[::-1], SEED, AMP, SPACING, FLAT, xp=np)
    np.testing.assert_array_equal(z, 0.0)
    np.testing.assert_allclose(n, [[0, 0, 1]] * 3, atol=0)
