"""PPO for McARL: rollout scan, GAE, losses, adaptive KL, TrainState, make_train, sharding.

    from mcarl.ppo import PPOConfig, HParams, make_train
    trainer = make_train(PPOConfig(num_envs=4096), env, curriculum=None)
    ts = trainer.init(jax.random.PRNGKey(0))
    ts, metrics = trainer.train_iteration(ts)          # one jitted iteration
    final, history = jax.jit(trainer.train)(key)       # lax.scan over config.num_iterations
    finals, hist = jax.jit(jax.vmap(trainer.train))(keys, hparams_batch)   # seeds / sweeps
    act = trainer.deploy_policy(ts)(obs)               # student policy, no privileged obs
"""
from mcarl.ppo import losses  # noqa: F401
from mcarl.ppo.config import LR_SCHEDULES, HParams, PPOConfig  # noqa: F401
from mcarl.ppo.train import (  # noqa: F401
    Events, Trainer, TrainState, Transition, batched_step, make_train)
