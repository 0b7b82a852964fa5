"""The morphology-conditioned joystick env (brax ``Env`` API) on MJX.

One env = one quadruped on a flat floor tracking a velocity command (vx, vy, wz).

Episode (paper "Episode Design"): 20 s of 50 Hz policy steps (sim dt 0.005 s x decimation 4 =
1000 steps). At every episode start each env draws a NEW morphology + control vector (random
mode: uniform in the configured preset, systems.morphology.sample; fixed mode: the named robot's
true vector, and the System never changes), new env factors (factors.py) and a new command
(the command sampler passed in), and its System is rebuilt with systems' pure edit.

Step: PD target = default pose + action_scale * hip_scale(hip joints) * applied action (both
scales from the env's control vector), the applied action being clip(action), or with
``action_filter`` alpha < 1 the low-pass alpha * clip(action) + (1 - alpha) * the previous
applied action (0 at an episode start); the state's last action and the reward's action terms
are the applied one. The MJCF's PD actuators (Kp, Kd x motor strength, from the control
vector and the per-joint strength factor) produce the torques, clipped by the actuator
forcerange (the control vector's torque limits). ``decimation`` mjx.step calls per
policy step. Then: observations (observations.py), reward terms (rewards.py, scaled by
``config.rewards.scales`` x dt), termination, and the auto-reset.

Pushes (``push.interval_s`` > 0): before the physics of every step whose episode step count is
a positive multiple of the interval, the base's world xy velocity gets a uniform random change
in [-push.max_vel_xy, push.max_vel_xy] per axis.

Uneven ground (``terrain.amplitude`` > 0; envs/terrain.py): each episode draws a lattice seed,
an amplitude in [0, terrain.amplitude] and a side (the lattice or its mirror image in y, so
that the ground has no handedness); before every physics step each foot's own floor
plane (to_mjcf foot_floors) goes through the ground's triangle under that foot, so the feet
walk on the height field's surface while MJX still solves one sphere-plane contact per foot
(tests/test_env_terrain.py: a robot dropped onto the bumps moves as in MuJoCo C on the height
field). The foot heights of the gait reward are measured from the ground under each foot; the
termination and collision tests and the base height read z = 0 (the ground's mean).

Ramps (``terrain.slope`` > 0 deg): each episode draws a ramp angle in [0, terrain.slope] and a
direction of ascent uniform over 360 deg, and gravity is turned by that angle (the level floor
is then a ramp: the same motion as a rotated floor under upright gravity, sim2sim.slope's
construction, tests/test_env_terrain.py against MuJoCo C). The gravity input is the IMU's (the
turned gravity in the base frame), the tilt test reads the floor's normal; both compose with
uneven ground. Nothing privileged: the teacher feels the ramp as the student does. The
orientation penalty reads that gravity input, so on a ramp it asks for a trunk level with
gravity rather than with the floor (legged_gym's projected_gravity on its slope terrain, the
same choice).

Done and reset. ``done`` = terminated | time-out | physics blow-up:
* terminated: trunk/hip (``termination.contact_bodies``) geom lowest point below the floor,
  tilt above ``termination.max_tilt`` or base height below ``termination.min_base_height``;
* time-out: ``info['truncation'] = 1`` (separate from terminations, for bootstrapping);
* blow-up: NaN/inf in qpos/qvel; that step's reward and terms are 0, ``metrics['nan_resets']``
  is 1, the env is reset cleanly (nothing of the broken state survives).
On done the returned state already belongs to the new episode (obs, info), with
``info['first'] = 1``; reward/done/metrics describe the finished step. At an episode end,
``metrics['r_lin'] / ['r_ang']`` are the episode sums of the tracking terms exp(-err/sigma)
divided by the *full* episode length ``episode_steps`` (in [0, 1], for the curriculum): an
episode that falls after 2 s of perfect tracking scores 0.1 of a 20 s one, so a fall is a
failure (walk-these-ways divides by the fixed ``max_episode_length_s``, legged_gym by
``max_episode_length``; dividing by the actual length made falls count as success) and ``info['episode_bin_id']`` the bin of that episode's
command; ``metrics['ep_<term>']`` are the episode sums of each scaled term (0 elsewhere).
With ``command.resample_s`` > 0 an episode is cut into command segments of that length (the
last one shorter where it does not divide the episode), as walk-these-ways' resampling_time:
at each segment's end ``info['resample'] = 1`` (a learner's curriculum then sets the next
command, ``set_commands``; without one the env's own sampler's draw stands), and ``r_lin`` /
``r_ang`` are given for the segment that ended -- its tracking sums over the full length it was
to have -- with ``info['episode_bin_id']`` its bin, so a curriculum scores each command it gave.

State layout (``State.info``, all per env): sys (the per-env System leaves, sysbatch.py), morph
(14), ctrl (8), factors (dict), command (3), bin_id, episode_bin_id, step, first, truncation,
last_action (12), last_qvel (12), feet_air_time (4), last_contact (4), gait_phase,
heading_error (the integrated yaw-rate error, rewards.heading), drift_error (2, the integrated
xy velocity error, rewards.drift), height_target,
ep_sums (dict per term + tracking sums), rng. ``State.pipeline_state`` is the mjx.Data; at a
reset only qpos/qvel/ctrl/act/qacc_warmstart/time are set (all derived fields are recomputed
from them by the next mjx.step, so nothing stale can be read through the physics).
"""
from __future__ import annotations

import copy
from typing import Optional

import jax
import jax.numpy as jnp
import ml_collections
import mujoco
import numpy as np
from brax.envs.base import Env, State
from mujoco import mjx

from mcarl import _diskcache, systems
from mcarl.envs import commands as cmdlib
from mcarl.envs import config as cfglib
from mcarl.envs import contacts, factors as faclib, observations as obslib, rewards as rw
from mcarl.envs import symmetry, sysbatch, terrain as terlib
from mcarl.systems import morphology

ACTION_SIZE = 12
# bin id of a stand-still episode (config command.zero_prob): zero command, not a curriculum
# episode (the learner leaves it out of the curriculum's update)
STAND_BIN = -1
HIP_MASK = np.array([1.0, 0.0, 0.0] * 4, np.float32)


