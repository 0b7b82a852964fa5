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


def _trainer(kind, env_cls=ToyJoystickEnv):
    """(trainer, curriculum) of a ``kind`` curriculum on the toy env (10-step episodes)."""
    cfg = default_config(kind)
    cfg.n_bins = (6, 2, 6)  # small grid: cheap LSTM head for HACL
    cur = make_curriculum(cfg)
    env = env_cls(history_len=4, episode_length=10)
    return make_train(PPOConfig(num_envs=16, rollout_length=12, num_epochs=1,
                                num_minibatches=2, network=NET), env, cur), cur


@pytest.mark.parametrize("kind", KINDS)
def test_curriculum_inside_learner(kind):
    trainer, cur = _trainer(kind)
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


class _StandStillToyEnv(ToyJoystickEnv):
    """Every episode is a stand-still one (command 0, bin id -1, as the joystick env's
    ``command.zero_prob`` episodes), and the curriculum's set_commands leaves them so."""

    def _sample_command(self, key):
        return jax.numpy.zeros(3), jax.numpy.int32(-1)

    def set_commands(self, state, commands, bin_ids, mask):
        return super().set_commands(state, commands, bin_ids,
                                    mask & (state.info["bin_id"] >= 0))


def test_stand_still_episodes_are_no_curriculum_events():
    """Episodes with a negative bin id end (many of them) without reaching the curriculum:
    its visit counts stay as they were, and no bin -1 is read as the last bin (HACL, the
    default; without the learner's mask grid fails the same way)."""
    trainer, _ = _trainer("hacl", _StandStillToyEnv)
    ts = trainer.init(jax.random.PRNGKey(1))
    c0 = ts.curriculum_state
    ts, m = trainer.train_iteration(ts)
    assert float(m["episodes"]) > 0
    assert np.all(np.asarray(ts.env_state.info["bin_id"]) == -1)
    np.testing.assert_array_equal(np.asarray(ts.curriculum_state.visits), np.asarray(c0.visits))
