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


class _ResamplingToyEnv(ToyJoystickEnv):
    """The toy env with a command segment ending at step 5 of its 10-step episodes, as the
    joystick env's ``command.resample_s``: ``info['resample']`` set, its own sampler's new
    command in force (the learner's curriculum is to replace it), the segment's r_lin given."""

    def reset(self, rng):
        s = super().reset(rng)
        return s.replace(info=dict(s.info, resample=jax.numpy.zeros(())))

    def step(self, state, action):
        jnp = jax.numpy
        nxt = super().step(state, action)
        boundary = (nxt.info["step"] == 5) & (nxt.done == 0)
        cmd, bin_id = self._sample_command(jax.random.fold_in(state.info["rng"], 5))
        info = dict(nxt.info, resample=boundary.astype(jnp.float32),
                    command=jnp.where(boundary, cmd, nxt.info["command"]),
                    bin_id=jnp.where(boundary, bin_id, nxt.info["bin_id"]),
                    sum_lin=jnp.where(boundary, 0.0, nxt.info["sum_lin"]))
        r_lin = jnp.where(boundary, nxt.info["sum_lin"] / 5.0, nxt.metrics["r_lin"])
        obs = dict(nxt.obs, state=nxt.obs["state"].at[3:6].set(info["command"]))
        return nxt.replace(info=info, obs=obs, metrics=dict(nxt.metrics, r_lin=r_lin))


class _RecordingCurriculum:
    """A fixed command (bin 7) for every env it is asked for; records the events it is given."""

    CMD = (0.7, 0.1, -0.2)

    def init(self, key):
        jnp = jax.numpy
        return dict(events=jnp.zeros(()), bin_sum=jnp.zeros(()), r_lin_sum=jnp.zeros(()))

    def sample(self, cstate, key, n):
        jnp = jax.numpy
        return jnp.tile(jnp.asarray(self.CMD), (n, 1)), jnp.full((n,), 7, jnp.int32)

    def update(self, cstate, bin_ids, r_lin, r_ang, mask):
        m = mask.astype(jax.numpy.float32)
        return dict(events=cstate["events"] + m.sum(), bin_sum=cstate["bin_sum"] + (m * bin_ids).sum(),
                    r_lin_sum=cstate["r_lin_sum"] + (m * r_lin).sum())


def test_mid_episode_command_segments_are_curriculum_events():
    """An env that resamples its command mid-episode (info['resample']): the learner gives
    every new segment the curriculum's command (not the env's own draw) and hands the
    curriculum one event per segment (bin = the segment's, the curriculum's 7), not per
    episode; the logged r_lin is the mean over those events."""
    cur = _RecordingCurriculum()
    env = _ResamplingToyEnv(history_len=4, episode_length=10)
    trainer = make_train(PPOConfig(num_envs=16, rollout_length=12, num_epochs=1,
                                   num_minibatches=2, network=NET), env, cur)
    ts = trainer.init(jax.random.PRNGKey(1))
    ts, m = trainer.train_iteration(ts)
    c = ts.curriculum_state
    n = float(c["events"])
    assert float(m["segments"]) == n and float(m["episodes"]) > 0
    # every env passed step 5 of an episode at least once in the 12 steps
    assert n >= float(m["episodes"]) + 16
    assert float(c["bin_sum"]) == 7.0 * n  # the segments' bin: the curriculum's, never the env's
    np.testing.assert_allclose(float(m["r_lin"]), float(c["r_lin_sum"]) / n, rtol=1e-5)
    # the commands in force are the curriculum's, though the env drew its own at step 5
    np.testing.assert_allclose(np.asarray(ts.env_state.info["command"]),
                               np.tile(cur.CMD, (16, 1)), atol=1e-6)
    np.testing.assert_allclose(np.asarray(ts.env_state.obs["state"])[:, 3:6],
                               np.tile(cur.CMD, (16, 1)), atol=1e-6)
    # without resampling: one event per episode
    trainer, _ = _trainer("hacl")
    ts, m = trainer.train_iteration(trainer.init(jax.random.PRNGKey(1)))
    assert float(m["segments"]) == float(m["episodes"]) > 0
