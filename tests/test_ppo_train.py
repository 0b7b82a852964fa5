"""make_train on the toy env: a real learning run (with the curriculum hook), no recompilation,
vmapped seeds / hyperparameter sweep equal to single runs, input validation, deployment."""
import dataclasses
import logging

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mcarl.envs.toy import ToyJoystickEnv, UniformCurriculum
from mcarl.networks import NetworkConfig
from mcarl.ppo import HParams, PPOConfig, make_train

SMALL_NET = NetworkConfig(actor_hidden=(64, 64), critic_hidden=(64, 64), morph_layers=(32, 16),
                          env_encoder_hidden=(32,), adapt_hidden=(64,))
LEARN_ITERS = 80  # 80 x 128 envs x 24 steps = 245,760 env steps
# Forward-only commands: the env's own sampler draws vx in [-1, 1], so vx >= 0 everywhere
# proves every episode start went through the curriculum hook.
CURRICULUM = UniformCurriculum(low=(0.0, -1.0, -1.0), high=(1.0, 1.0, 1.0))


class CompileCounter(logging.Handler):
    def __init__(self):
        super().__init__()
        self.messages = []

    def emit(self, record):
        msg = record.getMessage()
        if "Compiling" in msg:
            self.messages.append(msg)


@pytest.fixture(scope="module")
def env():
    return ToyJoystickEnv(history_len=10)


@pytest.fixture(scope="module")
def trainer(env):
    cfg = PPOConfig(num_envs=128, rollout_length=24, num_iterations=LEARN_ITERS, network=SMALL_NET)
    return make_train(cfg, env, CURRICULUM)


# One small trainer for the tests of single learner features (the KL-following lr, the student
# rollout mask and latent regulariser, the teacher-envs KL, the std cap): the CPU recipe's
# combination of them (adaptive_iteration lr, student_rollout_frac, max_std), so one init and
# one iteration program serve them all instead of one pair per feature.
SMALL_CFG = PPOConfig(num_envs=32, rollout_length=8, num_minibatches=2, num_iterations=3,
                      network=SMALL_NET, student_rollout_frac=0.5,
                      lr_schedule="adaptive_iteration", max_std=(0.5, 0.1))


@pytest.fixture(scope="module")
def small(env):
    return make_train(SMALL_CFG, env, CURRICULUM)


@pytest.fixture(scope="module")
def learning_run(trainer):
    """Run the jitted iteration LEARN_ITERS times, counting XLA compiles after the first call."""
    ts = trainer.init(jax.random.PRNGKey(0))
    ts, m0 = trainer.train_iteration(ts)
    history = [jax.device_get(m0)]
    counter = CompileCounter()
    logger = logging.getLogger("jax")
    logger.addHandler(counter)
    try:
        with jax.log_compiles(True):
            for _ in range(LEARN_ITERS - 1):
                ts, m = trainer.train_iteration(ts)
                history.append(jax.device_get(m))
    finally:
        logger.removeHandler(counter)
    return ts, history, counter.messages


def test_learning_run_clears_threshold(learning_run):
    """Random policy (iteration 0: zero-mean, std-1 Gaussian) ~0.3 reward/step; tracking the
    command gives > 0.8 within 80 iterations (245,760 env steps)."""
    _, hist, _ = learning_run
    r = np.array([h["reward_per_step"] for h in hist])
    baseline = r[0]
    final = r[-5:].mean()
    print(f"\nreward/step: random {baseline:.3f} -> final {final:.3f}; every 10 it: "
          f"{np.round(r[::10], 3).tolist()}")
    ad = np.array([h["adaptation_loss"] for h in hist])
    var = np.array([h["teacher_latent_var"] for h in hist])
    print(f"adaptation MSE every 10 it: {np.round(ad[::10], 3).tolist()}; teacher-latent var: "
          f"{np.round(var[::10], 3).tolist()}")
    assert baseline < 0.4
    assert final > 0.8
    assert np.all(np.isfinite(r))


def test_no_recompilation_between_iterations(trainer, learning_run):
    _, _, compiles = learning_run
    iteration_compiles = [m for m in compiles if "iteration" in m]
    assert iteration_compiles == [], iteration_compiles
    assert trainer.train_iteration._cache_size() == 1
    # init with the default, explicit or python-float hyperparameters: the learning run's
    # init program (init(rng) there) serves them all
    counter = CompileCounter()
    logger = logging.getLogger("jax")
    logger.addHandler(counter)
    try:
        with jax.log_compiles(True):
            for hp in (None, HParams(), HParams(learning_rate=1e-3, entropy_coef=0.0)):
                trainer.init(jax.random.PRNGKey(2), hp)
    finally:
        logger.removeHandler(counter)
    assert [m for m in counter.messages if "init" in m] == [], counter.messages


