"""Tests for mcarl.curriculum: config validation, bin geometry, sampling, the HACL network against
flax.linen.LSTMCell, each baseline's rule on hand-made cases (NumPy references), purity,
determinism, no recompilation, and HACL on a synthetic reward landscape."""
import contextlib

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax._src import dispatch

from mcarl.curriculum import (KINDS, bin_centers, bin_ids_of, default_config, hacl,
                              make_curriculum, synthetic)

M = 512  # events per update in the small tests


@contextlib.contextmanager
def count_compiles():
    """Counts jaxpr traces and MLIR lowerings (each new compile does both, cache hit or not)."""
    counts = {"n": 0}
    events = (dispatch.JAXPR_TRACE_EVENT, dispatch.JAXPR_TO_MLIR_MODULE_EVENT)

    def listener(event, duration, **kw):
        if event in events:
            counts["n"] += 1

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        yield counts
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)


def tiny_config(kind, **section):
    """5 x 1 x 5 grid of 1-wide cells over vx, wz in [-2.5, 2.5]; initial box = the centre cell."""
    cfg = default_config(kind)
    cfg.n_bins = (5, 1, 5)
    cfg.vx_max, cfg.vy_max, cfg.wz_max = (-2.5, 2.5), (-1.0, 1.0), (-2.5, 2.5)
    cfg.vx_init, cfg.vy_init, cfg.wz_init = (-0.5, 0.5), (-1.0, 1.0), (-0.5, 0.5)
    if section:
        getattr(cfg, kind).update(section)
    return cfg


@pytest.fixture(scope="module")
def curricula():
    """Default-config curriculum per kind with jitted update / sample (shared across tests)."""
    out = {}
    for kind in KINDS:
        cur = make_curriculum(default_config(kind))
        out[kind] = (cur, jax.jit(cur.init), jax.jit(cur.update),
                     jax.jit(cur.sample, static_argnums=2))
    return out


def random_events(key, n=M, n_bins=4000):
    k1, k2, k3, k4 = jax.random.split(key, 4)
    return (jax.random.randint(k1, (n,), 0, n_bins), jax.random.uniform(k2, (n,)),
            jax.random.uniform(k3, (n,)), jax.random.uniform(k4, (n,)) < 0.8)


# ----------------------------------------------------------------------------------- config

def test_default_config_is_the_paper_grid(curricula):
    cfg = default_config("hacl")
    c = bin_centers(cfg)
    assert c.shape == (4000, 3)
    # widths derived from the paper's counts: 12/20, 2/10, 10/20
    np.testing.assert_allclose(np.unique(np.round(np.diff(np.unique(c[:, 0])), 9)), [0.6])
    np.testing.assert_allclose(np.unique(np.round(np.diff(np.unique(c[:, 1])), 9)), [0.2])
    np.testing.assert_allclose(np.unique(np.round(np.diff(np.unique(c[:, 2])), 9)), [0.5])
    np.testing.assert_allclose([c[:, 0].min(), c[:, 0].max()], [-5.7, 5.7])
    np.testing.assert_allclose([c[:, 2].min(), c[:, 2].max()], [-4.75, 4.75])
    # C order over (vx, vy, wz): id = (ix * 10 + iy) * 20 + iz
    np.testing.assert_allclose(c[(3 * 10 + 4) * 20 + 7], [-6 + 3.5 * 0.6, -1 + 4.5 * 0.2,
                                                         -5 + 7.5 * 0.5])
    np.testing.assert_array_equal(np.asarray(bin_ids_of(cfg, jnp.asarray(c))), np.arange(4000))
    cur, init, _, _ = curricula["hacl"]
    st = init(jax.random.key(0))
    assert int(st.open.sum()) == 4 * 10 * 4  # vx centres +-0.3, +-0.9; wz +-0.25, +-0.75
    np.testing.assert_allclose(np.asarray(cur.command_range(st)),
                               [[-1.2, 1.2], [-1.0, 1.0], [-1.0, 1.0]], atol=1e-6)


