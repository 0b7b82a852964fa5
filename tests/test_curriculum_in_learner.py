"""Each of the four curricula (hacl, grid, range, uniform) runs through the same interface inside
the learner's jitted iteration (on the fast toy env): commands of new episodes come from the
curriculum, and its carry is updated from the rollout's episode-end events."""
import jax
import numpy as np
import pytest

from mcarl.curriculum import KINDS, default_config, make_curriculum
from mcarl.envs.toy import ToyJoystickEnv
from mcarl.networks import NetworkConfig
from mcarl.ppo import PPOConfig, make_train

NET = NetworkConfig(actor_hidden=(32,), critic_hidden=(32,), morph_layers=(16, 8),
                    env_encoder_hidden=(16,), adapt_hidden=(16,))


@pytest.mark.parametrize("kind", KINDS)
def test_curriculum_inside_learner(kind):
    cfg = default_config(kind)
    cfg.n_bins = (6, 2, 6)  # small grid: cheap LSTM head for HACL
    cur = make_curriculum(cfg)
    env = ToyJoystickEnv(history_len=4, episode_length=10)
    trainer = make_train(PPOConfig(num_envs=16, rollout_length=12, num_epochs=1,
                                   num_minibatches=2, network=NET), env, cur)
    ts = trainer.init(jax.random.PRNGKey(1))
    c0 = ts.curriculum_state
    for _ in range(2):
        ts, m = trainer.train_iteration(ts)
    c1 = ts.curriculum_state
    # the curriculum saw the episode-end events (10-step episodes end within a 12-step rollout)
    assert float(m["episodes"]) > 0
    assert int(c1.step) == int(c0.step) + 2
    assert float(np.asarray(c1.visits).sum()) > float(np.asarray(c0.visits).sum())
    # the commands the envs now track were drawn by the curriculum: inside its current range
    cmd = np.asarray(ts.env_state.info["command"])
    rng = np.asarray(cur.command_range(c1))
    assert np.all(cmd >= rng[:, 0] - 1e-5) and np.all(cmd <= rng[:, 1] + 1e-5)
    assert np.isfinite(float(m["loss"]))
