"""One jitted PPO training iteration over an explicit ``TrainState`` carry.

``make_train(config, env, curriculum=None)`` returns a ``Trainer`` with

* ``init(rng, hparams=None) -> TrainState``     (jitted)
* ``train_iteration(TrainState) -> (TrainState, metrics)``   (jitted; ONE XLA program:
  rollout scan, GAE, epochs x minibatches scan, adaptation regression, normaliser and
  curriculum updates)
* ``train(rng, hparams=None) -> (TrainState, metrics)``     (pure, not jitted: ``lax.scan`` of
  ``config.num_iterations`` iterations; ``jax.jit(jax.vmap(trainer.train))(keys, hparams)``
  trains several seeds / hyperparameter values in one compiled program)
* ``iteration`` / ``init_fn``: the un-jitted pure versions, ``deploy_policy(ts)``: the student
  policy (obs dict without ``privileged`` -> deterministic action).

One iteration
-------------
1. Rollout: ``lax.scan`` over T steps of the vmapped env. Per step the teacher actor samples
   a ~ N(mu, sigma^2) on the normalised observation; ``env.step`` auto-resets. With a
   curriculum, envs whose ``info['first']`` (or ``info['resample']``: a new command segment,
   env ``command.resample_s``) is set get a command drawn by ``curriculum.sample`` written
   with ``env.set_commands``. Each step records the episode-end event (bin id of the episode
   that ended, ``metrics['r_lin']``, ``metrics['r_ang']``, mask = done; seg_mask = done or a
   segment's end: the curriculum's events).
2. Time-out bootstrapping (``losses.timeout_bootstrap``), GAE, batch advantage normalisation.
3. ``num_epochs`` x ``num_minibatches`` scan. A minibatch holds every env with
   T / num_minibatches of its time steps (a fresh random permutation of each env's T steps per
   epoch): the same sample count as rsl_rl's shuffle of all T*N samples, stratified by env,
   and -- the reason -- the gather stays inside each env, so with the env axis sharded over
   devices it needs no cross-device traffic and the result does not depend on the device count.
   The observations are normalised once (the rollout's statistics, see 4) for all epochs.
   Per minibatch (rsl_rl order): forward pass, KL(old || new) on it, adaptive lr update
   (``lr_schedule="adaptive"``; ``"adaptive_iteration"`` applies the same rule once per
   iteration to the iteration's mean KL; ``"fixed"`` none; with student rollouts the rule reads
   the KL of the teacher-latent envs, ``kl_teacher``), PPO loss gradient (global-norm clip
   1.0, Adam with the new lr), then one Adam step of the adaptation module on
   MSE(l_t, stop_grad(e_t)) with the updated teacher encoder (walk-these-ways order). With
   ``mirror_coef > 0`` (envs/symmetry.py) the update also holds the observations of the
   left-right mirrored robot (``env.mirror_obs``, normalised with the same statistics): the
   actor's mean there, on each env's latent, is pulled towards the mirror of its mean on
   the real ones (stopped), weighted by ``mirror_coef``, and the adaptation module regresses
   the mirrored teacher latent from the mirrored history too (half its gradient each); the
   adaptation module's forward pass is shared by the two (its
   params and inputs are the same in both: the PPO loss reads l_t under stop-gradient, the
   adaptation step back-propagates through it with ``jax.vjp``).
4. The observation normaliser absorbs the rollout's observations *after* the update, so the
   rollout and the update use identical statistics (ratios start at exactly 1); ``init`` seeds
   it with the reset observations.
5. ``curriculum.update(cstate, bin_ids, r_lin, r_ang, seg_mask)`` with the flattened T*N
   buffer.

Data parallelism
----------------
With ``config.num_devices = D > 1`` the env batch axis of every env-state leaf (and the
rollout buffers) is sharded over a 1-D ``jax.sharding.Mesh`` of D devices (axis "env") with
``NamedSharding``; parameters, optimiser states, normaliser and curriculum are replicated.
``jit`` (GSPMD) partitions the program: env steps (``batched_step``: the env's compacted-reset
``batch_step`` under ``jax.shard_map``, one shard of envs per device) and per-env gathers run
locally, batch means
(losses, advantage statistics, normaliser moments) become all-reduces, so gradients are
averaged across devices exactly as in the 1-device program.

Multi-host: call ``jax.distributed.initialize()`` on every host before building the trainer,
then build the mesh over ``jax.devices()`` (global devices, e.g. ``num_devices =
jax.device_count()``); ``init`` produces a globally sharded TrainState and every host runs the
same ``train_iteration``. Each host only holds its addressable env shards; metrics are
replicated. (Not exercised in tests: only 1-host multi-device is, on CPU.)
"""
import math
from typing import Any, Callable, Dict, NamedTuple, Optional

