"""McARL policy architecture (paper Sec. "Policy Architecture", Table "Actor-Critic Network" and
"Morphology Encoder"), in flax.linen with params as plain pytrees.

Math
----
* Morphology encoder (paper eq. morph-enc):  z_m = ELU(W2 ELU(W1 m + b1) + b2),  W1: 128 x d_m,
  W2: 64 x 128.  The encoder input m depends on the input set (paper Table 3, P0-P5):

  ================== ================================ =========
  input_set          encoder input                    d_m
  ================== ================================ =========
  "state"            (no encoder, no z_m)             -
  "state+id"         robot_id vector (P1)             len(id)
  "state+morph"      morph (P2, P3)                   14
  "state+morph+ctrl" [morph, ctrl] (P4)               22
  "state+ctrl"       ctrl (P5)                        8
  ================== ================================ =========

* Teacher env-factor encoder (paper eq. teacher):  e_t = f_e(o_priv), 32 -> [256, 128] -> 18
  (o_priv: the env factors and the base velocity, envs/observations.py).
* Student adaptation module (paper eq. student):  l_t = g_alpha(h_t), h_t the flattened
  observation history (H x state_dim, H = 30 by default) -> [256, 32] -> 18.
  The paper writes both as sigma(W x) without naming sigma; we read them as in walk-these-ways
  (Margolis et al., ``actor_critic.py``): ELU hidden layers and a *linear* output layer, so the
  student can regress an unbounded teacher latent.
* Actor / critic: MLP [512, 256, 128], ELU, on x_t = [o_t, e_t (teacher) or l_t (student), z_m]
  (plus the gait clock, obs['clock'], right after o_t when the env provides one).
  The policy is N(mu_t, diag(sigma^2)) with a state-independent learned log-std vector
  (rsl_rl ``ActorCritic``, init std 1.0 = ``init_noise_std``).
* The morphology encoder and the env-factor encoder are shared by actor and critic (as the
  env-factor encoder is in walk-these-ways) and trained by the PPO loss; the adaptation module
  has its own params and optimiser and is trained only by regression onto the stopped e_t.

Inputs to every function here are *normalised* obs dicts (see ``normalizer.py``) with any number
of leading batch axes.
"""
import dataclasses
import math
from typing import Any, Callable, Dict, Mapping, Optional, Sequence, Tuple

import flax.linen as nn
import jax
import jax.numpy as jnp

INPUT_SETS = ("state", "state+id", "state+morph", "state+morph+ctrl", "state+ctrl")
_ENCODER_PARTS = {
    "state": (),
    "state+id": ("robot_id",),
    "state+morph": ("morph",),
    "state+morph+ctrl": ("morph", "ctrl"),
    "state+ctrl": ("ctrl",),
}
_ACTIVATIONS = {"elu": nn.elu, "relu": nn.relu, "tanh": nn.tanh, "silu": nn.silu}


def _check_sizes(name: str, sizes: Any) -> None:
    if not (isinstance(sizes, (tuple, list)) and all(isinstance(s, int) and s > 0 for s in sizes)):
        raise ValueError(f"NetworkConfig.{name}={sizes!r}: must be a tuple of positive ints")


