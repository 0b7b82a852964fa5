"""PPO losses against independent NumPy references; the adaptive-KL rule on hand-made KLs; the
adaptation regression decreasing on a fixed batch."""
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from mcarl.networks import NetworkConfig, make_networks
from mcarl.ppo import losses


def np_gae(r, v, done, trunc, v_last, gamma, lam):
    """Plain double loop, per env, rsl_rl-style: time-outs add gamma*V(s_t) to the reward."""
    T, N = r.shape
    adv = np.zeros((T, N))
    for n in range(N):
        a = 0.0
        for t in reversed(range(T)):
            rt = r[t, n] + gamma * v[t, n] * trunc[t, n]
            v_next = v_last[n] if t == T - 1 else v[t + 1, n]
            nonterminal = 1.0 - done[t, n]
            delta = rt + gamma * v_next * nonterminal - v[t, n]
            a = delta + gamma * lam * nonterminal * a
            adv[t, n] = a
    return adv, adv + v


def test_gae_with_timeout_bootstrap_matches_numpy():
    rng = np.random.default_rng(0)
    T, N = 17, 5
    r = rng.normal(size=(T, N))
    v = rng.normal(size=(T, N))
    done = (rng.uniform(size=(T, N)) < 0.2).astype(np.float64)
    trunc = done * (rng.uniform(size=(T, N)) < 0.5)
    v_last = rng.normal(size=N)
    ref_adv, ref_ret = np_gae(r, v, done, trunc, v_last, 0.99, 0.95)
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    rb = losses.timeout_bootstrap(f32(r), f32(v), f32(trunc), 0.99)
    adv, ret = jax.jit(losses.gae)(rb, f32(v), f32(done), f32(v_last), 0.99, 0.95)
    np.testing.assert_allclose(adv, ref_adv, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(ret, ref_ret, rtol=1e-4, atol=1e-4)


def test_gae_lambda_one_no_dones_is_discounted_return_minus_value():
    T = 6
    r = np.arange(1.0, T + 1)
    v = np.full(T, 0.5)
    g = 0.9
    disc = np.array([sum(g**k * r[t + k] for k in range(T - t)) + g ** (T - t) * 2.0
                     for t in range(T)])
    adv, ret = losses.gae(jnp.asarray(r), jnp.asarray(v), jnp.zeros(T), jnp.asarray(2.0), g, 1.0)
    np.testing.assert_allclose(ret, disc, rtol=1e-5)
    np.testing.assert_allclose(adv, disc - 0.5, rtol=1e-5)


def test_surrogate_loss_matches_numpy():
    rng = np.random.default_rng(1)
    lp, lp_old, adv = rng.normal(size=(3, 64)) * np.array([[0.5], [0.5], [1.0]])
    ratio = np.exp(lp - lp_old)
    ref = np.mean([max(-a * q, -a * min(max(q, 0.8), 1.2)) for a, q in zip(adv, ratio)])
    np.testing.assert_allclose(losses.surrogate_loss(lp, lp_old, adv, 0.2), ref, rtol=1e-5)
    # Gradient is zero where the clipped branch is active.
    g = jax.grad(lambda x: losses.surrogate_loss(x, jnp.zeros(2), jnp.array([1.0, -1.0]), 0.2))(
        jnp.array([0.5, -0.5]))  # ratio e^0.5 > 1.2 with A>0; e^-0.5 < 0.8 with A<0
    np.testing.assert_array_equal(g, [0.0, 0.0])


def test_clipped_value_loss_matches_paper_formula():
    rng = np.random.default_rng(2)
    v, v_old, ret = rng.normal(size=(3, 50))
    ref = 0.0
    for a, b, c in zip(v, v_old, ret):
        vc = b + min(max(a - b, -0.2), 0.2)
        ref += 0.5 * max((a - c) ** 2, (vc - c) ** 2)
    np.testing.assert_allclose(losses.value_loss(v, v_old, ret, 0.2), ref / 50, rtol=1e-5)


def test_adaptation_mse_and_stop_gradient():
    rng = np.random.default_rng(3)
    s, t = rng.normal(size=(2, 10, 18))
    np.testing.assert_allclose(losses.adaptation_loss(s, t), np.mean((s - t) ** 2), rtol=1e-5)
    gt = jax.grad(lambda tt: losses.adaptation_loss(jnp.asarray(s), tt))(jnp.asarray(t))
    np.testing.assert_array_equal(gt, np.zeros_like(t))  # teacher target is stopped


@pytest.mark.parametrize("kl,lr,expected", [
    (0.05, 1e-3, 1e-3 / 1.5),   # kl > 2 * 0.01 -> decrease
    (0.021, 1e-3, 1e-3 / 1.5),
    (0.019, 1e-3, 1e-3),        # inside [kl*/2, 2 kl*] -> unchanged
    (0.006, 1e-3, 1e-3),
    (0.004, 1e-3, 1.5e-3),      # kl < kl*/2 -> increase
    (0.0, 1e-3, 1e-3),          # kl == 0 (first minibatch) -> no increase (rsl_rl)
    (0.5, 1.2e-5, 1e-5),        # clamp at the lower bound
    (1e-4, 9e-3, 1e-2),         # clamp at the upper bound
])
def test_adaptive_kl_rule(kl, lr, expected):
    out = losses.adaptive_lr(jnp.float32(lr), jnp.float32(kl), 0.01)
    np.testing.assert_allclose(float(out), expected, rtol=1e-6)


def test_adaptation_loss_decreases_on_fixed_batch():
    """Regressing l_t = g(h_t) onto a fixed teacher latent with Adam (lr 1e-3) lowers the MSE."""
    H, S, B = 30, 45, 256
    ex = {"state": jnp.zeros(S), "privileged": jnp.zeros(18), "history": jnp.zeros((H, S)),
          "morph": jnp.zeros(14)}
    nets = make_networks(NetworkConfig(), ex, 12)
    params = nets.init(jax.random.PRNGKey(0))
    k1, k2 = jax.random.split(jax.random.PRNGKey(1))
    priv = jax.random.normal(k1, (B, 18))
    # History carries information about the privileged factors (as motor strength shows in the
    # response): a fixed random linear embedding plus noise.
    mix = jax.random.normal(k2, (18, H * S)) / 4.0
    hist = (priv @ mix + 0.1 * jax.random.normal(k1, (B, H * S))).reshape(B, H, S)
    nobs = {"state": jnp.zeros((B, S)), "privileged": priv, "history": hist,
            "morph": jnp.zeros((B, 14))}
    target = nets.teacher_latent(params["policy"], nobs)
    tx = optax.adam(1e-3)

    @jax.jit
    def step(ap, os):
        lval, g = jax.value_and_grad(
            lambda a: losses.adaptation_loss(nets.student_latent(a, nobs), target))(ap)
        up, os = tx.update(g, os, ap)
        return optax.apply_updates(ap, up), os, lval

    ap, os = params["adapt"], tx.init(params["adapt"])
    hist_loss = []
    for _ in range(100):
        ap, os, lval = step(ap, os)
        hist_loss.append(float(lval))
    assert hist_loss[-1] < 0.2 * hist_loss[0], hist_loss[::10]