def test_train_state_carry_keeps_structure_shapes_and_dtypes(trainer, learning_run):
    """The TrainState carry after 80 iterations has the init's tree structure, shapes, dtypes
    and weak types (a weak-typed leaf or a shape change would recompile every call)."""
    import chex

    ts_end, _, _ = learning_run
    ts0 = trainer.init(jax.random.PRNGKey(1))
    chex.assert_trees_all_equal_structs(ts0, ts_end)
    chex.assert_trees_all_equal_shapes_and_dtypes(ts0, ts_end)
    weak = [jax.tree_util.keystr(p) for p, x in jax.tree_util.tree_flatten_with_path(ts_end)[0]
            if getattr(x, "weak_type", False)]
    assert weak == [], weak
    chex.assert_tree_all_finite(ts_end.params)
    chex.assert_shape(ts_end.ep_return, (trainer.config.num_envs,))
    chex.assert_type(ts_end.iteration, jnp.int32)


def test_curriculum_hook_is_exercised(learning_run):
    ts, hist, _ = learning_run
    cs = ts.curriculum_state
    assert int(cs.updates) == LEARN_ITERS
    n_events = sum(float(h["episodes"]) for h in hist)
    assert n_events > 0
    np.testing.assert_allclose(float(cs.counts.sum()), n_events)
    np.testing.assert_allclose(float(cs.sum_lin.sum()),
                               sum(float(h["r_lin"] * h["episodes"]) for h in hist), rtol=1e-4)
    assert 0.0 <= float(cs.sum_ang.sum()) <= n_events
    cmd = np.asarray(ts.env_state.info["command"])
    assert cmd[:, 0].min() >= 0.0  # every episode start drew from the curriculum
    np.testing.assert_array_equal(np.asarray(ts.env_state.obs["state"][:, 3:6]), cmd)


def test_without_curriculum_env_sampler_is_used(env):
    cfg = PPOConfig(num_envs=128, network=SMALL_NET)
    ts = make_train(cfg, env, None).init(jax.random.PRNGKey(0))
    assert float(ts.env_state.info["command"][:, 0].min()) < 0.0
    assert ts.curriculum_state == ()


def test_student_deploy_policy_without_privileged(trainer, learning_run, env):
    ts, _, _ = learning_run
    policy = jax.jit(trainer.deploy_policy(ts))
    obs = {k: v for k, v in ts.env_state.obs.items() if k != "privileged"}
    a = policy(obs)
    assert a.shape == (128, 12) and bool(jnp.all(jnp.isfinite(a)))


def test_vmapped_seeds_and_lr_sweep_equal_single_runs(env, trainer, learning_run):
    """jax.vmap(train) over 3 (key, hparams) pairs == single runs of init + 2 jitted iterations.

    The config equals the learning run's except num_iterations, so the single runs reuse its
    compiled init / iteration programs (same HLO -> compile-cache hits); only the vmapped
    program is new."""
    cfg = PPOConfig(num_envs=128, rollout_length=24, num_iterations=2, network=SMALL_NET)
    tr = make_train(cfg, env, CURRICULUM)
    keys = jnp.stack([jax.random.PRNGKey(0), jax.random.PRNGKey(1), jax.random.PRNGKey(0)])
    hps = HParams(learning_rate=jnp.array([1e-3, 1e-3, 3e-4]),
                  entropy_coef=jnp.array([0.01, 0.01, 0.0])).broadcast(3)
    vts, vm = jax.jit(jax.vmap(tr.train))(keys, hps)
    for i, hp in [(1, HParams()), (2, HParams(learning_rate=3e-4, entropy_coef=0.0))]:
        sts = tr.init(keys[i], hp)
        sm = []
        for _ in range(2):
            sts, m = tr.train_iteration(sts)
            sm.append(m)
        jax.tree.map(lambda a, b: np.testing.assert_allclose(a[i], b, rtol=2e-4, atol=2e-5),
                     vts.params, sts.params)
        np.testing.assert_allclose(vm["learning_rate"][i], [m["learning_rate"] for m in sm],
                                   rtol=1e-5)
        np.testing.assert_allclose(vm["reward_per_step"][i], [m["reward_per_step"] for m in sm],
                                   rtol=1e-4)
    # The sweep really changed something: seed 0 with two learning rates differs.
    d = jax.tree.map(lambda x: float(jnp.max(jnp.abs(x[0] - x[2]))), vts.params["policy"])
    assert max(jax.tree.leaves(d)) > 1e-4