@pytest.mark.parametrize("mutate, field", [
    (lambda c: setattr(c, "kind", "bogus"), "'kind'"),
    (lambda c: setattr(c, "n_bins", (20, 10)), "'n_bins'"),
    (lambda c: setattr(c, "n_bins", (20, 0, 20)), "'n_bins'"),
    (lambda c: setattr(c, "vx_max", (6.0, -6.0)), "'vx_max'"),
    (lambda c: setattr(c, "wz_init", (-6.0, 1.0)), "'wz_init'"),
    (lambda c: setattr(c.hacl, "hidden", 0), "'hacl.hidden'"),
    (lambda c: setattr(c.hacl, "lr", -1e-3), "'hacl.lr'"),
    (lambda c: setattr(c.hacl, "lin_threshold", 1.5), "'hacl.lin_threshold'"),
    (lambda c: setattr(c.hacl, "uniform_mix", 1.5), r"'hacl.uniform_mix' must lie in \[0.0, 1.0\]"),
    (lambda c: setattr(c, "hacl", dict(c.hacl.to_dict(), replay_len=2.5)), "'hacl.replay_len'"),
    (lambda c: delattr(c, "hacl"), "'hacl'"),
])
def test_invalid_config_raises_naming_the_field(mutate, field):
    cfg = default_config("hacl")
    mutate(cfg)
    with pytest.raises(ValueError, match=field):
        make_curriculum(cfg)


def test_unknown_kind_lists_allowed_values():
    with pytest.raises(ValueError, match="hacl.*grid.*range.*uniform"):
        default_config("curriculum9000")
    with pytest.raises(ValueError, match="'kind'"):
        make_curriculum({"kind": "nope"})
    cfg = default_config("hacl")
    cfg.kind = "grid"  # every default config carries every kind's section
    assert make_curriculum(cfg).kind == "grid"


def test_config_as_dataclass_or_dict():
    import dataclasses

    @dataclasses.dataclass
    class Cfg:
        kind: str = "uniform"
        n_bins: tuple = (4, 2, 4)
        vx_max: tuple = (-2.0, 2.0)
        vy_max: tuple = (-1.0, 1.0)
        wz_max: tuple = (-2.0, 2.0)
        vx_init: tuple = (-2.0, 2.0)
        vy_init: tuple = (-1.0, 1.0)
        wz_init: tuple = (-2.0, 2.0)

    cur = make_curriculum(Cfg())
    assert cur.grid.size == 32
    cur2 = make_curriculum(dataclasses.asdict(Cfg()))
    assert cur2.grid.size == 32


# --------------------------------------------------------------------------------- sampling

@pytest.mark.parametrize("kind", KINDS)
def test_samples_lie_in_their_bins_and_only_in_weighted_bins(curricula, kind):
    cur, init, update, sample = curricula[kind]
    st = init(jax.random.key(0))
    st = update(st, *random_events(jax.random.key(1)))
    cmds, bins = sample(st, jax.random.key(2), 4096)
    cmds, bins = np.asarray(cmds), np.asarray(bins)
    assert cmds.shape == (4096, 3) and bins.shape == (4096,) and bins.dtype == np.int32
    g = cur.grid
    lo = g.cell_low()[bins]
    assert np.all(cmds >= lo - 1e-6) and np.all(cmds <= lo + g.width + 1e-6)
    w = np.asarray(cur.weights(st))
    assert np.all(w[bins] > 0)
    rng = np.asarray(cur.command_range(st))
    assert np.all(cmds >= rng[:, 0] - 1e-6) and np.all(cmds <= rng[:, 1] + 1e-6)
    np.testing.assert_allclose(w.sum(), 1.0, rtol=1e-5)


def test_bin_frequencies_follow_weights():
    """Hand-set weights on a tiny grid; empirical bin frequencies of 200k draws match them."""
    cur = make_curriculum(tiny_config("grid"))  # sampling is shared by every bin-based kind
    st = cur.init(jax.random.key(0))
    w = np.zeros(25, np.float32)
    w[[0, 7, 12, 24]] = [0.1, 0.2, 0.3, 0.4]
    st = st.replace(weights=jnp.asarray(w))
    _, bins = jax.jit(cur.sample, static_argnums=2)(st, jax.random.key(3), 200_000)
    freq = np.bincount(np.asarray(bins), minlength=25) / 200_000
    np.testing.assert_allclose(freq, w, atol=0.005)
    assert freq[w == 0].sum() == 0


