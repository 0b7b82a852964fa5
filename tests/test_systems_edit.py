"""edit.apply against the ground truth: MuJoCo C compiling to_mjcf(robot, morph, ctrl).

Tolerances (MJX runs in float32, MuJoCo C in float64): model arrays rel 2e-6 of the field's
largest magnitude (+ abs 1e-9); derived constants (M^-1 based) rel 2e-5; foot FK 1e-6 m.
Measured: arrays ~5e-8 rel, invweights ~3e-7 rel, FK ~1e-7 m.
"""
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mcarl import systems as S
from mcarl.systems import edit

ARRAYS = ["body_pos", "body_mass", "body_inertia", "body_ipos", "geom_size", "geom_pos",
          "geom_rbound", "geom_aabb", "actuator_gainprm", "actuator_biasprm",
          "actuator_forcerange", "qpos0"]
DERIVED = ["body_subtreemass", "body_invweight0", "dof_invweight0", "dof_M0", "actuator_acc0"]


def _vectors(robot):
    """4 vectors: 2 paper draws, 1 span draw, and another robot's true vector."""
    paper, span = S.ranges("paper"), S.ranges("span")
    ms, cs = [], []
    for i, r in enumerate((paper, paper, span)):
        m, c = S.sample(jax.random.PRNGKey(100 + i), r)
        ms.append(np.asarray(m)); cs.append(np.asarray(c))
    other = "a1" if robot != "a1" else "go1"
    m, c = S.robot_vectors(other)
    ms.append(m.astype(np.float32)); cs.append(c.astype(np.float32))
    return np.stack(ms), np.stack(cs)


@pytest.fixture(scope="module", params=["go1", "mini_cheetah"])
def edited(request):
    robot = request.param
    base = S.load_system(robot)
    batched = jax.jit(jax.vmap(lambda m, c: edit.apply(base, m, c)))
    morphs, ctrls = _vectors(robot)
    systems = batched(jnp.asarray(morphs), jnp.asarray(ctrls))
    refs = [S.load_mj_model(robot, morphs[i].astype(np.float64), ctrls[i].astype(np.float64))
            for i in range(len(morphs))]
    return dict(robot=robot, base=base, batched=batched, morphs=morphs, ctrls=ctrls,
                systems=systems, refs=refs)


def _rel_err(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return np.max(np.abs(a - b)) / (np.max(np.abs(b)) + 1e-12), np.max(np.abs(a - b))


def _field(sys, name, i):
    return np.asarray(getattr(sys, name))[i]


def test_arrays_match_mujoco_c(edited):
    for i, ref in enumerate(edited["refs"]):
        for name in ARRAYS:
            rel, ab = _rel_err(_field(edited["systems"], name, i), getattr(ref, name))
            assert rel < 2e-6 or ab < 1e-9, (edited["robot"], i, name, rel)
        rng = _field(edited["systems"], "jnt_range", i)[1:]
        np.testing.assert_allclose(rng, ref.jnt_range[1:], rtol=1e-6, atol=1e-7)


def test_derived_constants_match_mujoco_c(edited):
    for i, ref in enumerate(edited["refs"]):
        for name in DERIVED:
            rel, _ = _rel_err(_field(edited["systems"], name, i), getattr(ref, name))
            assert rel < 2e-5, (edited["robot"], i, name, rel)
        mi = float(np.asarray(edited["systems"].stat.meaninertia)[i])
        assert abs(mi - ref.stat.meaninertia) < 2e-5 * ref.stat.meaninertia


def test_stale_constants_are_wrong(edited):
    """Without the recompute the constants are off by far more than the tolerance."""
    base = edited["base"]
    worst = {}
    for i, ref in enumerate(edited["refs"]):
        stale = edit.apply(base, edited["morphs"][i], edited["ctrls"][i], recompute=False)
        for name in ("body_invweight0", "dof_invweight0", "body_subtreemass"):
            rel, _ = _rel_err(getattr(stale, name), getattr(ref, name))
            worst[name] = max(worst.get(name, 0.0), rel)
    print(f"\nstale-constant rel error ({edited['robot']}):", worst)
    assert all(v > 1e-2 for v in worst.values()), worst


def test_edit_of_an_edited_base(edited):
    """Rules compose: editing a morphed base gives the same model as editing the spec."""
    robot = edited["robot"]
    m0, c0 = edited["morphs"][0].astype(np.float64), edited["ctrls"][0].astype(np.float64)
    base0 = S.load_system(robot, morph=m0, ctrl=c0)
    # jitted (closed over base0): the eager edit dispatches its ops one by one (17 s vs 3 s)
    sys = jax.jit(edit.make_editor(base0))(edited["morphs"][1], edited["ctrls"][1])
    ref = edited["refs"][1]
    for name in ARRAYS + DERIVED:
        rel, ab = _rel_err(getattr(sys, name), getattr(ref, name))
        assert rel < 2e-5 or ab < 1e-9, (name, rel)


def test_home_qpos_and_foot_fk(edited):
    kin = jax.jit(lambda s, q: mjx.kinematics(s, mjx.make_data(s).replace(qpos=q)).geom_xpos)
    feet = [edited["refs"][0].geom(f"{leg}_foot").id for leg in S.LEGS]
    for i, ref in enumerate(edited["refs"][:2]):
        sys = jax.tree_util.tree_map(lambda x: x[i], edited["systems"])
        q = edit.home_qpos(edited["base"], edited["morphs"][i])
        np.testing.assert_allclose(q, ref.key_qpos[0], atol=1e-6)
        d = mujoco.MjData(ref)
        d.qpos[:] = ref.key_qpos[0]
        d.qpos[7:] += 0.3 * np.sin(np.arange(12))  # away from the default pose
        mujoco.mj_kinematics(ref, d)
        xpos = np.asarray(kin(sys, jnp.asarray(d.qpos, jnp.float32)))
        np.testing.assert_allclose(xpos[feet], d.geom_xpos[feet], atol=1e-6)


def test_vmap_matches_single_and_does_not_recompile(edited):
    base, batched = edited["base"], edited["batched"]
    one = jax.jit(lambda m, c: edit.apply(base, m, c))(edited["morphs"][2], edited["ctrls"][2])
    for name in ARRAYS + DERIVED:
        np.testing.assert_allclose(getattr(one, name), _field(edited["systems"], name, 2),
                                   rtol=1e-6, atol=1e-9)
    n = batched._cache_size()
    r = S.ranges("paper")
    keys = jax.random.split(jax.random.PRNGKey(7), 4)
    m, c = jax.vmap(lambda k: S.sample(k, r))(keys)
    out = batched(m, c)
    out = batched(out.body_mass[:, :14] * 0 + m, c)  # fed its own (traced) output
    assert batched._cache_size() == n
    assert out.body_mass.shape == (4, base.nbody)