@dataclasses.dataclass(frozen=True)
class NetworkConfig:
    """Static network configuration; defaults are the paper's (Table "Actor-Critic Network")."""

    input_set: str = "state+morph"
    actor_hidden: Tuple[int, ...] = (512, 256, 128)
    critic_hidden: Tuple[int, ...] = (512, 256, 128)
    morph_layers: Tuple[int, ...] = (128, 64)  # last entry = z_m size (64)
    env_encoder_hidden: Tuple[int, ...] = (256, 128)
    adapt_hidden: Tuple[int, ...] = (256, 32)
    latent_dim: int = 18  # e_t / l_t size
    use_privileged: bool = True  # x_t contains e_t / l_t (teacher / student)
    activation: str = "elu"
    init_log_std: float = 0.0  # std 1.0 (rsl_rl init_noise_std)
    actor_out_scale: float = 0.01  # variance scale of the actor's last layer (small initial means)
    normalize_keys: Tuple[str, ...] = ("state", "privileged", "history", "morph", "ctrl")
    # Does the value loss back-propagate into the env-factor encoder (e_t) and the morph encoder
    # (z_m)? True = walk-these-ways (its ActorCritic.evaluate feeds the critic the encoder's
    # output without detaching it, so the encoder is trained by the policy and the value loss);
    # rsl_rl has no encoder. False = the critic reads stop_gradient(e_t, z_m) and the encoders
    # are trained by the policy loss only (the CPU scales, see mcarl/config.py:_cpu_ppo).
    critic_encoder_grad: bool = True

    def validate(self) -> "NetworkConfig":
        if self.input_set not in INPUT_SETS:
            raise ValueError(
                f"NetworkConfig.input_set={self.input_set!r}: allowed values are {INPUT_SETS}"
            )
        if self.activation not in _ACTIVATIONS:
            raise ValueError(
                f"NetworkConfig.activation={self.activation!r}: allowed values are "
                f"{tuple(_ACTIVATIONS)}"
            )
        for name in ("actor_hidden", "critic_hidden", "morph_layers", "env_encoder_hidden",
                     "adapt_hidden"):
            _check_sizes(name, getattr(self, name))
        if not (isinstance(self.latent_dim, int) and self.latent_dim > 0):
            raise ValueError(f"NetworkConfig.latent_dim={self.latent_dim!r}: must be a positive int")
        return self

    @property
    def encoder_parts(self) -> Tuple[str, ...]:
        return _ENCODER_PARTS[self.input_set]


class MLP(nn.Module):
    """Dense layers with ``activation`` between them (and after the last if activate_final)."""

    features: Sequence[int]
    activation: Callable = nn.elu
    activate_final: bool = False
    final_scale: Optional[float] = None  # variance scale of the last layer's kernel init

    @nn.compact
    def __call__(self, x):
        for i, f in enumerate(self.features):
            last = i == len(self.features) - 1
            init = (nn.initializers.variance_scaling(self.final_scale, "fan_in", "truncated_normal")
                    if (last and self.final_scale is not None) else nn.initializers.lecun_normal())
            x = nn.Dense(f, kernel_init=init)(x)
            if not last or self.activate_final:
                x = self.activation(x)
        return x


class MorphEncoder(nn.Module):
    """z_m = ELU(W2 ELU(W1 m + b1) + b2) (both layers activated, paper eq. morph-enc)."""

    layers: Sequence[int] = (128, 64)
    activation: Callable = nn.elu

    @nn.compact
    def __call__(self, m):
        return MLP(self.layers, self.activation, activate_final=True)(m)


class EnvFactorEncoder(nn.Module):
    """Teacher: privileged input (32: env factors + base velocity) -> [256, 128] -> latent e_t
    (18), linear output."""

    hidden: Sequence[int] = (256, 128)
    latent_dim: int = 18
    activation: Callable = nn.elu

    @nn.compact
    def __call__(self, priv):
        return MLP(tuple(self.hidden) + (self.latent_dim,), self.activation)(priv)


class AdaptationModule(nn.Module):
    """Student: flattened history h_t -> [256, 32] -> latent l_t (18), linear output."""

    hidden: Sequence[int] = (256, 32)
    latent_dim: int = 18
    activation: Callable = nn.elu

    @nn.compact
    def __call__(self, hist_flat):
        return MLP(tuple(self.hidden) + (self.latent_dim,), self.activation)(hist_flat)


# ---------------------------------------------------------------------------------------------
# Diagonal Gaussian helpers (state-independent log-std broadcast over the batch).
# ---------------------------------------------------------------------------------------------
_LOG_2PI = math.log(2.0 * math.pi)


def diag_gaussian_log_prob(mu, log_std, a):
    """log N(a; mu, diag(exp(2 log_std))), summed over the last axis."""
    z = (a - mu) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z**2 - log_std - 0.5 * _LOG_2PI, axis=-1)


def diag_gaussian_entropy(log_std, batch_shape=()):
    """H = sum_i (0.5 + 0.5 log(2 pi) + log sigma_i), broadcast to ``batch_shape``."""
    h = jnp.sum(0.5 + 0.5 * _LOG_2PI + log_std, axis=-1)
    return jnp.broadcast_to(h, batch_shape)


def diag_gaussian_kl(mu_old, log_std_old, mu, log_std):
    """KL(old || new) summed over the last axis (the form rsl_rl's adaptive schedule uses)."""
    var_old = jnp.exp(2.0 * log_std_old)
    var = jnp.exp(2.0 * log_std)
    return jnp.sum(log_std - log_std_old + (var_old + (mu_old - mu) ** 2) / (2.0 * var) - 0.5,
                   axis=-1)