# Per-step metrics (not rewards) reported for logging: body-frame forward speed (m/s), the
# commanded vx, |v_xy - cmd_xy| (m/s), |w_z - cmd_wz| (rad/s) and the integrated yaw-rate error
# |int (w_z - cmd_wz) dt| since the episode started (rad, clipped at rewards.heading_clip) and
# ||int (v_xy - cmd_xy) dt|| (m, each component clipped at rewards.drift_clip).
KINEMATIC_METRICS = ("forward_speed", "cmd_vx", "lin_vel_error", "ang_vel_error",
                     "heading_error", "drift_error")
# JoystickEnv._analyse_model's results per (robot, collision set, joint friction, timestep,
# morphology mode): traced jaxprs and a compiled collision pass, 3-5 s per model on 2 cores,
# and a process builds the same model's env many times (evaluation, sim2sim, the tests); on
# disk too (mcarl/_diskcache.py), so other processes skip it.
_MODEL_ANALYSIS: dict = {}


def _quat_to_mat(q):
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def _where(c, a, b):
    """Per-env select over two pytrees of the same structure (c a scalar bool)."""
    return jax.tree.map(lambda x, y: jnp.where(c, x, y), a, b)


def _quat_z_to(n):
    """Unit quaternions [..., 4] (w, x, y, z) turning the z axis onto unit vectors n [..., 3]
    with n_z > 0 (axis z x n, the shortest rotation)."""
    q = jnp.stack([1.0 + n[..., 2], -n[..., 1], n[..., 0], jnp.zeros_like(n[..., 0])], axis=-1)
    return q / jnp.linalg.norm(q, axis=-1, keepdims=True)


def terrain_on(cfg) -> bool:
    """Does the env walk on uneven ground (config ``terrain.amplitude`` > 0)?"""
    return "terrain" in cfg and float(cfg.terrain.amplitude) > 0.0


def slope_on(cfg) -> bool:
    """Does the env walk on ramps (config ``terrain.slope`` > 0 deg)?"""
    return "terrain" in cfg and float(cfg.terrain.get("slope", 0.0)) > 0.0


def ramp_gravity_direction(angle, azimuth):
    """The unit gravity direction (world frame) that makes the level floor a ramp of ``angle``
    rad rising towards the world direction ``azimuth`` rad (0: +x): gravity turned by
    ``angle`` towards -(cos azimuth, sin azimuth), as sim2sim.slope does (azimuth 0)."""
    s = jnp.sin(angle)
    return jnp.stack([-s * jnp.cos(azimuth), -s * jnp.sin(azimuth), -jnp.cos(angle)], axis=-1)


def friction_as_damping(cfg) -> bool:
    """Does the env simulate the joints' dry friction as implicit damping (config
    ``frictionloss_model = "damping"``) rather than MJX's friction-loss rows?"""
    return bool(cfg.frictionloss) and cfg.get("frictionloss_model", "rows") == "damping"


def robot_models(cfg):
    """(MjModel, brax System at ``cfg.sim_dt``) of an env config's robot, with its collision
    set and joint friction (the env's models; also used by mcarl.api's per-robot copies).

    With ``frictionloss_model = "damping"`` the System keeps the spec's ``dof_frictionloss``
    (the per-env friction factors scale it as before) but MJX's static friction-loss flags are
    cleared, so its solver has no friction rows; ``JoystickEnv`` applies that friction as
    damping (config.py). The MjModel (MuJoCo C) always has the rows."""
    ff = terrain_on(cfg)  # uneven ground: a floor plane per foot (to_mjcf foot_floors)
    mj = systems.load_mj_model(cfg.robot, collisions=cfg.collisions,
                               frictionloss=cfg.frictionloss, foot_floors=ff)
    base = systems.load_system(cfg.robot, collisions=cfg.collisions,
                               frictionloss=cfg.frictionloss, foot_floors=ff)
    base = base.replace(opt=base.opt.replace(timestep=cfg.sim_dt))
    if friction_as_damping(cfg):
        impl = base._impl
        base = base.replace(_impl=impl.replace(
            dof_hasfrictionloss=np.zeros_like(impl.dof_hasfrictionloss)))
    return mj, base