import flax.struct
import jax
import jax.numpy as jnp
import optax
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from mcarl.networks import (
    Normalizer,
    diag_gaussian_entropy,
    diag_gaussian_kl,
    diag_gaussian_log_prob,
    make_networks,
    normalize,
    normalizer_init,
    normalizer_update,
)
from mcarl.ppo import losses
from mcarl.ppo.config import HParams, PPOConfig

# Under an exploration-std cap the policy's std is cap * sigmoid(raw), started at 0.95 of the
# cap (close to the hard-capped start the CPU recipe was tuned with: std = cap from step 0).
STD_INIT_FRAC = 0.95
_STD_INIT_LOGIT = math.log(STD_INIT_FRAC / (1.0 - STD_INIT_FRAC))


@flax.struct.dataclass
class TrainState:
    params: Dict[str, Any]  # {"policy": ..., "adapt": ...}
    opt_state: Any  # PPO optimiser (inject_hyperparams(chain(clip, adam)))
    adapt_opt_state: Any  # adaptation-module Adam
    normalizer: Normalizer
    env_state: Any  # batched brax State, leading axis num_envs
    curriculum_state: Any  # () without a curriculum
    rng: jax.Array
    hparams: HParams
    iteration: jax.Array  # int32
    env_steps: jax.Array  # float32 (int32 overflows past 2^31 steps)
    ep_return: jax.Array  # [N] running undiscounted return of the current episodes
    ep_length: jax.Array  # [N]

    @property
    def learning_rate(self):
        return self.opt_state.hyperparams["learning_rate"]


class Transition(NamedTuple):
    obs: Dict[str, jax.Array]
    action: jax.Array
    logp: jax.Array
    mu: jax.Array
    value: jax.Array
    reward: jax.Array
    done: jax.Array
    truncation: jax.Array


class Events(NamedTuple):
    """Episode-end events of one step (mask = an episode ended in this env; seg_mask = a
    command segment ended: the episode, or its command where the env resamples it mid-episode,
    info['resample']). bin_id / r_lin / r_ang are the ended segment's, the curriculum's events."""

    bin_id: jax.Array
    r_lin: jax.Array
    r_ang: jax.Array
    mask: jax.Array
    ep_return: jax.Array
    ep_length: jax.Array
    seg_mask: jax.Array


class Trainer(NamedTuple):
    init: Callable
    train_iteration: Callable
    train: Callable
    init_fn: Callable
    iteration: Callable
    networks: Any
    config: PPOConfig
    mesh: Optional[Mesh]
    deploy_policy: Callable
    used_keys: tuple  # observation parts the teacher path reads (the student: all but privileged)


def _obs_example(env):
    """Single-env observation dict (shapes only) via eval_shape of reset."""
    st = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    if not isinstance(st.obs, dict):
        raise ValueError(
            f"env.reset(rng).obs must be a dict of observation parts (state, privileged, "
            f"history, morph, ctrl, robot_id); got {type(st.obs).__name__}")
    return {k: jnp.zeros(v.shape, v.dtype) for k, v in st.obs.items()}


