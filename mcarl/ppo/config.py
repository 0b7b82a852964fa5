"""PPO configuration: static structure (``PPOConfig``) and traced float hyperparameters
(``HParams``, a pytree, so seeds and sweeps vmap over ``train(rng, hparams)``).

Defaults are the paper's Table (a) (value coef 1.0, clipped value loss, clip 0.2, entropy 0.01,
lr 1e-3 adaptive with desired KL 0.01, adaptation lr 1e-3, 5 epochs, 4 minibatches, gamma 0.99,
lambda 0.95, max grad norm 1.0, Adam). Not in the paper, taken from rsl_rl / legged_gym
(``LeggedRobotCfgPPO``): rollout length 24 (``num_steps_per_env``), the adaptive schedule's
factor 1.5 and bounds [1e-5, 1e-2], advantage normalisation over the whole batch.
"""
import dataclasses
import math

import flax.struct
import jax
import jax.numpy as jnp

from mcarl.networks import NetworkConfig

# "adaptive": rsl_rl / the paper, the KL rule after every minibatch; "adaptive_iteration": the
# same rule (x or / lr_factor outside [desired_kl / 2, 2 desired_kl]) once per iteration on the
# iteration's mean KL; "fixed": learning_rate throughout.
LR_SCHEDULES = ("adaptive", "adaptive_iteration", "fixed")


@flax.struct.dataclass
class HParams:
    """Float hyperparameters carried (traced) in the TrainState."""

    learning_rate: jax.Array = 1e-3  # initial lr of the adaptive schedule
    adapt_learning_rate: jax.Array = 1e-3
    entropy_coef: jax.Array = 0.01
    value_coef: jax.Array = 1.0
    clip_eps: jax.Array = 0.2
    value_clip_eps: jax.Array = 0.2
    desired_kl: jax.Array = 0.01
    gamma: jax.Array = 0.99
    gae_lambda: jax.Array = 0.95
    # Regularised online adaptation (Fu et al. 2022, "Deep Whole-Body Control", ROA): weight of
    # MSE(e_t, stop_grad(l_t)) in the PPO loss, pulling the teacher latent towards what the
    # adaptation module can infer from the history, so the deployed student path acts like the
    # teacher. 0 = the paper's plain teacher-student (walk-these-ways) training.
    latent_reg_coef: jax.Array = 0.0

    def as_arrays(self) -> "HParams":
        """float32 arrays (never weak-typed python floats: those would recompile)."""
        return jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), self)

    def broadcast(self, n: int) -> "HParams":
        """Every field as a [n] float32 array (scalars repeated): the batch for
        ``jax.vmap(trainer.train)(keys, hparams)``; e.g.
        ``HParams(learning_rate=jnp.array([1e-3, 3e-4])).broadcast(2)``."""
        def one(x):
            x = jnp.asarray(x, jnp.float32)
            if x.ndim == 0:
                return jnp.full((n,), x)
            if x.shape != (n,):
                raise ValueError(f"HParams.broadcast({n}): a field has shape {x.shape}, "
                                 f"allowed: () or ({n},)")
            return x
        return jax.tree.map(one, self)


def _pos_int(name, v):
    if not (isinstance(v, int) and not isinstance(v, bool) and v >= 1):
        raise ValueError(f"PPOConfig.{name}={v!r}: must be an int >= 1")