class JoystickEnv(Env):
    """McARL joystick env. ``reset(rng) -> State``, ``step(State, action) -> State`` (one env;
    vmap for batches), ``set_commands`` for curricula. See the module docstring."""

    def __init__(self, config: Optional[ml_collections.ConfigDict] = None,
                 command_sampler: Optional[cmdlib.CommandSampler] = None):
        cfg = cfglib.default_config() if config is None else copy.deepcopy(config)
        cfglib.validate(cfg)
        self.cfg = cfg
        self.dt = float(cfg.sim_dt * cfg.decimation)
        self.episode_steps = int(round(cfg.episode_length_s / self.dt))
        self.resample_steps = int(round(cfg.command.resample_s / self.dt))
        self.zero_prob = float(cfg.command.get("zero_prob", 0.0))
        self.push_steps = int(round(cfg.push.interval_s / self.dt))  # 0: no pushes
        self.random_morph = cfg.morph_mode == "random"
        self.robot_index = cfglib.ROBOTS.index(cfg.robot)
        self.command_sampler = command_sampler or cmdlib.make_uniform_sampler(
            cfg.command.low, cfg.command.high, cfg.command.bins)

        # --- models
        mj, base = robot_models(cfg)
        self.mj_model = mj
        self.base_sys = base
        self.pyramidal = int(mj.opt.cone) == int(mujoco.mjtCone.mjCONE_PYRAMIDAL)

        def gid(name):
            i = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_GEOM, name)
            if i < 0:
                raise ValueError(f"model has no geom {name!r}")
            return i

        def bid(name):
            i = mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_BODY, name)
            if i < 0:
                raise ValueError(f"model has no body {name!r}")
            return i

        legs = systems.LEGS
        self.floor_geom = gid("floor")
        self.foot_geoms = tuple(gid(f"{leg}_foot") for leg in legs)
        self.trunk_body = bid("trunk")
        self.actuators = tuple(
            mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_ACTUATOR, f"{leg}_{j}")
            for leg in legs for j in systems.JOINTS)
        if min(self.actuators) < 0:
            raise ValueError("model lacks the 12 {LEG}_{joint} actuators")
        self.joint_ids = tuple(
            mujoco.mj_name2id(mj, mujoco.mjtObj.mjOBJ_JOINT, f"{leg}_{j}_joint")
            for leg in legs for j in systems.JOINTS)
        if tuple(mj.jnt_qposadr[list(self.joint_ids)]) != tuple(range(7, 19)):
            raise ValueError("leg joints must occupy qpos[7:19] in FR, FL, RR, RL order")
        self.leg_dofs = tuple(int(i) for i in mj.jnt_dofadr[list(self.joint_ids)])
        self.leg_bodies = tuple(bid(f"{leg}_{j}") for leg in legs for j in systems.JOINTS)
        self.hip_side = tuple(systems.LEG_SIGNS[leg][1] for leg in legs)

        def body_geoms(kinds):
            gs = []
            for kind in kinds:
                names = ["trunk"] if kind == "trunk" else [f"{leg}_{kind}" for leg in legs]
                for n in names:
                    g = gid(n)
                    if int(mj.geom_type[g]) not in contacts.SUPPORTED_GEOMS:
                        raise ValueError(f"geom {n!r}: unsupported type {mj.geom_type[g]}")
                    gs.append(g)
            return tuple(gs), tuple(int(mj.geom_type[g]) for g in gs)

        self.term_geoms, self.term_types = body_geoms(cfg.termination.contact_bodies)
        self.coll_geoms, self.coll_types = body_geoms(cfg.rewards.collision_bodies)
        # uneven ground (config terrain): each foot touches only its own floor plane, moved
        # under it before every physics step (_ground_under_feet)
        self.terrain_on = terrain_on(cfg)
        self.slope_on = slope_on(cfg)
        self.gravity_norm = float(np.linalg.norm(np.asarray(mj.opt.gravity)))
        self.foot_floors = (tuple(gid(f"{leg}_floor") for leg in legs) if self.terrain_on
                            else ())
        self.contact_param_geoms = (self.floor_geom,) + self.foot_floors + self.foot_geoms

        # --- vectors, ranges, defaults
        self.ranges = morphology.ranges(cfg.morph_preset)
        m0, c0 = morphology.robot_vectors(cfg.robot)
        self.true_morph = jnp.asarray(m0, jnp.float32)
        self.true_ctrl = jnp.asarray(c0, jnp.float32)
        self.q_default = jnp.asarray(np.asarray(mj.key_qpos[0, 7:19]), jnp.float32)
        self.factor_ranges = faclib.ranges_from_config(cfg.factors)
        self.noise_amp = obslib.noise_amplitudes(cfg.obs)
        dvm = np.asarray(cfg.rewards.dof_vel_max, np.float32)
        self.qdot_max = jnp.asarray(np.tile(dvm, 4) * cfg.rewards.soft_dof_vel_limit)
        self.reward_scales = {k: float(cfg.rewards.scales[k]) for k in rw.TERMS}
        self.active_terms = rw.active_terms(self.reward_scales)  # zero scales: not traced
        self.reward_params = dict(
            tracking_sigma=float(cfg.rewards.tracking_sigma),
            tracking_sigma_fine=float(cfg.rewards.tracking_sigma_fine), dt=self.dt,
            energy_eps=float(cfg.rewards.energy_eps),
            feet_air_time_target=float(cfg.rewards.feet_air_time_target),
            min_command=float(cfg.rewards.min_command),
            max_contact_force=float(cfg.rewards.max_contact_force),
            gait_sigma=float(cfg.gait.sigma),
            heading_sigma=float(cfg.rewards.heading_sigma),
            drift_sigma=float(cfg.rewards.drift_sigma))
        self.gait_on = float(cfg.gait.frequency) > 0.0
        self.gait_offsets = jnp.asarray(cfg.gait.offsets, jnp.float32)

        # --- which System leaves are stored per env (exact, from jaxprs; sysbatch.py), and the
        # foot-contact layout; both depend only on the model, so they are memoised per model
        # in the process and kept on disk across processes (mcarl/_diskcache.py)
        data0 = mjx.make_data(base)
        self.friction_damping = friction_as_damping(cfg)
        self.friction_delta = float(cfg.get("frictionloss_delta", 0.1))
        self.action_filter = float(cfg.get("action_filter", 1.0))
        key = (cfg.robot, repr(cfg.collisions), bool(cfg.frictionloss), float(cfg.sim_dt),
               self.random_morph) + (("damping",) if self.friction_damping else ()) + (
                   ("foot_floors",) if self.terrain_on else ())
        if key not in _MODEL_ANALYSIS:
            _MODEL_ANALYSIS[key] = self._cached_analysis(mj, base, data0, key)
        per_env, self.foot_layout = _MODEL_ANALYSIS[key]
        self.sysb = sysbatch.SysBatch(base, per_env)
        self._data0 = data0

    def _cached_analysis(self, mj, base, data0, settings):
        """``_analyse_model``'s result from the disk cache, computed and stored on a miss. The
        key digests the model itself (its binary MJB dump), the settings that enter (timestep,
        morphology mode, ...) and the code (``_diskcache.code_digest``)."""
        buf = np.empty(mujoco.mj_sizeModel(mj), np.uint8)
        mujoco.mj_saveModel(mj, None, buf)
        k = _diskcache.key("joystick-model-analysis-v1", settings, buf.tobytes())
        hit = _diskcache.load("model-analysis", k)
        if hit is not None:
            try:
                return (tuple(str(n) for n in hit["per_env"]),
                        tuple((int(c), int(a), int(d), float(sg)) for c, a, d, sg in hit["layout"]))
            except (KeyError, TypeError, ValueError):
                pass  # a malformed entry: computed and written again below
        per_env, layout = self._analyse_model(base, data0)
        _diskcache.store("model-analysis", k, {"per_env": list(per_env),
                                               "layout": [list(x) for x in layout]})
        return per_env, layout

    def _analyse_model(self, base, data0):
        """(names of the System leaves stored per env, foot-contact layout) of ``base``."""
        step_reads = sysbatch.input_dependence(lambda s, d: mjx.step(s, d), (base, data0), 0)
        names = sysbatch.leaf_names(base)
        per_env = set(faclib.FIELDS)
        if self.random_morph:
            edited = sysbatch.output_dependence(
                lambda m, c: systems.edit.apply(base, m, c), self.true_morph, self.true_ctrl)
            env_reads = {"jnt_range", "actuator_forcerange", "geom_size"}
            per_env |= {n for n, e, r in zip(names, edited, step_reads)
                        if e and (r or n in env_reads)}
        # contact geom ids are filled in by the collision pass (static per model)
        layout = contacts.foot_contact_layout(
            jax.jit(mjx.collision)(base, data0), self.foot_floors or self.floor_geom,
            self.foot_geoms)
        return tuple(sorted(per_env)), layout

    # ------------------------------------------------------------------ brax Env properties
    @property
    def observation_size(self):
        sizes = {"state": (obslib.STATE_SIZE,),
                 "history": (int(self.cfg.history_len), obslib.STATE_SIZE),
                 "privileged": (obslib.privileged_layout(
                     faclib.ranges_from_config(self.cfg.factors))[1],),
                 "morph": (morphology.N_MORPH,), "ctrl": (morphology.N_CTRL,),
                 "robot_id": (len(cfglib.ROBOTS),)}
        if self.gait_on:
            sizes["clock"] = (4,)
        return sizes

    @property
    def action_size(self) -> int:
        return ACTION_SIZE

    @property
    def backend(self) -> str:
        return "mjx"

    def mirror_obs(self, obs):
        """The obs dict of the left-right mirrored robot (envs/symmetry.py; the learner's
        mirror loss, ``ppo.mirror_coef``)."""
        return symmetry.make_mirror_obs(
            self.factor_ranges, (self.ranges.morph_low, self.ranges.morph_high))(obs)

    def mirror_action(self, action):
        """The [..., 12] action of the left-right mirrored robot (envs/symmetry.py)."""
        return symmetry.mirror_joints(action)

    # ------------------------------------------------------------------ helpers
    def system(self, state: State):
        """The full System of one env's state: its stored leaves on the shared base, with the
        episode's turned gravity on a ramp (config terrain.slope)."""
        return self._system(state.info)

    def _system(self, info):
        sys = self.sysb.build(info["sys"])
        if self.slope_on:  # the episode's ramp: gravity turned (the floor stays level)
            sys = sys.replace(opt=sys.opt.replace(
                gravity=(self.gravity_norm * info["gravity_dir"]).astype(sys.opt.gravity.dtype)))
        return sys

    def _episode_params(self, key):
        """Vectors, per-env System leaves, factors, initial qpos/qvel of a new episode."""
        k_vec, k_fac, k_q, k_v = jax.random.split(key, 4)
        if self.random_morph:
            morph, ctrl = morphology.sample(k_vec, self.ranges)
            fields = self.sysb.fields(systems.edit.apply(self.base_sys, morph, ctrl))
        else:
            morph, ctrl = self.true_morph, self.true_ctrl
            fields = self.sysb.base_fields()
        fac = (faclib.sample(k_fac, self.factor_ranges,
                             float(self.cfg.factors.get("damping_zero_prob", 0.0)))
               if self.cfg.factors.randomize else faclib.nominal(self.factor_ranges))
        fields = faclib.apply(fields, fac, trunk=self.trunk_body,
                              contact_geoms=self.contact_param_geoms, actuators=self.actuators,
                              leg_dofs=self.leg_dofs, leg_bodies=self.leg_bodies,
                              hip_side=self.hip_side)
        qpos = systems.edit.home_qpos(self.base_sys, morph,
                                      self.default_pose(fac)).astype(jnp.float32)
        height = qpos[2]
        jn = self.cfg.init.joint_noise
        if jn > 0:
            qpos = qpos.at[7:].add(jax.random.uniform(k_q, (12,), minval=-jn, maxval=jn))
        qvel = jnp.zeros(self.mj_model.nv, jnp.float32)
        vn = self.cfg.init.base_vel_noise
        if vn > 0:
            qvel = qvel.at[:6].set(jax.random.uniform(k_v, (6,), minval=-vn, maxval=vn))
        return morph, ctrl, fields, fac, qpos, qvel, height

    def _ground(self, xy, info):
        """(height [n], unit normal [n, 3]) of this episode's ground at world points xy [n, 2]
        (envs/terrain.py), mirrored in y on the episodes with ``terrain_flip`` = -1: a height
        field's cells are all split along the same diagonal, so its ground is not its own
        mirror image; half the episodes walk on the mirrored lattice, and the ground a policy
        trains on has no side."""
        t = self.cfg.terrain
        f = info["terrain_flip"]
        z, n = terlib.surface(xy[:, 0], f * xy[:, 1], info["terrain_seed"], info["terrain_amp"],
                              float(t.spacing), float(t.flat_half_width))
        return z, n * jnp.stack([1.0, f, 1.0])

    def _ground_under_feet(self, sys, d, info):
        """``sys`` with each foot's floor plane through the ground's triangle under the foot
        (its position ``d.geom_xpos``, the last physics step's): a foot sphere then meets the
        height field's surface there (exactly, away from the triangle's edges). At an episode's
        first policy step the positions are the last episode's, and the feet stand on the flat
        start patch: the planes stay level at z = 0 (config terrain.flat_half_width >= 0.3
        m holds every robot's standing feet)."""
        fg, ff = np.asarray(self.foot_geoms), np.asarray(self.foot_floors)
        first = info["step"] == 0
        # (a reset rewrites qpos, not geom_xpos: after a blown-up step they hold NaN, which
        # a level plane through them would pass on to the next step)
        xy = jnp.where(first, 0.0, d.geom_xpos[fg, :2])
        z, n = self._ground(xy, info)
        z = jnp.where(first, 0.0, z)
        n = jnp.where(first, jnp.array([0.0, 0.0, 1.0], n.dtype), n)
        pos = jnp.concatenate([xy, z[:, None]], axis=-1).astype(sys.geom_pos.dtype)
        return sys.replace(geom_pos=sys.geom_pos.at[ff].set(pos),
                           geom_quat=sys.geom_quat.at[ff].set(_quat_z_to(n)
                                                              .astype(sys.geom_quat.dtype)))

    def default_pose(self, factors):
        """The episode's default joint pose [12]: the model's, plus the default-pose factor's
        offsets (factors.pose_offset; zero unless that factor is randomised)."""
        return self.q_default + faclib.pose_offset(factors["default_pose"])

    def _base_state(self, qpos, qvel, down=None):
        """(body-frame linear velocity, angular velocity, gravity): the gravity an IMU reads,
        R^T down, ``down`` the episode's unit gravity direction (None: (0, 0, -1))."""
        R = _quat_to_mat(qpos[3:7])
        v_base = R.T @ qvel[0:3]
        w_base = qvel[3:6]
        gravity = -R[2, :] if down is None else R.T @ down  # R^T (0, 0, -1) level
        return v_base, w_base, gravity

    def _obs(self, qpos, qvel, base_state, command, last_action, factors, key):
        """(``state``, ``privileged``) observations; ``base_state`` = ``_base_state(qpos,
        qvel, down)``, computed once by the caller (the step's rewards read it too)."""
        v_base, w_base, gravity = base_state
        state = obslib.state_obs(w_base, gravity, command, qpos[7:19] - self.default_pose(factors),
                                 qvel[6:18], last_action, self.cfg.obs, self.noise_amp, key)
        priv = obslib.privileged_obs(factors, self.factor_ranges, v_base,
                                     self.cfg.obs.lin_vel_scale)
        return state, priv

    def _foot_phases(self, phase):
        return jnp.mod(phase + self.gait_offsets, 1.0)

    def _clock(self, phase):
        """obs['clock']: sin(2 pi phi_i) of each foot's gait phase (FR, FL, RR, RL)."""
        return jnp.sin(2.0 * jnp.pi * self._foot_phases(phase))

    def _foot_targets(self, phase, command):
        """Gait-clock foot-height targets z*_i: a half-sine over each foot's swing phase while
        a command is given (||v_xy|| or |w_z| above rewards.min_command), else 0."""
        g = self.cfg.gait
        ph = self._foot_phases(phase)
        swing = (ph - g.duty) / (1.0 - g.duty)
        z = jnp.where(ph >= g.duty, g.swing_height * jnp.sin(jnp.pi * swing), 0.0)
        return jnp.where(rw.commanded(command, self.cfg.rewards.min_command), z, 0.0)

    def _new_episode(self, key):
        """(data fields, obs, info) of a fresh episode drawn from ``key``.

        ``data fields`` are the mjx.Data leaves a reset sets (qpos, qvel, ctrl, act,
        qacc_warmstart, time); every other Data leaf is derived and recomputed by mjx.step.
        """
        k_ep, k_cmd, k_obs, k_rng = jax.random.split(key, 4)
        if self.terrain_on:  # (the split only then: the flat floor keeps the key stream)
            k_ep, k_ter = jax.random.split(k_ep)
        down = None
        if self.slope_on:  # this episode's ramp (the split only then, as above)
            k_ep, k_ang, k_azi = jax.random.split(k_ep, 3)
            angle = jax.random.uniform(k_ang, (), jnp.float32, 0.0,
                                       float(np.radians(self.cfg.terrain.slope)))
            azimuth = jax.random.uniform(k_azi, (), jnp.float32, -np.pi, np.pi)
            down = ramp_gravity_direction(angle, azimuth)
        morph, ctrl, fields, fac, qpos, qvel, height = self._episode_params(k_ep)
        if self.zero_prob > 0:  # (the split only then: zero_prob 0 keeps the key stream)
            k_cmd, k_stand = jax.random.split(k_cmd)
        command, bin_id = self.command_sampler(k_cmd)
        command = jnp.asarray(command, jnp.float32)
        bin_id = jnp.asarray(bin_id, jnp.int32)
        if self.zero_prob > 0:  # a stand-still episode: command 0, bin -1 (no curriculum)
            stand = jax.random.bernoulli(k_stand, self.zero_prob)
            command = jnp.where(stand, 0.0, command)
            bin_id = jnp.where(stand, STAND_BIN, bin_id)
        d0 = self._data0
        dfields = dict(qpos=qpos, qvel=qvel, ctrl=qpos[7:19],
                       act=jnp.zeros(d0.act.shape, d0.act.dtype),
                       qacc_warmstart=jnp.zeros(d0.qacc_warmstart.shape, d0.qacc_warmstart.dtype),
                       time=jnp.zeros(d0.time.shape, d0.time.dtype))
        zeros12 = jnp.zeros(12, jnp.float32)
        s, priv = self._obs(qpos, qvel, self._base_state(qpos, qvel, down), command, zeros12,
                            fac, k_obs)
        obs = {
            "state": s,
            "history": obslib.history_init(s, int(self.cfg.history_len)),
            "privileged": priv,
            "morph": morphology.normalise(morph, self.ranges.morph_low, self.ranges.morph_high),
            "ctrl": morphology.normalise(ctrl, self.ranges.ctrl_low, self.ranges.ctrl_high),
            "robot_id": jax.nn.one_hot(self.robot_index, len(cfglib.ROBOTS), dtype=jnp.float32),
        }
        if self.gait_on:
            obs["clock"] = self._clock(jnp.float32(0.0))
        info = {
            "sys": fields, "morph": morph, "ctrl": ctrl, "factors": fac,
            "command": command, "bin_id": bin_id, "episode_bin_id": bin_id,
            "step": jnp.int32(0), "first": jnp.float32(1.0), "truncation": jnp.float32(0.0),
            "last_action": zeros12, "last_qvel": zeros12,
            "feet_air_time": jnp.zeros(4, jnp.float32), "last_contact": jnp.zeros(4, bool),
            "gait_phase": jnp.float32(0.0), "heading_error": jnp.float32(0.0),
            "drift_error": jnp.zeros(2, jnp.float32),
            "height_target": (height if self.cfg.rewards.base_height_target < 0
                              else jnp.float32(self.cfg.rewards.base_height_target)),
            "ep_sums": {k: jnp.float32(0.0) for k in rw.TERMS + ("raw_lin", "raw_ang")},
            "rng": k_rng,
        }
        if self.resample_steps > 0:  # only then: older runs' checkpoints resume as they are
            info["resample"] = jnp.float32(0.0)
        if self.terrain_on:  # this episode's ground: a lattice seed and amplitude
            k_seed, k_amp, k_flip = jax.random.split(k_ter, 3)
            info["terrain_seed"] = jax.random.bits(k_seed, (), jnp.uint32)
            info["terrain_amp"] = jax.random.uniform(
                k_amp, (), jnp.float32, 0.0, float(self.cfg.terrain.amplitude))
            info["terrain_flip"] = jnp.where(jax.random.bernoulli(k_flip), 1.0, -1.0).astype(
                jnp.float32)
        if self.slope_on:
            info["gravity_dir"] = down
        return dfields, obs, info

    def _reset_parts(self, key, rng, prev_bin, timeout):
        """What an auto-reset writes into an env: (data fields, obs, info) of a new episode,
        with the env's next rng, the finished episode's bin and the time-out flag."""
        dfields, obs, info = self._new_episode(key)
        info["rng"] = rng
        info["episode_bin_id"] = prev_bin
        info["truncation"] = timeout.astype(jnp.float32)
        return dfields, obs, info

    def _zero_metrics(self):
        m = {k: jnp.float32(0.0) for k in rw.TERMS}
        m.update({f"ep_{k}": jnp.float32(0.0) for k in rw.TERMS})
        m.update(r_lin=jnp.float32(0.0), r_ang=jnp.float32(0.0), nan_resets=jnp.float32(0.0),
                 terminated=jnp.float32(0.0), episode_length=jnp.float32(0.0))
        m.update({k: jnp.float32(0.0) for k in KINEMATIC_METRICS})
        return m

    # ------------------------------------------------------------------ API
    def reset(self, rng: jax.Array) -> State:
        dfields, obs, info = self._new_episode(rng)
        data = jax.tree.map(jnp.asarray, self._data0).replace(**dfields)
        return State(pipeline_state=data, obs=obs, reward=jnp.float32(0.0),
                     done=jnp.float32(0.0), metrics=self._zero_metrics(), info=info)

    def step(self, state: State, action: jax.Array) -> State:
        """One policy step of one env with the auto-reset (vmap for batches; ``batch_step``
        does the same for a batch, faster)."""
        nxt, reset_in = self._advance(state, action)
        r_data, r_obs, r_info = self._reset_parts(*reset_in)
        done = nxt.done > 0
        data = nxt.pipeline_state
        data = data.replace(**_where(done, r_data, {k: getattr(data, k) for k in r_data}))
        return nxt.replace(pipeline_state=data, obs=_where(done, r_obs, nxt.obs),
                           info=_where(done, r_info, nxt.info))

    def batch_step(self, states: State, actions: jax.Array,
                   reset_slots: Optional[int] = None) -> State:
        """``jax.vmap(step)`` for a batch [N], with the resets computed only where needed.

        Under vmap, ``step`` draws a new episode (vectors, the morphology edit with its derived
        constants, factors, command, obs) for EVERY env on every step and keeps it where done.
        Here new episodes are drawn in a ``lax.while_loop`` over the pending done envs, K =
        ``reset_slots`` (default max(1, N // 32)) at a time: each pass gathers up to K done envs
        (``jnp.nonzero(pending, size=K)``), draws their episodes and scatters them into the
        carried batch (in place). No env done -> no pass; the loop body is compiled once. Each
        env's new episode comes from its own key, so the result equals ``jax.vmap(step)``.
        """
        n = actions.shape[0]
        # a pass costs K resets however few envs are done: N // 32 (8 at 256 envs) is about the
        # done count of a step with random actions (3-10 at 256 envs, Go1, std 0.5); measured
        # at 256 envs: K = 8 4,406 env steps/s, K = 32 4,350, K = 2 4,274 (more passes)
        k = max(1, n // 32) if reset_slots is None else max(1, min(int(reset_slots), n))
        nxt, (keys, rngs, prev_bins, timeouts) = jax.vmap(self._advance)(states, actions)
        data = nxt.pipeline_state
        names = ("qpos", "qvel", "ctrl", "act", "qacc_warmstart", "time")

        def body(c):
            pending, dfields, obs, info = c
            idx = jnp.nonzero(pending, size=k, fill_value=n)[0]
            g = jnp.minimum(idx, n - 1)
            r_data, r_obs, r_info = jax.vmap(self._reset_parts)(
                keys[g], rngs[g], prev_bins[g], timeouts[g])
            put = lambda a, b: jax.tree.map(  # noqa: E731
                lambda x, y: x.at[idx].set(y, mode="drop"), a, b)
            return (pending.at[idx].set(False, mode="drop"), put(dfields, r_data),
                    put(obs, r_obs), put(info, r_info))

        carry = (nxt.done > 0, {k_: getattr(data, k_) for k_ in names}, nxt.obs, nxt.info)
        _, dfields, obs, info = jax.lax.while_loop(lambda c: jnp.any(c[0]), body, carry)
        return nxt.replace(pipeline_state=data.replace(**dfields), obs=obs, info=info)

    def _advance(self, state: State, action: jax.Array):
        """Physics, observations, rewards and termination of one env's step, WITHOUT the reset:
        (the continuing State with reward/done/metrics, the inputs of ``_reset_parts``)."""
        cfg = self.cfg
        info = state.info
        rng, k_reset, k_obs, k_cmd = jax.random.split(info["rng"], 4)
        sys = self._system(info)
        data = state.pipeline_state
        if self.push_steps > 0:
            k_obs, dv = self._push(info["step"], k_obs)
            data = data.replace(qvel=data.qvel.at[0:2].add(dv))
        ctrl_vec = info["ctrl"]
        a = jnp.clip(action.astype(jnp.float32), -cfg.clip_actions, cfg.clip_actions)
        if self.action_filter < 1.0:  # the low-pass: the applied action (config.action_filter)
            a = self.action_filter * a + (1.0 - self.action_filter) * info["last_action"]
        scale = ctrl_vec[2] * (1.0 + HIP_MASK * (ctrl_vec[3] - 1.0))
        q_default = self.default_pose(info["factors"])
        target = q_default + scale * a
        # action latency: the previous target holds for the first `hold` physics steps
        prev_target = q_default + scale * info["last_action"]
        hold = faclib.latency_substeps(info["factors"]["latency"], cfg.sim_dt)

        legs = np.asarray(self.leg_dofs)

        def substep(i, d):
            s_i = sys
            if self.friction_damping:
                # dry friction mu as implicit damping mu / max(|qdot|, delta) (config.py)
                extra = sys.dof_frictionloss[legs] / jnp.maximum(jnp.abs(d.qvel[legs]),
                                                                 self.friction_delta)
                s_i = sys.replace(dof_damping=sys.dof_damping.at[legs].add(extra))
            if self.terrain_on:
                s_i = self._ground_under_feet(s_i, d, info)
            return mjx.step(s_i, d.replace(ctrl=jnp.where(i < hold, prev_target, target)))

        data = jax.lax.fori_loop(0, cfg.decimation, substep, data)

        qpos, qvel = data.qpos, data.qvel
        bad = ~(jnp.all(jnp.isfinite(qpos)) & jnp.all(jnp.isfinite(qvel)))
        # sanitised physics quantities (the broken env is reset below; nothing leaks)
        qpos_s = jnp.where(bad, state.pipeline_state.qpos, qpos)
        qvel_s = jnp.where(bad, 0.0, qvel)
        tau = jnp.where(bad, 0.0, data.actuator_force)
        f_feet = jnp.where(bad, 0.0, contacts.foot_forces(data, self.foot_layout, self.pyramidal))
        f_feet = jnp.nan_to_num(f_feet)
        v_base, w_base, gravity = self._base_state(qpos_s, qvel_s, info.get("gravity_dir"))
        q, qd = qpos_s[7:19], qvel_s[6:18]
        height = qpos_s[2]

        # feet contact / air time (legged_gym _reward_feet_air_time)
        contact = f_feet[:, 2] > cfg.rewards.contact_force_threshold
        contact_filt = contact | info["last_contact"]
        first_contact = (info["feet_air_time"] > 0.0) & contact_filt
        air_time = info["feet_air_time"] + self.dt

        # termination
        geom_size = sys.geom_size
        body_touch = contacts.geoms_below_floor(data, geom_size, self.term_geoms, self.term_types)
        # tilt against the floor's normal (world z; on a ramp not the gravity's direction)
        quat = qpos_s[3:7]
        up_z = 1.0 - 2.0 * (quat[1] ** 2 + quat[2] ** 2)  # R[2, 2] of the unit quaternion
        tilt_bad = up_z < np.cos(cfg.termination.max_tilt)
        low = height < cfg.termination.min_base_height
        terminated = (jnp.any(body_touch) | tilt_bad | low) & ~bad
        step_i = info["step"] + 1
        timeout = (step_i >= self.episode_steps) & ~terminated & ~bad
        done = terminated | timeout | bad

        # rewards
        lo, hi = rw.soft_limits(sys.jnt_range[np.asarray(self.joint_ids), 0],
                                sys.jnt_range[np.asarray(self.joint_ids), 1],
                                cfg.rewards.soft_dof_pos_limit)
        tau_max = sys.actuator_forcerange[np.asarray(self.actuators), 1] * \
            cfg.rewards.soft_torque_limit
        coll = contacts.geoms_below_floor(data, geom_size, self.coll_geoms, self.coll_types)
        # gait clock: the phase of this step's action; foot heights (lowest sphere point)
        phase = info["gait_phase"]
        if self.gait_on:
            fg = np.asarray(self.foot_geoms)
            foot_z = data.geom_xpos[fg, 2] - geom_size[fg, 0]
            if self.terrain_on:  # above the ground under the foot
                foot_z = foot_z - self._ground(data.geom_xpos[fg, :2], info)[0]
            foot_z = jnp.where(bad, 0.0, foot_z)
            foot_z_target = self._foot_targets(phase, info["command"])
        else:
            foot_z = foot_z_target = jnp.zeros(4, jnp.float32)
        next_phase = jnp.mod(phase + float(cfg.gait.frequency) * self.dt, 1.0)
        heading_err = jnp.where(bad, 0.0, rw.heading_error_update(
            info["heading_error"], w_base[2], info["command"][2], self.dt,
            float(cfg.rewards.heading_clip)))
        drift_err = jnp.where(bad, 0.0, rw.drift_error_update(
            info["drift_error"], v_base[:2], info["command"][:2], self.dt,
            float(cfg.rewards.drift_clip)))
        quant = dict(
            v_base=v_base, w_base=w_base, gravity=gravity, cmd=info["command"], height=height,
            height_target=info["height_target"], tau=tau, qdot=qd, last_qdot=info["last_qvel"],
            q=q, q_default=q_default, q_low=lo, q_high=hi, qdot_max=self.qdot_max,
            tau_max=tau_max, action=a, last_action=info["last_action"], air_time=air_time,
            first_contact=first_contact.astype(jnp.float32), foot_forces=f_feet,
            collision_contact=coll & ~bad, reset=terminated | timeout, timeout=timeout,
            foot_z=foot_z, foot_z_target=foot_z_target, heading_error=heading_err,
            drift_error=drift_err)
        terms = rw.all_terms(quant, self.reward_params, self.active_terms)
        reward, scaled = rw.combine(terms, self.reward_scales, self.dt, cfg.rewards.only_positive,
                                    float(cfg.rewards.negative_sigma))
        reward = jnp.where(bad, 0.0, reward)
        scaled = {k: jnp.where(bad, 0.0, v) for k, v in scaled.items()}
        ep_sums = {k: info["ep_sums"][k] + scaled[k] for k in rw.TERMS}
        ep_sums["raw_lin"] = info["ep_sums"]["raw_lin"] + jnp.where(
            bad, 0.0, terms["tracking_lin_vel"])
        ep_sums["raw_ang"] = info["ep_sums"]["raw_ang"] + jnp.where(
            bad, 0.0, terms["tracking_ang_vel"])

        # continuing branch: command resampling, obs, carries
        command, bin_id = info["command"], info["bin_id"]
        # a command segment ends here (command.resample_s; never in a stand-still episode):
        # the env draws the next command from its own sampler, a learner with a curriculum
        # replaces it by the curriculum's (info['resample'], set_commands)
        boundary = jnp.bool_(False)
        if self.resample_steps > 0:
            new_cmd, new_bin = self.command_sampler(k_cmd)
            boundary = ((step_i % self.resample_steps) == 0) & (bin_id != STAND_BIN)
            command = jnp.where(boundary, jnp.asarray(new_cmd, jnp.float32), command)
            bin_id = jnp.where(boundary, jnp.asarray(new_bin, jnp.int32), bin_id)
        s, priv = self._obs(qpos_s, qvel_s, (v_base, w_base, gravity), command, a,
                            info["factors"], k_obs)
        obs = dict(state.obs)
        obs["state"] = s
        obs["history"] = obslib.history_push(state.obs["history"], s)
        obs["privileged"] = priv
        if self.gait_on:
            obs["clock"] = self._clock(next_phase)
        # the tracking sums are the command segment's: they restart with the next command
        cont_sums = dict(ep_sums)
        if self.resample_steps > 0:
            for k in ("raw_lin", "raw_ang"):
                cont_sums[k] = jnp.where(boundary, 0.0, ep_sums[k])
        cont_info = dict(info)
        cont_info.update(
            command=command, bin_id=bin_id, step=step_i, first=jnp.float32(0.0),
            truncation=jnp.float32(0.0), last_action=a, last_qvel=qd,
            feet_air_time=air_time * ~contact_filt, last_contact=contact, ep_sums=cont_sums,
            gait_phase=next_phase, heading_error=heading_err, drift_error=drift_err, rng=rng,
            # the bin of the command segment this step ended (read where one ended)
            episode_bin_id=info["bin_id"])
        if self.resample_steps > 0:
            cont_info["resample"] = boundary.astype(jnp.float32)

        n = step_i.astype(jnp.float32)
        dn = done.astype(jnp.float32)
        # fall-aware normaliser: the full length the ending segment was to have (the episode's
        # without resampling; with it, resample_steps, or what the episode had left)
        ep_len = jnp.float32(self.episode_steps)
        if self.resample_steps > 0:
            seg_start = ((step_i - 1) // self.resample_steps) * self.resample_steps
            seg_len = jnp.minimum(self.resample_steps, self.episode_steps - seg_start)
            ep_len = jnp.where(info["bin_id"] == STAND_BIN, ep_len, seg_len.astype(jnp.float32))
            dn_seg = jnp.maximum(dn, boundary.astype(jnp.float32))
        else:
            dn_seg = dn
        metrics = {k: v for k, v in scaled.items()}
        metrics.update({f"ep_{k}": dn * ep_sums[k] for k in rw.TERMS})
        metrics.update(
            # fall-aware: normalised by the full episode (segment) length, not its own; given
            # where an episode or, with command.resample_s, a command segment ended
            r_lin=dn_seg * ep_sums["raw_lin"] / ep_len, r_ang=dn_seg * ep_sums["raw_ang"] / ep_len,
            nan_resets=bad.astype(jnp.float32), terminated=terminated.astype(jnp.float32),
            episode_length=dn * n,
            # per-step kinematics for logging (body-frame base velocity vs the command)
            forward_speed=v_base[0], cmd_vx=info["command"][0],
            lin_vel_error=jnp.linalg.norm(v_base[:2] - info["command"][:2]),
            ang_vel_error=jnp.abs(w_base[2] - info["command"][2]),
            heading_error=jnp.abs(heading_err), drift_error=jnp.linalg.norm(drift_err))
        nxt = State(pipeline_state=data, obs=obs, reward=reward.astype(jnp.float32), done=dn,
                    metrics=metrics, info=cont_info)
        return nxt, (k_reset, rng, info["bin_id"], timeout)

    def _push(self, step, k_obs):
        """(the observation key left, the base's world xy velocity change [2]) of a step with
        episode step count ``step``: a uniform draw in +-push.max_vel_xy where ``step`` is a
        positive multiple of the push interval, else 0. The draw comes from a split of the
        observation key (only with pushes on: without them the key stream is unchanged)."""
        k_obs, k_push = jax.random.split(k_obs)
        vmax = float(self.cfg.push.max_vel_xy)
        dv = jax.random.uniform(k_push, (2,), minval=-vmax, maxval=vmax)
        do = (step > 0) & (step % self.push_steps == 0)
        return k_obs, jnp.where(do, dv, 0.0)

    def push_velocity(self, info) -> jax.Array:
        """The xy velocity change (m/s, world frame) the next ``step`` of the env with this
        ``State.info`` applies before its physics (zeros without pushes), for references."""
        if self.push_steps == 0:
            return jnp.zeros(2, jnp.float32)
        _, _, k_obs, _ = jax.random.split(info["rng"], 4)
        return self._push(info["step"], k_obs)[1]

    def set_commands(self, state: State, commands, bin_ids, mask) -> State:
        """Replace the command (and bin id) of this env where ``mask``, except in a
        stand-still episode (bin id ``STAND_BIN``, ``command.zero_prob``); per env (vmap it).

        Updates the command slot of ``obs['state']`` and of the history: every history entry
        if the env just started an episode (``info['first']``; the history is then copies of
        the first observation), else only the newest one.
        """
        info = dict(state.info)
        # a stand-still episode (command.zero_prob) keeps its zero command
        mask = jnp.asarray(mask, bool) & (info["bin_id"] != STAND_BIN)
        commands = jnp.asarray(commands, jnp.float32)
        info["command"] = jnp.where(mask, commands, info["command"])
        info["bin_id"] = jnp.where(mask, jnp.asarray(bin_ids, jnp.int32), info["bin_id"])
        sl = obslib.STATE_LAYOUT["command"]
        scaled = commands * jnp.asarray(self.cfg.obs.command_scale, jnp.float32)
        obs = dict(state.obs)
        s = obs["state"]
        obs["state"] = jnp.where(mask, s.at[sl].set(scaled), s)
        hist = obs["history"]
        all_rows = hist.at[:, sl].set(scaled)
        last_row = hist.at[-1, sl].set(scaled)
        obs["history"] = jnp.where(mask, jnp.where(info["first"] > 0, all_rows, last_row), hist)
        return state.replace(obs=obs, info=info)
