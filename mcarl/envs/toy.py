"""A tiny pure-JAX "planar quadruped" with the SAME interface as the MJX joystick env.

It exists so the learner (mcarl.ppo) can be tested and demoed in seconds: a real control problem
whose dynamics depend on the morphology, control and env-factor vectors, with a velocity command
to track, per-episode resampling and auto-reset inside ``step``. It is not a physics model.

Dynamics (body-frame velocity v = (v_x, v_y, w_z), dt = 0.05 s, explicit Euler)::

    a        in R^12, legs FR, FL, RR, RL x (hip, thigh, calf)   (architecture.md order)
    g_j      = (1 + 0.4 m_len_j) (1 + 0.3 c_scale) s_lj          joint gains from the morphology
                                                                  lengths, the action-scale entry
                                                                  of ctrl and the privileged motor
                                                                  strength s_lj in [0.7, 1.3]
    F_x      = sum_l g_thigh,l a_l,thigh                          thighs push forward
    F_y      = sum_l g_hip,l   a_l,hip                            hips push sideways
    M_z      = sum_l side_l g_calf,l a_l,calf, side = -1 right / +1 left legs
    mass     = 1 + 0.4 m_base_mass + payload
    v'       = v + dt ((F_x, F_y, M_z) / mass - (2 + friction) v)

Reward per step (tracking terms in [0, 1] like the paper's r_lin / r_ang, scales ours)::

    r_lin = exp(-|v_xy - c_xy|^2 / 0.25),  r_ang = exp(-(w_z - c_wz)^2 / 0.25)
    r     = r_lin + 0.5 r_ang - 0.01 |a|^2

Episode: 50 steps (2.5 s) then a time-out (``info['truncation'] = 1``); termination if any
|v_i| > 4. At every episode start a robot index (one of 4 "robots"), a morphology vector (the
robot's base vector + uniform noise, all normalised to [-1, 1]), a control vector, the env
factors and a command (uniform in [-1, 1]^3; ``bin_id`` = its cell in a 4 x 4 x 4 grid) are
drawn. Observation parts: ``state`` (18: v, command, last action), ``privileged`` (18: friction,
restitution, payload, COM (3), motor strength (12), normalised), ``history`` (H x 18, most recent
last, zeros before the episode start), ``morph`` (14), ``ctrl`` (8), ``robot_id`` (one-hot 4).

Random-policy baseline (std-1 Gaussian actions): mean reward ~0.3 per step (the commanded speed
is never reached); perfect tracking would give ~1.5 minus the action cost. See
tests/test_ppo_train.py for the learning run.

``UniformCurriculum`` below is the smallest object with the curriculum interface of
docs/architecture.md (init / sample / update over a pytree carry); it keeps per-bin event counts
and tracking-reward sums so a test can check what the learner fed it.
"""
from typing import Dict

import flax.struct
import jax
import jax.numpy as jnp
from brax.envs.base import Env, State

NUM_ROBOTS = 4
STATE_DIM = 18
CMD_BINS = 4  # per command axis
_SIDE = jnp.array([-1.0, 1.0, -1.0, 1.0])  # FR, FL, RR, RL


def _robot_bases():
    # Four fixed "robots": deterministic base morphology vectors in [-0.7, 0.7].
    return 0.7 * jax.random.uniform(jax.random.PRNGKey(1234), (NUM_ROBOTS, 14), minval=-1.0,
                                    maxval=1.0)


