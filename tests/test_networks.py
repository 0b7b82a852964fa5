"""mcarl.networks: layer sizes (paper Table (c)), input sets P0-P5, the running normaliser
against NumPy, Gaussian helpers against closed forms / Monte Carlo, the student deploy path."""
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mcarl.networks import (
    INPUT_SETS,
    NetworkConfig,
    diag_gaussian_entropy,
    diag_gaussian_kl,
    diag_gaussian_log_prob,
    make_networks,
    normalize,
    normalizer_init,
    normalizer_update,
)

H, S = 30, 45


def obs_example(id_dim=4):
    return {"state": jnp.zeros(S), "privileged": jnp.zeros(18), "history": jnp.zeros((H, S)),
            "morph": jnp.zeros(14), "ctrl": jnp.zeros(8), "robot_id": jnp.zeros(id_dim)}


def kernel_shapes(tree):
    return [tuple(x.shape) for path, x in jax.tree_util.tree_flatten_with_path(tree)[0]
            if "kernel" in jax.tree_util.keystr(path)]


@pytest.mark.parametrize("input_set,d_m", [("state", None), ("state+id", 4), ("state+morph", 14),
                                           ("state+morph+ctrl", 22), ("state+ctrl", 8)])
def test_paper_layer_sizes_per_input_set(input_set, d_m):
    nets = make_networks(NetworkConfig(input_set=input_set), obs_example(), 12)
    params = nets.init(jax.random.PRNGKey(0))
    pp = params["policy"]
    z = 0 if d_m is None else 64
    if d_m is None:
        assert "morph_enc" not in pp
    else:
        assert kernel_shapes(pp["morph_enc"]) == [(d_m, 128), (128, 64)]
    assert kernel_shapes(pp["env_enc"]) == [(18, 256), (256, 128), (128, 18)]
    assert kernel_shapes(params["adapt"]) == [(H * S, 256), (256, 32), (32, 18)]
    x_dim = S + 18 + z
    assert kernel_shapes(pp["actor"]) == [(x_dim, 512), (512, 256), (256, 128), (128, 12)]
    assert kernel_shapes(pp["critic"]) == [(x_dim, 512), (512, 256), (256, 128), (128, 1)]
    assert pp["log_std"].shape == (12,)


def test_bad_input_set_and_sizes_raise_before_compile():
    with pytest.raises(ValueError, match=r"input_set.*allowed values"):
        NetworkConfig(input_set="state+morphology").validate()
    with pytest.raises(ValueError, match="actor_hidden"):
        NetworkConfig(actor_hidden=(512, 0)).validate()
    with pytest.raises(ValueError, match="activation"):
        NetworkConfig(activation="gelu").validate()
    ex = obs_example()
    del ex["ctrl"]
    with pytest.raises(ValueError, match="ctrl"):
        make_networks(NetworkConfig(input_set="state+ctrl"), ex, 12)
    assert set(INPUT_SETS) == {"state", "state+id", "state+morph", "state+morph+ctrl",
                               "state+ctrl"}


def test_morph_encoder_is_two_elu_layers():
    """z_m = ELU(W2 ELU(W1 m + b1) + b2), checked with NumPy on the initialised params."""
    nets = make_networks(NetworkConfig(input_set="state+morph"), obs_example(), 12)
    params = nets.init(jax.random.PRNGKey(1))
    m = np.random.default_rng(0).uniform(-1, 1, (5, 14)).astype(np.float32)
    p = params["policy"]["morph_enc"]["params"]["MLP_0"]
    elu = lambda x: np.where(x > 0, x, np.expm1(x))  # noqa: E731
    w1, b1 = np.asarray(p["Dense_0"]["kernel"]), np.asarray(p["Dense_0"]["bias"])
    w2, b2 = np.asarray(p["Dense_1"]["kernel"]), np.asarray(p["Dense_1"]["bias"])
    ref = elu(elu(m @ w1 + b1) @ w2 + b2)
    nobs = {k: jnp.zeros((5,) + v.shape) for k, v in obs_example().items()}
    nobs["morph"] = jnp.asarray(m)
    np.testing.assert_allclose(np.asarray(nets.morph_latent(params["policy"], nobs)), ref,
                               rtol=1e-5, atol=1e-5)


def test_encoder_input_changes_output_only_for_its_parts():
    """state+ctrl ignores morph; state+morph ignores ctrl; state ignores both."""
    rng = np.random.default_rng(0)
    base = {k: jnp.asarray(rng.normal(size=(3,) + v.shape), jnp.float32)
            for k, v in obs_example().items()}
    for input_set, sensitive in [("state", ()), ("state+morph", ("morph",)),
                                 ("state+ctrl", ("ctrl",)), ("state+morph+ctrl", ("morph", "ctrl")),
                                 ("state+id", ("robot_id",))]:
        nets = make_networks(NetworkConfig(input_set=input_set, actor_out_scale=1.0),
                             obs_example(), 12)
        params = nets.init(jax.random.PRNGKey(2))
        mu0, _ = nets.actor(params, base)
        for part in ("morph", "ctrl", "robot_id"):
            pert = dict(base, **{part: base[part] + 1.0})
            mu1, _ = nets.actor(params, pert)
            changed = float(jnp.max(jnp.abs(mu1 - mu0))) > 1e-6
            assert changed == (part in sensitive), (input_set, part)