# ------------------------------------------------------------------- purity, determinism, jit

@pytest.mark.parametrize("kind", KINDS)
def test_deterministic_and_no_recompile(curricula, kind):
    cur, init, update, sample = curricula[kind]
    st0 = init(jax.random.key(0))
    ev = random_events(jax.random.key(1))
    a, b = update(st0, *ev), update(st0, *ev)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    c1, b1 = sample(a, jax.random.key(5), 64)
    c2, b2 = sample(a, jax.random.key(5), 64)
    np.testing.assert_array_equal(np.asarray(c1), np.asarray(c2))
    np.testing.assert_array_equal(np.asarray(b1), np.asarray(b2))
    # the input carry is not modified (pure): re-running from st0 gives the same result again
    np.testing.assert_array_equal(np.asarray(update(st0, *ev).weights), np.asarray(a.weights))
    # feeding the carry back in compiles nothing new (inputs prepared outside the count)
    keys = [jax.random.key(10 + i) for i in range(4)]
    evs = [random_events(jax.random.key(20 + i)) for i in range(4)]
    jax.block_until_ready(sample(a, keys[0], M))
    with count_compiles() as n:
        st = a
        for k, ev in zip(keys, evs):
            bins = sample(st, k, M)[1]
            st = update(st, bins, *ev[1:])
        jax.block_until_ready(st)
    assert n["n"] == 0, f"{kind}: {n['n']} recompiles across repeated update/sample calls"
    assert jax.tree.structure(st) == jax.tree.structure(st0)


# ------------------------------------------------------------------------------ HACL network

def test_gathered_lstm_equals_flax_lstmcell_on_one_hot_input():
    """BinLSTM's gather form == flax.linen.LSTMCell on [one-hot(bin), r_lin, r_ang]; the pooled
    step == the mean of LSTMCell's per-event states (events of a bin share their reward)."""
    n_b, hid = 4000, 128
    net = hacl.BinLSTM(n_bins=n_b, hidden=hid, pred_init=0.5, input_bins=n_b)
    net5 = hacl.BinLSTM(n_bins=n_b, hidden=hid, pred_init=0.5, input_bins=5)
    bins = jnp.array([5, 5, 17, 3999, 2000, 17, 5, 0])  # 5 distinct bins

    @jax.jit
    def compute(key):
        k = jax.random.split(key, 4)
        z = jnp.zeros((hid,))
        params = net.init(k[0], z, z, jnp.zeros((n_b,)), jnp.zeros((n_b, 2)))["params"]
        c0 = 0.3 * jax.random.normal(k[1], (hid,))
        h0 = 0.3 * jax.random.normal(k[2], (hid,))
        per_bin_r = jax.random.uniform(k[3], (n_b, 2))
        r = per_bin_r[bins]
        x = jnp.concatenate([jax.nn.one_hot(bins, n_b), r], axis=-1)          # [8, 4002]
        carry = (jnp.broadcast_to(c0, (8, hid)), jnp.broadcast_to(h0, (8, hid)))
        ref, _ = nn.LSTMCell(features=hid).apply(
            {"params": hacl.as_lstm_cell_params(params)}, carry, x)
        v = {"params": params}
        count = jnp.zeros((n_b,)).at[bins].add(1.0)
        return dict(
            h0=h0, ref=ref,
            cell=net.apply(v, c0, h0, bins, r, method=hacl.BinLSTM.cell),
            pooled=net.apply(v, c0, h0, count, per_bin_r, method=hacl.BinLSTM.observe),
            top5=net5.apply(v, c0, h0, count, per_bin_r, method=hacl.BinLSTM.observe),
            empty=net.apply(v, c0, h0, jnp.zeros((n_b,)), per_bin_r,
                            method=hacl.BinLSTM.observe))

    out = jax.tree.map(np.asarray, compute(jax.random.key(0)))
    (c_ref, h_ref) = out["ref"]
    np.testing.assert_allclose(out["cell"][0], c_ref, atol=1e-5)
    np.testing.assert_allclose(out["cell"][1], h_ref, atol=1e-5)
    np.testing.assert_allclose(out["pooled"][0], c_ref.mean(0), atol=1e-5)
    np.testing.assert_allclose(out["pooled"][1], h_ref.mean(0), atol=1e-5)
    # the top-k form keeps the k most visited bins only: with k >= #observed bins it is exact
    np.testing.assert_allclose(out["top5"][1], h_ref.mean(0), atol=1e-5)
    # no events -> state unchanged
    np.testing.assert_array_equal(out["empty"][1], out["h0"])
    assert np.abs(h_ref - out["h0"]).max() > 1e-2  # and the cell does move the state