class ToyJoystickEnv(Env):
    """Single-env brax ``Env``; vmap ``reset``/``step``/``set_commands`` for a batch."""

    def __init__(self, history_len: int = 30, episode_length: int = 50, dt: float = 0.05):
        if not (isinstance(history_len, int) and history_len >= 1):
            raise ValueError(f"history_len={history_len!r}: must be an int >= 1")
        if not (isinstance(episode_length, int) and episode_length >= 1):
            raise ValueError(f"episode_length={episode_length!r}: must be an int >= 1")
        self.history_len = history_len
        self.episode_length = episode_length
        self.dt = dt

    # -- brax Env properties ------------------------------------------------------------------
    @property
    def observation_size(self) -> Dict[str, tuple]:
        return {"state": (STATE_DIM,), "privileged": (18,),
                "history": (self.history_len, STATE_DIM), "morph": (14,), "ctrl": (8,),
                "robot_id": (NUM_ROBOTS,)}

    @property
    def action_size(self) -> int:
        return 12

    @property
    def backend(self) -> str:
        return "toy"

    # -- episode start ------------------------------------------------------------------------
    def _sample_command(self, key):
        cmd = jax.random.uniform(key, (3,), minval=-1.0, maxval=1.0)
        return cmd, self.command_bin(cmd)

    @staticmethod
    def command_bin(cmd):
        idx = jnp.clip(jnp.floor((cmd + 1.0) / 2.0 * CMD_BINS), 0, CMD_BINS - 1).astype(jnp.int32)
        return (idx[0] * CMD_BINS + idx[1]) * CMD_BINS + idx[2]

    def _episode(self, key):
        k = jax.random.split(key, 5)
        robot = jax.random.randint(k[0], (), 0, NUM_ROBOTS)
        morph = jnp.clip(_robot_bases()[robot]
                         + jax.random.uniform(k[1], (14,), minval=-0.3, maxval=0.3), -1.0, 1.0)
        ctrl = jax.random.uniform(k[2], (8,), minval=-1.0, maxval=1.0)
        priv = jax.random.uniform(k[3], (18,), minval=-1.0, maxval=1.0)
        cmd, bin_id = self._sample_command(k[4])
        return dict(robot_id=jax.nn.one_hot(robot, NUM_ROBOTS), morph=morph, ctrl=ctrl,
                    privileged=priv, command=cmd, bin_id=bin_id)

    def _obs(self, ep, vel, last_action, history):
        state = jnp.concatenate([vel, ep["command"], last_action])
        return {"state": state, "privileged": ep["privileged"], "history": history,
                "morph": ep["morph"], "ctrl": ep["ctrl"], "robot_id": ep["robot_id"]}

    def _fresh(self, key):
        ep = self._episode(key)
        vel = jnp.zeros(3)
        last = jnp.zeros(12)
        state_obs = jnp.concatenate([vel, ep["command"], last])
        hist = jnp.zeros((self.history_len, STATE_DIM)).at[-1].set(state_obs)
        return ep, vel, last, hist

    def reset(self, rng: jax.Array) -> State:
        key, sub = jax.random.split(rng)
        ep, vel, last, hist = self._fresh(sub)
        info = {"rng": key, "vel": vel, "last_action": last, "step": jnp.zeros((), jnp.int32),
                "truncation": jnp.zeros(()), "first": jnp.ones(()), "command": ep["command"],
                "bin_id": ep["bin_id"], "sum_lin": jnp.zeros(()), "sum_ang": jnp.zeros(())}
        metrics = {"r_lin": jnp.zeros(()), "r_ang": jnp.zeros(()), "rew_lin": jnp.zeros(()),
                   "rew_ang": jnp.zeros(()), "rew_action": jnp.zeros(())}
        return State(pipeline_state=None, obs=self._obs(ep, vel, last, hist), reward=jnp.zeros(()),
                     done=jnp.zeros(()), metrics=metrics, info=info)

    # -- step with auto-reset -----------------------------------------------------------------
    def batch_step(self, states: State, actions: jax.Array) -> State:
        """The batch [N] step the learner calls (``ppo.batched_step``), as ``JoystickEnv``
        offers one: here plainly ``vmap(step)``, so multi-device tests of the learner run the
        same shard_map path as the joystick env."""
        return jax.vmap(self.step)(states, actions)

    def step(self, state: State, action: jax.Array) -> State:
        obs, info = state.obs, state.info
        a = action.reshape(4, 3)
        morph, ctrl, priv = obs["morph"], obs["ctrl"], obs["privileged"]
        strength = 1.0 + 0.3 * priv[6:18].reshape(4, 3)
        len_gain = 1.0 + 0.4 * morph[0:3]  # hip-to-thigh, thigh, calf lengths
        gain = len_gain[None, :] * (1.0 + 0.3 * ctrl[2]) * strength
        force = jnp.stack([jnp.sum(gain[:, 1] * a[:, 1]), jnp.sum(gain[:, 0] * a[:, 0]),
                           jnp.sum(_SIDE * gain[:, 2] * a[:, 2])])
        mass = 1.0 + 0.4 * morph[7] + 0.25 * (priv[2] + 1.0)
        damping = 2.0 + (priv[0] + 1.0)
        vel = info["vel"] + self.dt * (force / mass - damping * info["vel"])

        cmd = info["command"]
        r_lin = jnp.exp(-jnp.sum((vel[:2] - cmd[:2]) ** 2) / 0.25)
        r_ang = jnp.exp(-((vel[2] - cmd[2]) ** 2) / 0.25)
        r_act = -0.01 * jnp.sum(action**2)
        reward = r_lin + 0.5 * r_ang + r_act

        steps = info["step"] + 1
        terminated = jnp.any(jnp.abs(vel) > 4.0)
        timeout = steps >= self.episode_length
        done = jnp.logical_or(terminated, timeout)
        sum_lin = info["sum_lin"] + r_lin
        sum_ang = info["sum_ang"] + r_ang
        ep_lin = jnp.where(done, sum_lin / steps, 0.0)
        ep_ang = jnp.where(done, sum_ang / steps, 0.0)

        # Continue the episode ...
        state_obs = jnp.concatenate([vel, cmd, action])
        hist = jnp.concatenate([obs["history"][1:], state_obs[None]], axis=0)
        ep_cont = dict(robot_id=obs["robot_id"], morph=morph, ctrl=ctrl, privileged=priv,
                       command=cmd, bin_id=info["bin_id"])
        # ... or start a new one (auto-reset inside step).
        key, sub = jax.random.split(info["rng"])
        ep_new, vel0, last0, hist0 = self._fresh(sub)
        pick = lambda new, old: jnp.where(done, new, old)  # noqa: E731
        ep = jax.tree.map(pick, ep_new, ep_cont)
        vel_n = pick(vel0, vel)
        last_n = pick(last0, action)
        hist_n = pick(hist0, hist)
        new_info = {"rng": key, "vel": vel_n, "last_action": last_n,
                    "step": jnp.where(done, 0, steps).astype(jnp.int32),
                    "truncation": jnp.logical_and(timeout, ~terminated).astype(jnp.float32),
                    "first": done.astype(jnp.float32), "command": ep["command"],
                    "bin_id": ep["bin_id"], "sum_lin": pick(0.0, sum_lin),
                    "sum_ang": pick(0.0, sum_ang)}
        metrics = {"r_lin": ep_lin, "r_ang": ep_ang, "rew_lin": r_lin, "rew_ang": r_ang,
                   "rew_action": r_act}
        return State(pipeline_state=None, obs=self._obs(ep, vel_n, last_n, hist_n),
                     reward=reward, done=done.astype(jnp.float32), metrics=metrics, info=new_info)

    # -- curriculum hook ----------------------------------------------------------------------
    def set_commands(self, state: State, commands, bin_ids, mask) -> State:
        """Replace the command (and bin id) where ``mask``; patches the command inside obs."""
        mask = jnp.asarray(mask, bool)
        cmd = jnp.where(mask, commands, state.info["command"])
        bin_id = jnp.where(mask, bin_ids, state.info["bin_id"]).astype(jnp.int32)
        st = state.obs["state"].at[3:6].set(cmd)
        hist = state.obs["history"].at[-1, 3:6].set(
            jnp.where(mask, commands, state.obs["history"][-1, 3:6]))
        obs = dict(state.obs, state=st, history=hist)
        info = dict(state.info, command=cmd, bin_id=bin_id)
        return state.replace(obs=obs, info=info)