def test_student_policy_runs_without_privileged_and_ignores_it():
    nets = make_networks(NetworkConfig(), obs_example(), 12)
    params = nets.init(jax.random.PRNGKey(3))
    rng = np.random.default_rng(1)
    obs = {k: jnp.asarray(rng.normal(size=(2,) + v.shape), jnp.float32)
           for k, v in obs_example().items()}
    no_priv = {k: v for k, v in obs.items() if k != "privileged"}
    a = jax.jit(nets.student_actor)(params, no_priv)
    assert a.shape == (2, 12) and bool(jnp.all(jnp.isfinite(a)))
    # The student path uses l_t = g(h_t): changing the history changes the action.
    a2 = nets.student_actor(params, dict(no_priv, history=no_priv["history"] + 1.0))
    assert float(jnp.max(jnp.abs(a2 - a))) > 0.0


def test_normalizer_matches_numpy_over_several_batches():
    rng = np.random.default_rng(0)
    ex = {"state": jnp.zeros(5), "history": jnp.zeros((3, 5)), "robot_id": jnp.zeros(2)}
    ns = normalizer_init(ex, ("state", "history"))
    batches = [rng.normal(loc=3.0, scale=2.0, size=(n, 5)) for n in (7, 1, 40, 13)]
    hbatches = [rng.normal(loc=-1.0, scale=0.5, size=(n, 3, 5)) for n in (7, 1, 40, 13)]
    upd = jax.jit(normalizer_update)
    for b, hb in zip(batches, hbatches):
        # leading axes [T, N] are flattened: feed the batch as [1, n]
        ns = upd(ns, {"state": jnp.asarray(b[None], jnp.float32),
                      "history": jnp.asarray(hb, jnp.float32), "robot_id": jnp.zeros((len(b), 2))})
    allb, allh = np.concatenate(batches), np.concatenate(hbatches)
    assert float(ns.count) == len(allb)
    np.testing.assert_allclose(ns.mean["state"], allb.mean(0), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(ns.var["state"], allb.var(0), rtol=1e-4)
    np.testing.assert_allclose(ns.var["history"], allh.var(0), rtol=1e-4)
    x = {"state": jnp.asarray(allb[:4], jnp.float32), "robot_id": jnp.ones((4, 2))}
    out = normalize(ns, x)
    np.testing.assert_allclose(out["state"], (allb[:4] - allb.mean(0)) / allb.std(0), rtol=1e-4,
                               atol=1e-4)
    np.testing.assert_array_equal(out["robot_id"], np.ones((4, 2)))  # no stats -> passthrough
    assert "history" not in out  # absent parts are skipped, not invented
    with pytest.raises(ValueError, match="normalize_keys"):
        normalizer_init(ex, ("privileged",))


def test_gaussian_helpers_against_closed_forms_and_monte_carlo():
    rng = np.random.default_rng(0)
    mu = rng.normal(size=(4, 3))
    ls = rng.normal(scale=0.3, size=(3,))
    a = rng.normal(size=(4, 3))
    sd = np.exp(ls)
    ref_lp = np.sum(-0.5 * ((a - mu) / sd) ** 2 - np.log(sd * math.sqrt(2 * math.pi)), -1)
    np.testing.assert_allclose(diag_gaussian_log_prob(mu, ls, a), ref_lp, rtol=1e-5)
    ref_h = np.sum(0.5 * np.log(2 * math.pi * math.e * sd**2))
    np.testing.assert_allclose(diag_gaussian_entropy(jnp.asarray(ls), (4,)), np.full(4, ref_h),
                               rtol=1e-5)
    # KL(p || q) by Monte Carlo from p
    mu_q, ls_q = mu + 0.3, ls - 0.2
    x = mu[0] + sd * rng.normal(size=(200_000, 3))
    lp = np.asarray(diag_gaussian_log_prob(mu[0], ls, x))
    lq = np.asarray(diag_gaussian_log_prob(mu_q[0], ls_q, x))
    kl = float(diag_gaussian_kl(mu[0], ls, mu_q[0], ls_q))
    assert abs(kl - np.mean(lp - lq)) < 0.01 * max(kl, 0.1) + 3 * np.std(lp - lq) / math.sqrt(2e5)


@pytest.mark.parametrize("flow", [True, False])
def test_critic_encoder_gradient_flag(flow):
    """network.critic_encoder_grad: True (walk-these-ways) -> the value's gradient reaches the
    env-factor and morph encoders; False -> it does not (stop_gradient), and the critic's
    output is the same either way."""
    cfg = NetworkConfig(input_set="state+morph", actor_hidden=(16,), critic_hidden=(16,),
                        morph_layers=(8, 4), env_encoder_hidden=(8,), adapt_hidden=(8,),
                        critic_encoder_grad=flow)
    nets = make_networks(cfg, obs_example(), 12)
    params = nets.init(jax.random.PRNGKey(0))
    rng = np.random.default_rng(0)
    obs = {k: jnp.asarray(rng.normal(size=(5,) + v.shape), jnp.float32)
           for k, v in obs_example().items()}

    def value_sum(pp):
        return jnp.sum(nets.critic({"policy": pp, "adapt": params["adapt"]}, obs))

    def value_sum_ac(pp):
        return jnp.sum(nets.actor_critic({"policy": pp, "adapt": params["adapt"]}, obs)[2])

    for fn in (value_sum, value_sum_ac):
        g = jax.grad(fn)(params["policy"])
        for enc in ("env_enc", "morph_enc"):
            norm = float(optax_norm(g[enc]))
            assert (norm > 0) == flow, (fn.__name__, enc, norm)
        assert float(optax_norm(g["critic"])) > 0


def optax_norm(tree):
    return jnp.sqrt(sum(jnp.sum(x * x) for x in jax.tree.leaves(tree)))