def test_hacl_first_loss_is_the_per_event_mse(curricula):
    """Initial predictions are the prior 0.5 for every bin, so the first update's loss must be
    the plain per-event MSE of 0.5 against the observed rewards (masked events excluded)."""
    _, init, update, _ = curricula["hacl"]
    st = init(jax.random.key(0))
    np.testing.assert_allclose(np.asarray(hacl.predictions(st)), 0.5)
    bins, rl, ra, mask = (np.asarray(a) for a in random_events(jax.random.key(7)))
    st1 = update(st, bins, rl, ra, mask)
    m = mask.astype(bool)
    ref = 0.5 * (np.mean((0.5 - rl[m]) ** 2) + np.mean((0.5 - ra[m]) ** 2))
    np.testing.assert_allclose(float(st1.model.loss), ref, rtol=1e-5)


def test_hacl_weight_rule_and_frontier_hand_case():
    """Tiny grid, centre bin open, prior 0.95 >= thresholds. Events in the centre bin make it
    mastered -> its 8 (vx, wz) neighbours open with an equal share; unvisited bins (prior only)
    never open others; the raw scores follow W + 0.2 (r_lin_hat + r_ang_hat) / 2 and the weights
    are W normalised over the open bins."""
    cur = make_curriculum(tiny_config("hacl", pred_init=0.95, hidden=16))
    update = jax.jit(cur.update)
    st = jax.jit(cur.init)(jax.random.key(0))
    centre = 12  # (ix, iz) = (2, 2)
    assert np.flatnonzero(np.asarray(st.open)).tolist() == [centre]
    ev = (jnp.full((64,), centre), jnp.full((64,), 0.95), jnp.full((64,), 0.95),
          jnp.ones((64,), bool))
    st1 = update(st, *ev)
    expect_open = np.zeros((5, 5), bool)
    expect_open[1:4, 1:4] = True
    np.testing.assert_array_equal(np.asarray(st1.open).reshape(5, 5), expect_open)
    w1 = np.asarray(st1.weights)
    np.testing.assert_allclose(w1[expect_open.reshape(-1)], 1 / 9, rtol=1e-5)
    assert np.all(w1[~expect_open.reshape(-1)] == 0)
    np.testing.assert_allclose(np.asarray(cur.command_range(st1)),
                               [[-1.5, 1.5], [-1, 1], [-1.5, 1.5]], atol=1e-6)
    pred1 = np.asarray(hacl.predictions(st1))
    unseen = np.arange(25) != centre
    np.testing.assert_allclose(pred1[unseen], 0.95, rtol=1e-6)  # no gradient reaches them
    for i in range(3):  # only the centre is ever visited: the frontier stays put
        prev = st1
        st1 = update(st1, *ev)
        np.testing.assert_array_equal(np.asarray(st1.open), np.asarray(prev.open))
        p = np.asarray(hacl.predictions(st1))
        w_ref = np.where(np.asarray(prev.open), np.asarray(prev.model.score) + 0.2 * p.mean(-1), 0)
        np.testing.assert_allclose(np.asarray(st1.model.score), w_ref, rtol=1e-5)
        np.testing.assert_allclose(np.asarray(st1.weights), w_ref / w_ref.sum(), rtol=1e-5)