# ---------------------------------------------------------------------------------------------
# A minimal curriculum with the project's interface (for tests and the demo).
# ---------------------------------------------------------------------------------------------
@flax.struct.dataclass
class UniformCurriculumState:
    counts: jax.Array  # [bins] episode-end events seen per bin
    sum_lin: jax.Array  # [bins] sum of r_lin over those events
    sum_ang: jax.Array  # [bins]
    updates: jax.Array  # int32, number of update calls


class UniformCurriculum:
    """Commands uniform in the box [low, high] (per axis), binned like ``ToyJoystickEnv``."""

    num_bins = CMD_BINS**3

    def __init__(self, low=(-1.0, -1.0, -1.0), high=(1.0, 1.0, 1.0)):
        self.low = tuple(float(x) for x in low)
        self.high = tuple(float(x) for x in high)
        if len(self.low) != 3 or len(self.high) != 3 or any(
                h < lo for lo, h in zip(self.low, self.high)):
            raise ValueError(f"UniformCurriculum low={low!r}, high={high!r}: need 3 values each "
                             f"with low <= high")

    def init(self, key) -> UniformCurriculumState:
        z = jnp.zeros((self.num_bins,), jnp.float32)
        return UniformCurriculumState(counts=z, sum_lin=z, sum_ang=z,
                                      updates=jnp.zeros((), jnp.int32))

    def sample(self, cstate, key, n):
        cmds = jax.random.uniform(key, (n, 3), minval=jnp.array(self.low),
                                  maxval=jnp.array(self.high))
        return cmds, jax.vmap(ToyJoystickEnv.command_bin)(cmds)

    def update(self, cstate, bin_ids, r_lin, r_ang, mask):
        w = mask.astype(jnp.float32)
        seg = lambda x: jax.ops.segment_sum(x * w, bin_ids, self.num_bins)  # noqa: E731
        return UniformCurriculumState(counts=cstate.counts + seg(jnp.ones_like(w)),
                                      sum_lin=cstate.sum_lin + seg(r_lin),
                                      sum_ang=cstate.sum_ang + seg(r_ang),
                                      updates=cstate.updates + 1)