def _real(name, v, domain, ok):
    """A finite int/float with ``ok(v)``; NaN fails every comparison, so it is checked first."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or \
            not ok(v):
        raise ValueError(f"PPOConfig.{name}={v!r}: must be a finite number in {domain}")


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    num_envs: int = 4096  # paper: 4000; a power of two shards evenly over devices
    rollout_length: int = 24  # T, rsl_rl num_steps_per_env
    num_epochs: int = 5
    num_minibatches: int = 4
    num_iterations: int = 1  # iterations scanned by ``train``
    max_grad_norm: float = 1.0
    lr_schedule: str = "adaptive"
    lr_factor: float = 1.5
    lr_min: float = 1e-5
    lr_max: float = 1e-2
    normalize_obs: bool = True
    normalize_advantages: bool = True
    norm_std_min: float = 1e-2
    norm_clip: float = 10.0
    num_devices: int = 1  # data parallel over the env batch axis (jax.sharding.Mesh)
    donate: bool = False  # donate the TrainState buffers to train_iteration (saves memory)
    # Fraction of envs (the first round(frac * num_envs)) whose actor reads the adaptation
    # module's latent l_t instead of the teacher's e_t, in the rollout and in the PPO loss
    # (ROA's mixed rollouts): PPO then also trains the actor on the deployed input.
    student_rollout_frac: float = 0.0
    # Cap on the exploration std, (start, end) linear over num_iterations; () = none (the
    # paper / rsl_rl: a free learned std). With a cap the std is cap * sigmoid(raw) (below the
    # cap, the entropy bonus acting on it), started at 0.95 cap (ppo/train.py).
    max_std: tuple = ()
    # Weight of the left-right mirror loss (0 = off; envs/symmetry.py, ppo/train.py module
    # docstring step 3): the mean over the minibatch and the 12 joints of (pi(M_s s) -
    # sg(M_a pi(s)))^2, rsl_rl's symmetry extension's mirror_loss_coeff (an MSE). Needs an env
    # with mirror_obs / mirror_action; keeps a second normalised copy of the rollout's
    # observations (the history included) for the update.
    mirror_coef: float = 0.0
    network: NetworkConfig = dataclasses.field(default_factory=NetworkConfig)

    def validate(self) -> "PPOConfig":
        for name in ("num_envs", "rollout_length", "num_epochs", "num_minibatches",
                     "num_iterations", "num_devices"):
            _pos_int(name, getattr(self, name))
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(
                f"PPOConfig.lr_schedule={self.lr_schedule!r}: allowed values are {LR_SCHEDULES}")
        if self.rollout_length % self.num_minibatches:
            raise ValueError(
                f"PPOConfig.rollout_length={self.rollout_length} must be divisible by "
                f"PPOConfig.num_minibatches={self.num_minibatches} (each minibatch takes "
                f"rollout_length / num_minibatches random steps of every env)")
        if self.num_envs % self.num_devices:
            raise ValueError(
                f"PPOConfig.num_envs={self.num_envs} must be divisible by "
                f"PPOConfig.num_devices={self.num_devices}")
        if self.num_devices > jax.device_count():
            raise ValueError(
                f"PPOConfig.num_devices={self.num_devices}: only {jax.device_count()} devices "
                f"available ({jax.devices()})")
        if not 0.0 <= self.student_rollout_frac <= 1.0:
            raise ValueError(f"PPOConfig.student_rollout_frac={self.student_rollout_frac!r}: "
                             "must be in [0, 1]")
        if self.student_rollout_frac > 0 and round(self.student_rollout_frac * self.num_envs) < 1:
            # the first round(frac * num_envs) envs act on l_t: 0 of them = silently no ROA
            raise ValueError(
                f"PPOConfig.student_rollout_frac={self.student_rollout_frac!r}: rounds to 0 of "
                f"PPOConfig.num_envs={self.num_envs} envs; use 0 or at least 1 / num_envs")
        if self.student_rollout_frac > 0 and not self.network.use_privileged:
            raise ValueError("PPOConfig.student_rollout_frac > 0 needs "
                             "network.use_privileged=True (there is no student latent)")
        if self.max_std and not (len(self.max_std) == 2 and all(
                isinstance(v, (int, float)) and math.isfinite(v) and v > 0
                for v in self.max_std)):
            raise ValueError(f"PPOConfig.max_std={self.max_std!r}: need () or (start, end) "
                             "with both finite and > 0")
        if not self.max_grad_norm > 0:  # +inf allowed: no clipping
            raise ValueError(f"PPOConfig.max_grad_norm={self.max_grad_norm!r}: must be > 0")
        # Adaptive schedule: lr / factor above 2 desired_kl, lr * factor below desired_kl / 2,
        # clipped to [lr_min, lr_max]; a factor < 1 would invert the rule.
        _real("lr_factor", self.lr_factor, "[1, inf)", lambda v: v >= 1)
        _real("lr_min", self.lr_min, "(0, inf)", lambda v: v > 0)
        _real("lr_max", self.lr_max, f"[lr_min={self.lr_min}, inf)", lambda v: v >= self.lr_min)
        _real("norm_std_min", self.norm_std_min, "(0, inf)", lambda v: v > 0)
        _real("norm_clip", self.norm_clip, "(0, inf)", lambda v: v > 0)
        _real("mirror_coef", self.mirror_coef, "[0, inf)", lambda v: v >= 0)
        for name in ("normalize_obs", "normalize_advantages", "donate"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"PPOConfig.{name}={getattr(self, name)!r}: must be a bool")
        self.network.validate()
        return self