def test_hacl_weights_keep_the_history():
    """After k updates the HACL weights are proportional to W_0 + 0.2 * (sum of the k scores),
    not to the last score: of two open bins, the one tracked well for 14 updates and badly in
    the 10 after them keeps the larger weight. (The earlier rule, renormalising the already normalised
    weights, follows the latest prediction: this test fails on it.)"""
    cfg = tiny_config("hacl", pred_init=0.5, hidden=16, min_visits=10**6,  # frontier closed
                      lr=0.03)  # a fast learner, so the predictions follow the rewards
    cfg.vx_init = (-1.0, 0.0)  # two open cells: vx centres -1 and 0, wz 0
    cur = make_curriculum(cfg)
    update = jax.jit(cur.update)
    st = jax.jit(cur.init)(jax.random.key(0))
    open_ids = np.flatnonzero(np.asarray(st.open))
    assert len(open_ids) == 2, open_ids
    a, b = open_ids
    scores = []
    n = 64
    for k in range(24):
        good, bad = (a, b) if k < 14 else (b, a)  # a tracked well 14 times, then b 10 times
        ids = jnp.concatenate([jnp.full((n,), good), jnp.full((n,), bad)])
        r = jnp.concatenate([jnp.full((n,), 1.0), jnp.full((n,), 0.0)])
        st = update(st, ids, r, r, jnp.ones((2 * n,), bool))
        scores.append(0.5 * np.asarray(hacl.predictions(st)).sum(-1))
    total = 1.0 + 0.2 * np.sum(scores, axis=0)
    w = np.asarray(st.weights)
    np.testing.assert_allclose(w[[a, b]], total[[a, b]] / total[[a, b]].sum(), rtol=1e-4)
    last = scores[-1]
    assert last[b] > last[a]      # the latest prediction favours b ...
    assert w[a] > w[b]            # ... the history still favours a


def test_hacl_uniform_mix_blends_scores_with_uniform_over_open_bins():
    """uniform_mix m: the sampling weights are (1 - m) W / sum W + m / n_open on the open bins
    (0 elsewhere), while the raw scores and the frontier are those of m = 0 for the same events
    (the predictions do not depend on the weights)."""
    states = {}
    for mix in (0.0, 0.5):
        cfg = tiny_config("hacl", pred_init=0.95, hidden=16, lr=0.03)
        cfg.hacl.uniform_mix = mix
        cur = make_curriculum(cfg)
        update = jax.jit(cur.update)
        st = jax.jit(cur.init)(jax.random.key(0))
        centre = 12
        for k in range(6):  # the centre opens its neighbours, one neighbour then tracks badly
            ids = jnp.concatenate([jnp.full((32,), centre), jnp.full((32,), 13)])
            r = jnp.concatenate([jnp.full((32,), 0.95), jnp.full((32,), 0.1)])
            st = update(st, ids, r, r, jnp.ones((64,), bool))
        states[mix] = st
    plain, mixed = states[0.0], states[0.5]
    np.testing.assert_array_equal(np.asarray(mixed.open), np.asarray(plain.open))
    np.testing.assert_allclose(np.asarray(mixed.model.score), np.asarray(plain.model.score),
                               rtol=1e-6)
    op = np.asarray(plain.open)
    assert 1 < op.sum() < 25
    w0 = np.asarray(plain.weights)
    assert w0[13] < w0[12]  # the badly tracked bin has the smaller score share
    np.testing.assert_allclose(np.asarray(mixed.weights), np.where(op, 0.5 * w0 + 0.5 / op.sum(), 0),
                               rtol=1e-5)


# ------------------------------------------------------------------------------- baselines

def test_grid_rule_hand_case():
    """walk-these-ways rule: bins within one cell of a bin with a successful event (r_lin > 0.8
    and r_ang > 0.7) gain 0.2, clipped to [0, 1]; failures and masked events change nothing."""
    cur = make_curriculum(tiny_config("grid"))
    update = jax.jit(cur.update)
    st = cur.init(jax.random.key(0))
    score0 = np.zeros((5, 5))
    score0[2, 2] = 1.0
    np.testing.assert_array_equal(np.asarray(st.model.score).reshape(5, 5), score0)
    # events: bin 12 success; bin 0 lin ok but ang 0.69 (fail); bin 24 success but masked out
    bins = jnp.array([12, 0, 24, 12])
    rl = jnp.array([0.81, 0.95, 0.99, 0.1])
    ra = jnp.array([0.71, 0.69, 0.99, 0.1])
    mask = jnp.array([True, True, False, True])
    st1 = update(st, bins, rl, ra, mask)
    ref = score0.copy()
    ref[1:4, 1:4] += 0.2
    ref = np.clip(ref, 0, 1)
    np.testing.assert_allclose(np.asarray(st1.model.score).reshape(5, 5), ref, atol=1e-6)
    np.testing.assert_allclose(np.asarray(st1.weights).reshape(5, 5), ref / ref.sum(), rtol=1e-5)
    for _ in range(6):
        st1 = update(st1, bins, rl, ra, mask)
    ref = np.clip(score0 + 7 * 0.2 * np.pad(np.ones((3, 3)), 1), 0, 1)
    np.testing.assert_allclose(np.asarray(st1.model.score).reshape(5, 5), ref, atol=1e-6)
    # a success at the edge bin 0 opens only its in-grid neighbours
    st2 = update(st, jnp.array([0]), jnp.array([0.9]), jnp.array([0.9]), jnp.array([True]))
    opened = np.asarray(st2.model.score).reshape(5, 5) > 0
    ref_open = np.zeros((5, 5), bool)
    ref_open[:2, :2] = True
    ref_open[2, 2] = True
    np.testing.assert_array_equal(opened, ref_open)