def batched_step(env, mesh: Optional[Mesh] = None) -> Callable:
    """The env step over a batch of envs [N], as the rollout calls it.

    ``env.batch_step`` when the env has one (resets only for the done envs; each env's result is
    its ``jax.vmap(env.step)`` result), else ``jax.vmap(env.step)``. Over a mesh (axis "env")
    each device runs ``batch_step`` on its own shard of envs (``jax.shard_map``): the gather of
    done envs stays on the device and no device falls back to computing a reset for every env.
    """
    if not hasattr(env, "batch_step"):
        return jax.vmap(env.step)
    if mesh is None:
        return env.batch_step
    return jax.shard_map(env.batch_step, mesh=mesh, in_specs=(P("env"), P("env")),
                         out_specs=P("env"),
                         check_vma=False)  # the while_loop's trip count differs per shard


def make_train(config: PPOConfig, env, curriculum=None) -> Trainer:
    config = config.validate()
    ncfg = config.network
    obs_ex = _obs_example(env)
    nets = make_networks(ncfg, obs_ex, env.action_size)
    used_keys = ("state",) + ncfg.encoder_parts + (("clock",) if "clock" in obs_ex else ())
    if ncfg.use_privileged:
        used_keys += ("privileged", "history")
    norm_keys = tuple(k for k in ncfg.normalize_keys if k in used_keys) if config.normalize_obs \
        else ()
    N, T, M, E = config.num_envs, config.rollout_length, config.num_minibatches, config.num_epochs
    A = env.action_size
    mirror = config.mirror_coef > 0
    if mirror and not (hasattr(env, "mirror_obs") and hasattr(env, "mirror_action")):
        raise ValueError(f"PPOConfig.mirror_coef={config.mirror_coef!r} needs an env with "
                         f"mirror_obs / mirror_action (envs/symmetry.py); "
                         f"{type(env).__name__} has none: use 0")

    tx = optax.inject_hyperparams(
        lambda learning_rate: optax.chain(optax.clip_by_global_norm(config.max_grad_norm),
                                          optax.adam(learning_rate)))
    adapt_tx = optax.inject_hyperparams(optax.adam)

    mesh = None
    if config.num_devices > 1:
        mesh = Mesh(jax.devices()[: config.num_devices], ("env",))

    def constrain_env(tree, axis=0):
        """Shard the env axis (``axis``) of every leaf over the mesh (no-op on 1 device)."""
        if mesh is None:
            return tree
        spec = P(*([None] * axis + ["env"]))
        return jax.tree.map(
            lambda x: jax.lax.with_sharding_constraint(x, NamedSharding(mesh, spec)), tree)

    v_reset = jax.vmap(env.reset)
    # An env may offer a batched step that computes resets only for the envs that are done
    # (JoystickEnv.batch_step: identical results to vmap(step), ~15% cheaper). Its gather of the
    # done envs spans its whole batch, so over a mesh each device runs it on its own shard of
    # envs (shard_map): the resets stay local and every env's result is still its vmap(step).
    v_step = batched_step(env, mesh)
    v_set = jax.vmap(env.set_commands) if curriculum is not None else None
    # envs whose actor reads the student latent (rollout and loss), see PPOConfig
    n_student = int(round(config.student_rollout_frac * N))  # 0 unless use_privileged
    student_mask = (jnp.arange(N) < n_student) if n_student else None

    def log_std_cap(iteration):
        """log of the exploration-std cap at ``iteration`` (PPOConfig.max_std; +inf: none)."""
        if not config.max_std:
            return jnp.float32(jnp.inf)
        s0, s1 = (float(v) for v in config.max_std)
        frac = jnp.clip(iteration.astype(jnp.float32) / max(config.num_iterations - 1, 1), 0, 1)
        return jnp.log(s0 + (s1 - s0) * frac)

    def exploration_log_std(raw, log_cap):
        """The policy's log-std from its parameter ``params['policy']['log_std']``: the parameter
        itself without a cap; with ``max_std``, std = cap * sigmoid(raw), strictly below the cap
        with a nonzero gradient everywhere, so the entropy bonus and the surrogate both act on
        it (a hard min(std, cap) has zero gradient above the cap: exploration was then a fixed
        schedule and ``entropy_coef`` did nothing)."""
        if not config.max_std:
            return raw
        return log_cap + jax.nn.log_sigmoid(raw)

    def select(obs):
        return {k: obs[k] for k in used_keys}

    def nobs_of(nstate, obs):
        return normalize(nstate, select(obs), config.norm_std_min, config.norm_clip)

    def apply_curriculum(cstate, key, env_state):
        if curriculum is None:
            return env_state
        cmds, bins = curriculum.sample(cstate, key, N)
        # a new episode, or a new command segment of one (env command.resample_s)
        mask = env_state.info["first"] > 0
        if "resample" in env_state.info:
            mask = mask | (env_state.info["resample"] > 0)
        return v_set(env_state, cmds, bins, mask)

    # ------------------------------------------------------------------------------- init
    def init_fn(rng, hparams: Optional[HParams] = None) -> TrainState:
        hp = (HParams() if hparams is None else hparams).as_arrays()
        k_net, k_env, k_cur, k_cs, k_rest = jax.random.split(rng, 5)
        params = nets.init(k_net)
        if config.max_std:
            # std = cap * sigmoid(raw): start at STD_INIT_FRAC of the cap
            pol = dict(params["policy"])
            pol["log_std"] = jnp.full_like(pol["log_std"], _STD_INIT_LOGIT)
            params = dict(params, policy=pol)
        env_state = constrain_env(v_reset(jax.random.split(k_env, N)))
        cstate = () if curriculum is None else curriculum.init(k_cur)
        env_state = constrain_env(apply_curriculum(cstate, k_cs, env_state))
        nstate = normalizer_init(obs_ex, norm_keys)
        if norm_keys:
            nstate = normalizer_update(nstate, select(env_state.obs))
        opt_state = tx(learning_rate=hp.learning_rate).init(params["policy"])
        adapt_opt_state = adapt_tx(learning_rate=hp.adapt_learning_rate).init(params["adapt"])
        return TrainState(
            params=params, opt_state=opt_state, adapt_opt_state=adapt_opt_state,
            normalizer=nstate, env_state=env_state, curriculum_state=cstate, rng=k_rest,
            hparams=hp, iteration=jnp.zeros((), jnp.int32), env_steps=jnp.zeros((), jnp.float32),
            ep_return=constrain_env(jnp.zeros((N,), jnp.float32)),
            ep_length=constrain_env(jnp.zeros((N,), jnp.float32)))

    # ---------------------------------------------------------------------------- rollout
    def rollout(ts: TrainState, key):
        params, nstate, cstate = ts.params, ts.normalizer, ts.curriculum_state
        log_cap = log_std_cap(ts.iteration)
        # env metrics logged as rollout means: per-step ones (reward terms, speeds) averaged
        # over T x N, per-episode ones ("ep_*", nonzero only at episode ends) over episodes
        m_example = ts.env_state.metrics
        step_keys = tuple(k for k in m_example
                          if not k.startswith("ep_") and k not in ("r_lin", "r_ang"))
        ep_keys = tuple(k for k in m_example if k.startswith("ep_"))

        def step(carry, k):
            env_state, ep_ret, ep_len, msum = carry
            k_act, k_cur = jax.random.split(k)
            obs = select(env_state.obs)
            nobs = normalize(nstate, obs, config.norm_std_min, config.norm_clip)
            mu, log_std, value = nets.actor_critic(params, nobs, student_mask)
            log_std = exploration_log_std(log_std, log_cap)
            action = mu + jnp.exp(log_std) * jax.random.normal(k_act, mu.shape)
            logp = diag_gaussian_log_prob(mu, log_std, action)
            nxt = v_step(env_state, action)
            nxt = constrain_env(apply_curriculum(cstate, k_cur, nxt))
            done = nxt.done.astype(jnp.float32)
            trunc = nxt.info["truncation"].astype(jnp.float32)
            ep_ret = ep_ret + nxt.reward
            ep_len = ep_len + 1.0
            zeros = jnp.zeros_like(done)
            # Bin of the episode (command segment) that ended: the env's own record if it
            # keeps one, else the pre-step bin (the same thing: the segment's command was in
            # force during the step).
            pre_bin = env_state.info.get("bin_id", jnp.zeros((N,), jnp.int32))
            seg_end = done > 0
            if "resample" in nxt.info:
                seg_end = seg_end | (nxt.info["resample"] > 0)
            ev = Events(bin_id=nxt.info.get("episode_bin_id", pre_bin),
                        r_lin=nxt.metrics.get("r_lin", zeros), r_ang=nxt.metrics.get("r_ang", zeros),
                        mask=done > 0, ep_return=ep_ret, ep_length=ep_len, seg_mask=seg_end)
            tr = Transition(obs=obs, action=action, logp=logp, mu=mu, value=value,
                            reward=nxt.reward.astype(jnp.float32), done=done, truncation=trunc)
            ep_ret = ep_ret * (1.0 - done)
            ep_len = ep_len * (1.0 - done)
            msum = {k_: msum[k_] + jnp.sum(nxt.metrics[k_].astype(jnp.float32))
                    for k_ in msum}
            return (nxt, ep_ret, ep_len, msum), (tr, ev)

        msum0 = {k_: jnp.zeros((), jnp.float32) for k_ in step_keys + ep_keys}
        (env_state, ep_ret, ep_len, msum), (trs, evs) = jax.lax.scan(
            step, (ts.env_state, ts.ep_return, ts.ep_length, msum0), jax.random.split(key, T))
        trs = constrain_env(trs, axis=1)
        last_value = nets.critic(params, nobs_of(nstate, env_state.obs))
        n_ep = jnp.maximum(jnp.sum(evs.mask.astype(jnp.float32)), 1.0)
        env_metrics = {f"env/{k_}": msum[k_] / (T * N) for k_ in step_keys}
        env_metrics.update({f"env/{k_}": msum[k_] / n_ep for k_ in ep_keys})
        return env_state, ep_ret, ep_len, trs, evs, last_value, env_metrics

    # ----------------------------------------------------------------------------- update
    def ppo_loss(pp, params, batch, nobs, adv, ret, hp, log_cap, lat_s, lat_s_m=None):
        full = {"policy": pp, "adapt": params["adapt"]}
        mb_mask = None if student_mask is None else student_mask[:, None]  # [N, T/M]
        mu, log_std, value, lat_t, lat_s = nets.actor_critic_latents(full, nobs, mb_mask, lat_s)
        log_std = exploration_log_std(log_std, log_cap)
        logp = diag_gaussian_log_prob(mu, log_std, batch["action"])
        surr = losses.surrogate_loss(logp, batch["logp"], adv, hp.clip_eps)
        vloss = losses.value_loss(value, batch["value"], ret, hp.value_clip_eps)
        ent = jnp.mean(diag_gaussian_entropy(log_std, logp.shape))
        loss = surr + hp.value_coef * vloss - hp.entropy_coef * ent
        aux = {}
        if ncfg.use_privileged:
            # ROA: pull e_t towards the (stopped) student latent; hp.latent_reg_coef = 0 is
            # plain teacher-student training (the term is still logged)
            reg = losses.adaptation_loss(lat_t, lat_s)
            loss = loss + hp.latent_reg_coef * reg
            aux["latent_reg"] = reg
        kl_s = diag_gaussian_kl(batch["mu"], batch["log_std"], jax.lax.stop_gradient(mu),
                                jax.lax.stop_gradient(log_std))  # [N, T/M]
        kl = jnp.mean(kl_s)
        if mb_mask is None:
            kl_teacher = kl
        else:
            # KL over the envs whose actor reads the teacher latent e_t: what the policy's lr
            # controls. On the student envs the adaptation module (its own optimiser and lr)
            # also moves the actor's input l_t; late in a quickstart that part alone kept the
            # mean KL at ~0.03 with the policy lr at its 1e-5 floor (runs/qs5).
            w = jnp.broadcast_to(~mb_mask, kl_s.shape).astype(jnp.float32)
            kl_teacher = jnp.sum(w * kl_s) / jnp.maximum(jnp.sum(w), 1.0)
        if mirror:
            # the mirrored robot's action towards the mirror of this one's (stopped: PPO shapes
            # the policy on the states it visited, the mirror loss carries that to their mirror
            # images), each env on the latent its actor reads
            mu_m = nets.actor_mean(full, batch["nobs_m"], mb_mask, lat_s_m)
            sym = jnp.mean(jnp.square(mu_m - jax.lax.stop_gradient(env.mirror_action(mu))))
            loss = loss + config.mirror_coef * sym
            aux["mirror_loss"] = sym
        return loss, dict(aux, surrogate=surr, value_loss=vloss, entropy=ent, kl=kl,
                          kl_teacher=kl_teacher)

    def minibatch_step(carry, mb):
        params, opt_state, adapt_opt_state, hp, log_cap = carry
        batch, adv, ret = mb
        nobs = batch["nobs"]  # normalised once per iteration (the statistics are fixed here)
        lat_s = adapt_vjp = lat_s_m = adapt_vjp_m = None
        if ncfg.use_privileged:
            # One forward pass of the adaptation module serves the PPO loss (ROA term, student
            # envs' actor input; both stop-gradient) and the adaptation step below: its params
            # and inputs are the same in both, so its vjp gives the adaptation gradient.
            lat_s, adapt_vjp = jax.vjp(lambda ap_: nets.student_latent(ap_, nobs),
                                       params["adapt"])
            if mirror:  # the same on the mirrored histories (mirror loss, mirrored regression)
                lat_s_m, adapt_vjp_m = jax.vjp(
                    lambda ap_: nets.student_latent(ap_, batch["nobs_m"]), params["adapt"])
        (loss, aux), grads = jax.value_and_grad(ppo_loss, has_aux=True)(
            params["policy"], params, batch, nobs, adv, ret, hp, log_cap, lat_s, lat_s_m)
        lr = opt_state.hyperparams["learning_rate"]
        if config.lr_schedule == "adaptive":
            lr = losses.adaptive_lr(lr, aux["kl_teacher"], hp.desired_kl, config.lr_factor,
                                    config.lr_min, config.lr_max)
        opt_state = opt_state._replace(hyperparams={**opt_state.hyperparams, "learning_rate": lr})
        updates, opt_state = tx(learning_rate=lr).update(grads, opt_state, params["policy"])
        pp = optax.apply_updates(params["policy"], updates)
        metrics = dict(aux, loss=loss, learning_rate=lr, grad_norm=optax.tree.norm(grads))
        ap = params["adapt"]
        if ncfg.use_privileged:
            target = nets.teacher_latent(pp, nobs)
            aloss, g_lat = jax.value_and_grad(losses.adaptation_loss)(lat_s, target)
            (agrads,) = adapt_vjp(g_lat)
            if mirror:
                # the student also regresses the mirrored robot's teacher latent from the
                # mirrored history: half of its loss each
                target_m = nets.teacher_latent(pp, batch["nobs_m"])
                aloss_m, g_m = jax.value_and_grad(losses.adaptation_loss)(lat_s_m, target_m)
                (agrads_m,) = adapt_vjp_m(g_m)
                agrads = jax.tree.map(lambda a, b: 0.5 * (a + b), agrads, agrads_m)
                metrics["adaptation_loss_mirror"] = aloss_m
            aup, adapt_opt_state = adapt_tx(learning_rate=hp.adapt_learning_rate).update(
                agrads, adapt_opt_state, ap)
            ap = optax.apply_updates(ap, aup)
            metrics["adaptation_loss"] = aloss
            # Scale for reading the MSE: the teacher latent's variance over the minibatch.
            metrics["teacher_latent_var"] = jnp.mean(jnp.var(
                target.reshape(-1, target.shape[-1]), axis=0))
        return (dict(policy=pp, adapt=ap), opt_state, adapt_opt_state, hp, log_cap), metrics

    def update(ts: TrainState, trs: Transition, last_value, key):
        hp = ts.hparams
        rewards = losses.timeout_bootstrap(trs.reward, trs.value, trs.truncation, hp.gamma)
        adv, ret = losses.gae(rewards, trs.value, trs.done, last_value, hp.gamma, hp.gae_lambda)
        if config.normalize_advantages:
            adv_n = (adv - jnp.mean(adv)) / (jnp.std(adv) + 1e-8)
        else:
            adv_n = adv
        log_cap = log_std_cap(ts.iteration)
        log_std = exploration_log_std(ts.params["policy"]["log_std"], log_cap)
        # The update reads the observations normalised with the rollout's statistics (the
        # normaliser absorbs this rollout only after the update): normalised once, here, not
        # once per minibatch and epoch (the history alone is 30 x 48 floats per sample).
        nobs_all = normalize(ts.normalizer, trs.obs, config.norm_std_min, config.norm_clip)
        data = dict(nobs=nobs_all, action=trs.action, logp=trs.logp, mu=trs.mu, value=trs.value,
                    log_std=jnp.broadcast_to(log_std, trs.mu.shape))
        if mirror:  # the mirrored robot's observations, normalised with the same statistics
            data["nobs_m"] = normalize(ts.normalizer, env.mirror_obs(trs.obs),
                                       config.norm_std_min, config.norm_clip)
        # [T, N, ...] -> [N, T, ...] so each env's steps are contiguous on its shard.
        data, adv_n, ret = jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), (data, adv_n, ret))
        data, adv_n, ret = constrain_env((data, adv_n, ret))

        def epoch(carry, k):
            perms = jax.vmap(lambda kk: jax.random.permutation(kk, T))(jax.random.split(k, N))
            idx = jnp.swapaxes(perms.reshape(N, M, T // M), 0, 1)  # [M, N, T/M]

            def take(x, i):  # x [N, T, ...], i [N, T/M] -> [N, T/M, ...]
                return jax.vmap(lambda xe, ie: xe[ie])(x, i)

            def mb_fn(c, i):
                mb = jax.tree.map(lambda x: take(x, i), (data, adv_n, ret))
                return minibatch_step(c, constrain_env(mb))

            return jax.lax.scan(mb_fn, carry, idx)

        carry = (ts.params, ts.opt_state, ts.adapt_opt_state, hp, log_cap)
        (params, opt_state, adapt_opt_state, _, _), m = jax.lax.scan(
            epoch, carry, jax.random.split(key, E))
        metrics = jax.tree.map(jnp.mean, m)
        metrics["learning_rate"] = m["learning_rate"][-1, -1]
        if config.lr_schedule == "adaptive_iteration":
            # rsl_rl's rule once per iteration on the iteration's mean KL (the lr for the next)
            lr = losses.adaptive_lr(metrics["learning_rate"], metrics["kl_teacher"], hp.desired_kl,
                                    config.lr_factor, config.lr_min, config.lr_max)
            opt_state = opt_state._replace(
                hyperparams={**opt_state.hyperparams, "learning_rate": lr})
        if ncfg.use_privileged:
            metrics["adaptation_loss_first"] = m["adaptation_loss"][0, 0]
            metrics["adaptation_loss_last"] = m["adaptation_loss"][-1, -1]
        metrics["value_mean"] = jnp.mean(trs.value)
        metrics["return_mean"] = jnp.mean(ret)
        return params, opt_state, adapt_opt_state, metrics

    # -------------------------------------------------------------------------- iteration
    def iteration(ts: TrainState):
        rng, k_roll, k_upd = jax.random.split(ts.rng, 3)
        env_state, ep_ret, ep_len, trs, evs, last_value, env_metrics = rollout(ts, k_roll)
        params, opt_state, adapt_opt_state, metrics = update(ts, trs, last_value, k_upd)
        metrics.update(env_metrics)
        nstate = ts.normalizer
        if norm_keys:
            nstate = normalizer_update(nstate, trs.obs)
        flat = jax.tree.map(lambda x: x.reshape((T * N,) + x.shape[2:]), evs)
        cstate = ts.curriculum_state
        if curriculum is not None:
            # a negative bin id (the joystick env's stand-still episodes) is no curriculum event
            cstate = curriculum.update(cstate, flat.bin_id, flat.r_lin, flat.r_ang,
                                       flat.seg_mask & (flat.bin_id >= 0))
        if curriculum is not None and hasattr(curriculum, "command_range"):
            cr = curriculum.command_range(cstate)  # [3, 2] box commands are drawn from
            metrics.update({"curriculum/vx_min": cr[0, 0], "curriculum/vx_max": cr[0, 1],
                            "curriculum/wz_max": cr[2, 1]})
        mask = flat.mask.astype(jnp.float32)
        n_ep = jnp.sum(mask)
        denom = jnp.maximum(n_ep, 1.0)
        seg = flat.seg_mask.astype(jnp.float32)
        seg_n = jnp.maximum(jnp.sum(seg), 1.0)
        metrics.update(
            reward_per_step=jnp.mean(trs.reward), episodes=n_ep, segments=jnp.sum(seg),
            episode_return=jnp.sum(flat.ep_return * mask) / denom,
            episode_length=jnp.sum(flat.ep_length * mask) / denom,
            # per curriculum event (a command segment; the episode without resampling)
            r_lin=jnp.sum(flat.r_lin * seg) / seg_n, r_ang=jnp.sum(flat.r_ang * seg) / seg_n,
            timeouts=jnp.sum(trs.truncation), action_std=jnp.mean(jnp.exp(exploration_log_std(
                params["policy"]["log_std"], log_std_cap(ts.iteration + 1)))))
        new = ts.replace(
            params=params, opt_state=opt_state, adapt_opt_state=adapt_opt_state,
            normalizer=nstate, env_state=env_state, curriculum_state=cstate, rng=rng,
            iteration=ts.iteration + 1, env_steps=ts.env_steps + float(T * N),
            ep_return=ep_ret, ep_length=ep_len)
        return new, metrics

    def train(rng, hparams: Optional[HParams] = None):
        ts = init_fn(rng, hparams)

        def body(t, _):
            return iteration(t)

        return jax.lax.scan(body, ts, None, length=config.num_iterations)

    # ----------------------------------------------------------------------- jit + shard
    if mesh is None:
        init_c = jax.jit(init_fn)
        iter_j = jax.jit(iteration, donate_argnums=(0,) if config.donate else ())
    else:
        rep = NamedSharding(mesh, P())
        shard = NamedSharding(mesh, P("env"))
        ts_shape = jax.eval_shape(init_fn, jax.random.PRNGKey(0))

        def shardings(tree_shape):
            s = jax.tree.map(lambda _: rep, tree_shape)
            return s.replace(
                env_state=jax.tree.map(lambda _: shard, tree_shape.env_state),
                ep_return=shard, ep_length=shard)

        ts_sh = shardings(ts_shape)
        _, m_shape = jax.eval_shape(iteration, ts_shape)
        m_sh = jax.tree.map(lambda _: rep, m_shape)
        init_c = jax.jit(init_fn, out_shardings=ts_sh)
        iter_j = jax.jit(iteration, in_shardings=(ts_sh,), out_shardings=(ts_sh, m_sh),
                         donate_argnums=(0,) if config.donate else ())

    def init_j(rng, hparams: Optional[HParams] = None) -> TrainState:
        """The jitted init, always fed float32 hyperparameter arrays: ``init(rng)``,
        ``init(rng, HParams())`` and python-float fields share one compiled program."""
        return init_c(rng, (HParams() if hparams is None else hparams).as_arrays())

    def deploy_policy(ts: TrainState):
        """Student policy: obs dict (no ``privileged`` needed) -> deterministic action (mean)."""
        params, nstate = ts.params, ts.normalizer

        def policy(obs):
            obs = {k: obs[k] for k in used_keys if k != "privileged"}
            nobs = normalize(nstate, obs, config.norm_std_min, config.norm_clip)
            return nets.student_actor(params, nobs)

        return policy

    return Trainer(init=init_j, train_iteration=iter_j, train=train, init_fn=init_fn,
                   iteration=iteration, networks=nets, config=config, mesh=mesh,
                   deploy_policy=deploy_policy, used_keys=used_keys)