def test_bad_config_raises_before_compile(env):
    with pytest.raises(ValueError, match="broadcast"):
        HParams(learning_rate=jnp.ones(2)).broadcast(3)
    with pytest.raises(ValueError, match="num_devices"):
        make_train(PPOConfig(num_envs=7, num_devices=2), env)
    with pytest.raises(ValueError, match="rollout_length"):
        make_train(PPOConfig(num_envs=8, rollout_length=10, num_minibatches=4), env)
    with pytest.raises(ValueError, match="lr_schedule"):
        make_train(PPOConfig(lr_schedule="linear"), env)


def test_adaptive_iteration_lr_follows_kl(env, small):
    """lr_schedule="adaptive_iteration": the lr is constant within an iteration and the next
    iteration's lr is rsl_rl's rule applied to this iteration's mean KL over the teacher-latent
    envs (``kl_teacher``; the student envs' share is the adaptation module's drift)."""
    from mcarl.ppo.losses import adaptive_lr

    tr = small
    ts = tr.init(jax.random.PRNGKey(0), HParams(learning_rate=3e-2, desired_kl=0.01))
    lr = 3e-2
    moved = False
    for _ in range(3):
        ts, m = tr.train_iteration(ts)
        np.testing.assert_allclose(float(m["learning_rate"]), lr, rtol=1e-6)
        nxt = float(adaptive_lr(jnp.float32(lr), m["kl_teacher"], 0.01, 1.5, 1e-5, 1e-2))
        lr_state = float(ts.opt_state.hyperparams["learning_rate"])
        np.testing.assert_allclose(lr_state, nxt, rtol=1e-6)
        moved |= nxt != lr
        lr = nxt
    assert moved  # an lr of 3e-2 is above lr_max and gives a KL far above 0.02
    with pytest.raises(ValueError, match="num_envs"):
        make_train(PPOConfig(num_envs=0), env)
    with pytest.raises(ValueError, match="input_set"):
        make_train(PPOConfig(network=NetworkConfig(input_set="morph")), env)


def _latent_gap(tr, ts):
    """mean (e_t - l_t)^2 on the state's current observations."""
    from mcarl.networks import normalize

    cfg = tr.config
    obs = {k: ts.env_state.obs[k] for k in ("state", "privileged", "history", "morph")}
    nobs = normalize(ts.normalizer, obs, cfg.norm_std_min, cfg.norm_clip)
    e = tr.networks.teacher_latent(ts.params["policy"], nobs)
    l = tr.networks.student_latent(ts.params["adapt"], nobs)
    return float(jnp.mean((e - l) ** 2))


