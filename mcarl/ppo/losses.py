"""PPO pieces as small pure functions (paper Sec. "Training Objective", Table (a)).

* ``gae``: generalised advantage estimation (Schulman et al. 2016) over a [T, N] rollout::

      delta_t = r_t + gamma (1 - d_t) V_{t+1} - V_t
      A_t     = delta_t + gamma lambda (1 - d_t) A_{t+1},     R_t = A_t + V_t

  with V_T the bootstrap value of the state after the rollout. ``d_t`` is 1 where the episode
  ended in step t (termination OR time-out). Time-outs are handled before GAE by
  ``timeout_bootstrap`` (below), as in rsl_rl / legged_gym.
* ``timeout_bootstrap``: the env auto-resets inside ``step``, so the observation after a time-out
  is the *next* episode's first one and V(s_T) of the cut-off state is lost. rsl_rl
  (``PPO.process_env_step``) adds ``gamma * V(x_t) * timeout_t`` to the reward, i.e. it takes the
  value of the last observed state of the episode as the estimate of V(s_T). For a 20 s episode
  cut at a random phase of a periodic gait the two states are one control step apart, so the
  error is O(dt |dV/dt|); we take the same approach.
* ``surrogate_loss``: L_clip = mean(max(-A r, -A clip(r, 1-eps, 1+eps))), r = exp(logp - logp_old).
* ``value_loss``: the paper's clipped value loss, 0.5 mean(max((V - R)^2,
  (V_old + clip(V - V_old, -eps, eps) - R)^2)). (rsl_rl omits the 0.5; with value coef 1.0 the
  paper's form equals rsl_rl's with coef 0.5.)
* ``adaptation_loss``: mean squared error of the student latent l_t onto the stopped teacher
  latent e_t (walk-these-ways ``adaptation_module`` regression).
* ``adaptive_lr``: rsl_rl's adaptive-KL rule: kl > 2 kl* -> lr / 1.5; 0 < kl < kl* / 2 ->
  lr * 1.5; clamp to [1e-5, 1e-2].
"""
import jax
import jax.numpy as jnp


def timeout_bootstrap(rewards, values, truncation, gamma):
    """r_t + gamma V(x_t) where the episode was cut by a time-out (rsl_rl's approximation)."""
    return rewards + gamma * values * truncation


def gae(rewards, values, dones, last_value, gamma, lam):
    """Advantages and returns for [T, ...] arrays; ``last_value`` is V after the final step."""
    not_done = 1.0 - dones
    next_values = jnp.concatenate([values[1:], last_value[None]], axis=0)
    deltas = rewards + gamma * not_done * next_values - values

    def back(adv_next, x):
        delta, nd = x
        adv = delta + gamma * lam * nd * adv_next
        return adv, adv

    _, adv = jax.lax.scan(back, jnp.zeros_like(last_value), (deltas, not_done), reverse=True)
    return adv, adv + values


def surrogate_loss(logp, logp_old, advantages, clip_eps):
    ratio = jnp.exp(logp - logp_old)
    unclipped = -advantages * ratio
    clipped = -advantages * jnp.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps)
    return jnp.mean(jnp.maximum(unclipped, clipped))


def value_loss(values, values_old, returns, clip_eps):
    v_clipped = values_old + jnp.clip(values - values_old, -clip_eps, clip_eps)
    return 0.5 * jnp.mean(jnp.maximum((values - returns) ** 2, (v_clipped - returns) ** 2))


def adaptation_loss(student_latent, teacher_latent):
    return jnp.mean((student_latent - jax.lax.stop_gradient(teacher_latent)) ** 2)


def adaptive_lr(lr, kl, desired_kl, factor=1.5, lr_min=1e-5, lr_max=1e-2):
    """rsl_rl ``PPO.update`` adaptive schedule (the increase needs kl > 0, as there)."""
    lr = jnp.where(kl > 2.0 * desired_kl, jnp.maximum(lr_min, lr / factor), lr)
    lr = jnp.where((kl < desired_kl / 2.0) & (kl > 0.0), jnp.minimum(lr_max, lr * factor), lr)
    return lr