# ---------------------------------------------------------------------------------------------
# The assembled actor-critic.
# ---------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class ActorCriticNetworks:
    """Pure functions over ``params = {"policy": {...}, "adapt": {...}}`` (see make_networks)."""

    config: NetworkConfig
    action_size: int
    init: Callable[[jax.Array], Dict[str, Any]]
    morph_latent: Callable  # (policy_params, nobs) -> z_m or None
    teacher_latent: Callable  # (policy_params, nobs) -> e_t or None
    student_latent: Callable  # (adapt_params, nobs) -> l_t
    actor: Callable  # (params, nobs) -> (mu, log_std), teacher path
    critic: Callable  # (params, nobs) -> V, teacher path
    actor_critic: Callable  # (params, nobs, student_mask=None) -> (mu, log_std, V)
    actor_critic_latents: Callable  # ... -> (mu, log_std, V, e_t, stop_grad(l_t))
    actor_mean: Callable  # (params, nobs, student_mask=None, lat_s=None) -> mu
    student_actor: Callable  # (params, nobs) -> mu, student path (no privileged obs)
    flatten_history: Callable


def make_networks(
    config: NetworkConfig, obs_example: Mapping[str, jax.Array], action_size: int
) -> ActorCriticNetworks:
    """Build the networks for a single-env observation example (a dict of unbatched arrays)."""
    config.validate()
    need = ("state",) + config.encoder_parts
    if config.use_privileged:
        need = need + ("privileged", "history")
    missing = [k for k in need if k not in obs_example]
    if missing:
        raise ValueError(
            f"NetworkConfig(input_set={config.input_set!r}, use_privileged="
            f"{config.use_privileged}) needs observation parts {missing}; the env provides "
            f"{sorted(obs_example)}"
        )
    act = _ACTIVATIONS[config.activation]
    # an env with a gait clock (obs['clock']) feeds it to actor and critic beside o_t
    use_clock = "clock" in obs_example
    state_ndim = jnp.ndim(obs_example["state"])
    hist_ndim = jnp.ndim(obs_example["history"]) if "history" in obs_example else 1

    morph_enc = MorphEncoder(config.morph_layers, act)
    env_enc = EnvFactorEncoder(config.env_encoder_hidden, config.latent_dim, act)
    adapt = AdaptationModule(config.adapt_hidden, config.latent_dim, act)
    actor_mlp = MLP(tuple(config.actor_hidden) + (action_size,), act,
                    final_scale=config.actor_out_scale)
    critic_mlp = MLP(tuple(config.critic_hidden) + (1,), act)

    def flatten_history(h):
        return h.reshape(h.shape[: h.ndim - hist_ndim] + (-1,))

    def flat_state(x):
        return x.reshape(x.shape[: x.ndim - state_ndim] + (-1,))

    def encoder_input(nobs):
        parts = [nobs[k].reshape(nobs[k].shape[: nobs[k].ndim - jnp.ndim(obs_example[k])] + (-1,))
                 for k in config.encoder_parts]
        return jnp.concatenate(parts, axis=-1)

    def morph_latent(pp, nobs):
        if not config.encoder_parts:
            return None
        return morph_enc.apply(pp["morph_enc"], encoder_input(nobs))

    def teacher_latent(pp, nobs):
        if not config.use_privileged:
            return None
        return env_enc.apply(pp["env_enc"], nobs["privileged"])

    def student_latent(ap, nobs):
        return adapt.apply(ap["adapt"], flatten_history(nobs["history"]))

    # the critic's copy of the encoder outputs is detached unless config.critic_encoder_grad
    critic_detach = not config.critic_encoder_grad

    def features(pp, nobs, latent, detach=False):
        """x_t = [o_t, e_t or l_t, z_m]. ``detach``: the encoder outputs under stop_gradient
        (the critic's copy when ``critic_encoder_grad`` is False)."""
        return _concat(nobs, latent, morph_latent(pp, nobs), detach)

    def _concat(nobs, latent, z, detach=False):
        sg = jax.lax.stop_gradient if detach else (lambda v: v)
        parts = [flat_state(nobs["state"])]
        if use_clock:
            parts.append(nobs["clock"])
        if latent is not None:
            parts.append(sg(latent))
        if z is not None:
            parts.append(sg(z))
        return jnp.concatenate(parts, axis=-1)

    def actor(params, nobs):
        pp = params["policy"]
        x = features(pp, nobs, teacher_latent(pp, nobs))
        return actor_mlp.apply(pp["actor"], x), pp["log_std"]

    def critic(params, nobs):
        pp = params["policy"]
        x = features(pp, nobs, teacher_latent(pp, nobs), detach=critic_detach)
        return critic_mlp.apply(pp["critic"], x)[..., 0]

    def _actor_latents(params, nobs, student_mask, lat_s):
        """(the actor's latent, e_t, sg(l_t)): e_t, or l_t where ``student_mask`` is set (all
        None without privileged inputs); ``lat_s``: l_t if the caller has it."""
        e = teacher_latent(params["policy"], nobs)
        if e is None:
            return None, None, None
        lat_s = jax.lax.stop_gradient(
            student_latent(params["adapt"], nobs) if lat_s is None else lat_s)
        lat = e if student_mask is None else jnp.where(student_mask[..., None], lat_s, e)
        return lat, e, lat_s

    def actor_critic_latents(params, nobs, student_mask=None, lat_s=None):
        """(mu, log_std, V, e_t, sg(l_t)) with every encoder evaluated once (the latents are
        None without privileged inputs). ``student_mask`` (bool, broadcastable to the batch
        axes): where set, the *actor* reads the adaptation module's latent l_t (stop-gradient)
        in place of e_t, so PPO also trains the actor on the latent it is deployed with; the
        critic always reads the privileged e_t. ``lat_s``: l_t when the caller has already
        computed it (the learner shares one forward pass of the adaptation module between the
        PPO loss and the adaptation step); else it is computed here."""
        pp = params["policy"]
        lat, e, lat_s = _actor_latents(params, nobs, student_mask, lat_s)
        z = morph_latent(pp, nobs)
        x = _concat(nobs, lat, z)
        xc = _concat(nobs, e, z, detach=critic_detach)
        return (actor_mlp.apply(pp["actor"], x), pp["log_std"],
                critic_mlp.apply(pp["critic"], xc)[..., 0], e, lat_s)

    def actor_mean(params, nobs, student_mask=None, lat_s=None):
        """The actor's mean alone, on the latents ``actor_critic_latents`` would give it
        (the learner's mirror loss evaluates it on the mirrored observations)."""
        pp = params["policy"]
        lat = _actor_latents(params, nobs, student_mask, lat_s)[0]
        return actor_mlp.apply(pp["actor"], _concat(nobs, lat, morph_latent(pp, nobs)))

    def actor_critic(params, nobs, student_mask=None):
        """(mu, log_std, V); see ``actor_critic_latents``."""
        return actor_critic_latents(params, nobs, student_mask)[:3]

    def student_actor(params, nobs):
        pp = params["policy"]
        lat = student_latent(params["adapt"], nobs) if config.use_privileged else None
        return actor_mlp.apply(pp["actor"], features(pp, nobs, lat))

    def init(key):
        k = jax.random.split(key, 5)
        ex = {kk: jnp.asarray(v, jnp.float32) for kk, v in obs_example.items()}
        pp = {}
        if config.encoder_parts:
            pp["morph_enc"] = morph_enc.init(k[0], encoder_input(ex))
        if config.use_privileged:
            pp["env_enc"] = env_enc.init(k[1], ex["privileged"])
        lat = jnp.zeros((config.latent_dim,)) if config.use_privileged else None
        x = features(pp, ex, lat)
        pp["actor"] = actor_mlp.init(k[2], x)
        pp["critic"] = critic_mlp.init(k[3], x)
        pp["log_std"] = jnp.full((action_size,), config.init_log_std, jnp.float32)
        ap = {}
        if config.use_privileged:
            ap["adapt"] = adapt.init(k[4], flatten_history(ex["history"]))
        return {"policy": pp, "adapt": ap}

    return ActorCriticNetworks(
        config=config, action_size=action_size, init=init, morph_latent=morph_latent,
        teacher_latent=teacher_latent, student_latent=student_latent, actor=actor,
        critic=critic, actor_critic=actor_critic,
        actor_critic_latents=actor_critic_latents, actor_mean=actor_mean,
        student_actor=student_actor, flatten_history=flatten_history,
    )