def test_range_rule_hand_case():
    """legged_gym rule: mean r_lin > 0.8 widens vx by 0.5 per side, capped at the max; the
    induced bin weights match the histogram of sampled commands."""
    cfg = tiny_config("range")
    cur = make_curriculum(cfg)
    update = jax.jit(cur.update)
    st = cur.init(jax.random.key(0))
    np.testing.assert_allclose(np.asarray(cur.command_range(st)), [[-.5, .5], [-1, 1], [-.5, .5]])
    ones = jnp.ones((4,), bool)
    st = update(st, jnp.zeros(4, jnp.int32), jnp.array([0.9, 0.9, 0.9, 0.75]), jnp.ones(4), ones)
    np.testing.assert_allclose(np.asarray(st.low), [-1.0, -1, -0.5])   # mean 0.8625 > 0.8
    np.testing.assert_allclose(np.asarray(st.high), [1.0, 1, 0.5])     # wz_step 0: wz fixed
    st_same = update(st, jnp.zeros(4, jnp.int32), jnp.array([0.9, 0.9, 0.7, 0.7]), jnp.ones(4),
                     ones)  # mean 0.8: not > 0.8
    np.testing.assert_allclose(np.asarray(st_same.low), np.asarray(st.low))
    masked = update(st, jnp.zeros(4, jnp.int32), jnp.array([0.1, 1, 1, 1.0]), jnp.ones(4),
                    jnp.array([True, False, False, False]))  # only the 0.1 event counts
    np.testing.assert_allclose(np.asarray(masked.low), np.asarray(st.low))
    empty = update(st, jnp.zeros(4, jnp.int32), jnp.ones(4), jnp.ones(4), ~ones)
    np.testing.assert_allclose(np.asarray(empty.low), np.asarray(st.low))
    for _ in range(5):
        st = update(st, jnp.zeros(4, jnp.int32), jnp.ones(4), jnp.ones(4), ones)
    np.testing.assert_allclose(np.asarray(st.low), [-2.5, -1, -0.5])    # capped at vx max
    # bins reported: weights == exact overlap fractions; histogram of samples agrees
    cur2 = make_curriculum(default_config("range"))
    st2 = cur2.init(jax.random.key(0))
    cmds, bins = jax.jit(cur2.sample, static_argnums=2)(st2, jax.random.key(1), 100_000)
    cmds, bins = np.asarray(cmds), np.asarray(bins)
    assert np.all(np.abs(cmds[:, 0]) <= 1.0) and np.all(np.abs(cmds[:, 2]) <= 1.0)
    np.testing.assert_array_equal(bins, np.asarray(bin_ids_of(default_config("range"),
                                                              jnp.asarray(cmds))))
    w = np.asarray(st2.weights)
    freq = np.bincount(bins, minlength=4000) / len(bins)
    np.testing.assert_allclose(freq, w, atol=0.003)
    # vx cells [-1.2,-0.6] and [0.6,1.2] are cut by the box [-1,1]: 0.4/2 of vx mass vs 0.6/2
    vx_marg = w.reshape(20, 10, 20).sum(axis=(1, 2))
    np.testing.assert_allclose(vx_marg[8:12], [0.2, 0.3, 0.3, 0.2], atol=1e-6)