def test_student_rollout_mask_and_latent_regulariser(env, small):
    """ROA: envs under the student mask act on the adaptation module's latent (the rest on the
    teacher's), and latent_reg_coef pulls the teacher latent towards the student's."""
    tr = small
    cfg = tr.config
    ts = tr.init(jax.random.PRNGKey(3))
    from mcarl.networks import normalize

    obs = {k: ts.env_state.obs[k] for k in ("state", "privileged", "history", "morph")}
    nobs = normalize(ts.normalizer, obs, cfg.norm_std_min, cfg.norm_clip)
    mask = jnp.arange(32) < 16
    mu, _, v = tr.networks.actor_critic(ts.params, nobs, mask)
    mu_t, _, v_t = tr.networks.actor_critic(ts.params, nobs)
    mu_s = tr.networks.student_actor(ts.params, nobs)
    np.testing.assert_allclose(mu[:16], mu_s[:16], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(mu[16:], mu_t[16:], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(v, v_t, rtol=1e-5, atol=1e-6)  # the critic stays privileged
    assert not np.allclose(mu_s[:16], mu_t[:16])
    # the iteration runs, and its first minibatch saw ratio 1 (rollout and loss used one mask)
    ts1, m = tr.train_iteration(ts)
    assert np.isfinite(float(m["loss"])) and float(m["latent_reg"]) > 0
    # the regulariser: 6 iterations with a large coefficient leave a smaller latent gap
    gaps = {}
    for coef in (0.0, 20.0):
        t = tr.init(jax.random.PRNGKey(3), HParams(latent_reg_coef=coef, adapt_learning_rate=0.0))
        for _ in range(6):
            t, _ = tr.train_iteration(t)
        gaps[coef] = _latent_gap(tr, t)
    assert gaps[20.0] < 0.75 * gaps[0.0], gaps  # measured 0.86 vs 1.58
    with pytest.raises(ValueError, match="student_rollout_frac"):
        make_train(PPOConfig(student_rollout_frac=1.5, network=SMALL_NET), env)


def test_kl_teacher_excludes_the_adaptation_modules_drift(small):
    """With the policy frozen (lr 0 in the first iteration) only the adaptation module moves:
    the student envs' actor input l_t changes, so the mean KL is > 0, while the KL over the
    teacher-latent envs (what the lr schedules read) is 0."""
    tr = small
    ts = tr.init(jax.random.PRNGKey(4), HParams(learning_rate=0.0, adapt_learning_rate=1e-2))
    ts, m = tr.train_iteration(ts)
    assert float(m["kl"]) > 1e-6
    assert abs(float(m["kl_teacher"])) < 1e-7


def test_max_std_cap(env, small):
    """PPOConfig.max_std: std = cap * sigmoid(raw), started at 0.95 cap, the cap linear from
    start to end; the entropy bonus acts on the std below the cap (with the earlier hard
    min(std, cap) the gradient above the cap was 0 and entropy_coef changed nothing)."""
    import math

    from mcarl.ppo.train import STD_INIT_FRAC

    tr = small
    assert tr.config.max_std == (0.5, 0.1) and tr.config.num_iterations == 3
    stds = {}
    for coef in (0.0, 1.0):
        ts = tr.init(jax.random.PRNGKey(0), HParams(entropy_coef=coef))
        ts, m = tr.train_iteration(ts)
        # the first minibatch saw std 0.95 * 0.5; the mean over the 10 moves by ~lr only
        want = 12 * (0.5 + 0.5 * math.log(2 * math.pi) + math.log(STD_INIT_FRAC * 0.5))
        np.testing.assert_allclose(float(m["entropy"]), want, atol=0.05)
        assert 0.8 * 0.3 < float(m["action_std"]) < 0.3  # below the cap at iteration 1
        ts, m = tr.train_iteration(ts)
        assert 0.8 * 0.1 < float(m["action_std"]) < 0.1
        assert np.isfinite(float(m["loss"]))
        raw = np.asarray(ts.params["policy"]["log_std"])
        stds[coef] = raw - math.log(STD_INIT_FRAC / (1 - STD_INIT_FRAC))
    # the entropy bonus (coef 1 dominates the loss) raises every dimension's std parameter by
    # a few lr per iteration (Adam; measured +0.005 over 2 iterations at lr 1e-3)
    assert np.all(stds[1.0] > 0.002), stds[1.0]
    assert np.mean(stds[1.0]) > np.mean(stds[0.0]) + 0.002, stds
    with pytest.raises(ValueError, match="max_std"):
        make_train(PPOConfig(max_std=(1.0,), network=SMALL_NET), env)


class MirrorToy(ToyJoystickEnv):
    """The toy env with its symmetry: v, command and action -> -v, -command, -action (the
    toy's forces are linear in the action and its friction in v, so a negated state driven by
    the negated action moves as the negation)."""

    def mirror_obs(self, obs):
        return {k: (-v if k in ("state", "history") else v) for k, v in obs.items()}

    def mirror_action(self, action):
        return -action


def _equivariance_error(tr, ts, env):
    """mean ||pi(M s) - M pi(s)||^2 of the deployed (student) policy on the env's current
    observations."""
    pol = jax.vmap(tr.deploy_policy(ts))
    obs = ts.env_state.obs
    return float(jnp.mean((pol(env.mirror_obs(obs)) - env.mirror_action(pol(obs))) ** 2))


def test_mirror_loss_makes_the_deployed_policy_equivariant(env, small):
    """ppo.mirror_coef: the loss pulls pi(M s) towards M pi(s); after 20 iterations the
    deployed student policy (reached through the student envs' actor input and the mirrored
    adaptation regression) is several times more equivariant than the same recipe's without
    it, and the loss itself falls. An env without mirror maps, or a negative weight, fails
    before any compile. (The mirrored states carry vx < 0, which the curriculum never
    commands: without the loss nothing shapes the policy there.)"""
    sym = MirrorToy(history_len=10)
    tr = make_train(dataclasses.replace(SMALL_CFG, mirror_coef=5.0), sym, CURRICULUM)
    errs, losses = {}, []
    for name, t in (("off", small), ("on", tr)):
        ts = t.init(jax.random.PRNGKey(0))
        for _ in range(20):
            ts, m = t.train_iteration(ts)
            if name == "on":
                losses.append(float(m["mirror_loss"]))
                assert np.isfinite(float(m["adaptation_loss_mirror"]))
            else:  # off: no mirrored pass is built
                assert "mirror_loss" not in m and "adaptation_loss_mirror" not in m
        errs[name] = _equivariance_error(t, ts, sym)
    assert errs["on"] < 0.5 * errs["off"], errs  # measured 0.0058 vs 0.0158
    assert losses[-1] < 0.3 * losses[0], losses  # measured 0.062 -> 0.0074
    with pytest.raises(ValueError, match="mirror_coef.*mirror_obs"):
        make_train(dataclasses.replace(SMALL_CFG, mirror_coef=1.0), env, CURRICULUM)
    with pytest.raises(ValueError, match="mirror_coef"):
        make_train(dataclasses.replace(SMALL_CFG, mirror_coef=-1.0), sym, CURRICULUM)