def test_uniform_is_uniform_and_static(curricula):
    cur, init, update, _ = curricula["uniform"]
    st = init(jax.random.key(0))
    np.testing.assert_allclose(np.asarray(st.weights), 1 / 4000, rtol=1e-5)
    st1 = update(st, *random_events(jax.random.key(3)))
    np.testing.assert_array_equal(np.asarray(st1.weights), np.asarray(st.weights))
    np.testing.assert_allclose(np.asarray(cur.command_range(st1)), [[-6, 6], [-1, 1], [-5, 5]])
    assert int(st1.visits.sum()) == int(random_events(jax.random.key(3))[3].sum())


# ------------------------------------------------------------------ synthetic landscape (HACL)

@pytest.fixture(scope="module")
def hacl_landscape_run():
    cur = make_curriculum(default_config("hacl"))
    run = jax.jit(lambda k: synthetic.run(cur, k, 100, 4096))
    st, w_hist = run(jax.random.key(0))
    return cur, st, np.asarray(w_hist)


def test_hacl_learns_the_landscape_and_grows(hacl_landscape_run):
    cur, st, w_hist = hacl_landscape_run
    c = bin_centers(default_config("hacl"))
    t_lin, t_ang = (np.asarray(a) for a in synthetic.bump_rewards(jnp.asarray(c)))
    pred = np.asarray(hacl.predictions(st))
    seen = np.asarray(st.visits) >= 10
    assert seen.sum() > 300
    r_lin = np.corrcoef(pred[seen, 0], t_lin[seen])[0, 1]
    r_ang = np.corrcoef(pred[seen, 1], t_ang[seen])[0, 1]
    assert r_lin > 0.9 and r_ang > 0.9, (r_lin, r_ang)
    assert np.mean(np.abs(pred[seen] - np.stack([t_lin, t_ang], -1)[seen])) < 0.05
    # range grows well beyond the initial box ([-1.2, 1.2] x [-1, 1]) but stops where the
    # landscape's rewards fall below the thresholds (the max box is [-6, 6] x [-5, 5])
    rng = np.asarray(cur.command_range(st))
    assert rng[0, 0] <= -2.4 and rng[0, 1] >= 3.0, rng
    assert rng[2, 0] <= -2.5 and rng[2, 1] >= 2.5, rng
    assert rng[0, 0] >= -4.2 and rng[0, 1] <= 4.8 and np.all(np.abs(rng[2]) <= 4.0), rng
    # weights: a distribution on open bins only, tracking the true reward of the bins
    w = np.asarray(st.weights)
    op = np.asarray(st.open)
    np.testing.assert_allclose(w.sum(), 1, rtol=1e-5)
    assert np.all(w[~op] == 0)
    score = 0.5 * (t_lin + t_ang)
    assert np.corrcoef(w[op], score[op])[0, 1] > 0.8
    assert (w * score).sum() > score[op].mean()
    # the open region was grown gradually (weights over time have a growing support)
    support = (w_hist > 0).sum(axis=1)
    assert support[0] == 160 and support[-1] > 4 * support[0], support
    assert np.all(np.diff(support) >= 0) and np.count_nonzero(np.diff(support)) >= 3, support


@pytest.mark.parametrize("kind", ["hacl", "grid", "range"])
def test_vmap_over_seeds_matches_single_runs(curricula, kind):
    """The learner vmaps train(rng, ...) over seeds: init / sample / update must batch and give
    the per-seed results (the single runs reuse the module's compiled functions)."""
    cur, init, update, sample = curricula[kind]
    keys = jax.random.split(jax.random.key(0), 2)

    def one(key, init, sample, update):
        st = init(key)
        cmds, bins = sample(st, key, M)
        r_lin, r_ang = synthetic.bump_rewards(cmds)
        return update(st, bins, r_lin, r_ang, jnp.ones((M,), bool))

    batched = jax.jit(jax.vmap(lambda k: one(k, cur.init, cur.sample, cur.update)))(keys)
    for b in range(2):
        single = one(keys[b], init, sample, update)
        for x, y in zip(jax.tree.leaves(batched), jax.tree.leaves(single)):
            np.testing.assert_allclose(np.asarray(x)[b], np.asarray(y), rtol=1e-4, atol=1e-6)
