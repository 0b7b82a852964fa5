"""Configuration of the joystick env (an ml_collections ConfigDict) and its validation.

Every figure is the paper's where it gives one (mcarl_paper.tex "Episode Design", reward table,
Table 1 via the systems' range presets) and otherwise cited to walk-these-ways (WTW,
Improbable-AI/walk-these-ways go1_gym/envs/go1/go1_config.py and go1_gym/envs/base/
legged_robot_config.py) or legged_gym (LG, leggedrobotics/legged_gym legged_gym/envs/base/
legged_robot_config.py). ``validate`` raises a ValueError naming the field before anything is
compiled.
"""
from __future__ import annotations

import math

import ml_collections

from mcarl.envs import rewards as rw
from mcarl.systems.specs import ROBOTS  # the one robot list (one spec record each)

MORPH_MODES = ("random", "fixed")
PRESETS = ("paper", "span")
COLLISIONS = ("feet", "all")
FRICTIONLOSS_MODELS = ("rows", "damping")

# Reward scales (per second; the env multiplies by the policy dt = 0.02 s, as LG does).
REWARD_SCALES = {
    "tracking_lin_vel": 3.0,       # paper (the "3 *" of the formula is this weight, not extra)
    "tracking_ang_vel": 3.0,       # paper
    "feet_air_time": 1.0,          # WTW legged_robot_config reward_scales (= LG)
    "energy": 0.0,                 # WTW legged_robot_config reward_scales
    "energy_efficiency": -1e-7,    # paper (weight 1e-7; the formula's minus sign is here)
    "lin_vel_z": -2.0,             # WTW legged_robot_config (= LG)
    "ang_vel_xy": -0.05,           # WTW legged_robot_config (= LG)
    "orientation": -5.0,           # WTW go1_config
    "base_height": -30.0,          # WTW go1_config
    "torques": -1e-4,              # WTW go1_config
    "dof_vel": 0.0,                # WTW legged_robot_config (= LG)
    "dof_acc": -2.5e-7,            # WTW legged_robot_config (= LG)
    "action_rate": -0.2,           # paper (weight 0.2; a penalty)
    "collision": -1.0,             # WTW legged_robot_config (= LG)
    "termination": 0.0,            # WTW legged_robot_config (= LG)
    "survival": 0.0,               # WTW legged_robot_config
    "dof_pos_limits": -10.0,       # WTW go1_config
    "dof_vel_limits": 0.0,         # not in WTW/LG scale lists (function exists): off
    "torque_limits": 0.0,          # not in WTW/LG scale lists (function exists): off
    "stand_still": 0.0,            # WTW legged_robot_config (= LG)
    "stumble": 0.0,                # WTW legged_robot_config feet_stumble (= LG)
    "feet_contact_forces": 0.0,    # WTW legged_robot_config
    "feet_phase": 0.0,             # not in the paper: gait-clock foot-height tracking (c.gait)
    "heading": 0.0,                # not in the paper: integrated yaw-rate error (rewards.heading)
    "drift": 0.0,                  # not in the paper: integrated xy velocity error (rewards.drift)
    "feet_phase_error": 0.0,       # not in the paper: 1 - feet_phase, the gait score as a cost
    "tracking_lin_vel_fine": 0.0,  # not in the paper: the tracking kernels at a small sigma
    "tracking_ang_vel_fine": 0.0,  # (rewards.tracking_sigma_fine; rewards.py "Fine tracking")
}
assert set(REWARD_SCALES) == set(rw.TERMS)


def default_config() -> ml_collections.ConfigDict:
    """The env config with the paper's / cited defaults."""
    c = ml_collections.ConfigDict()
    # Robot and morphology.
    c.robot = "go1"                  # base robot (random mode) or the robot simulated (fixed mode)
    c.morph_mode = "random"          # "random": new morph+ctrl vector per env per episode
    c.morph_preset = "paper"         # systems range preset for sampling and normalisation
    # "feet": only feet collide (MJX-friendly; playground feetonly) -- training; the trunk /
    # thigh termination and thigh / calf penalty are geometric tests (contacts.py), so they act
    # without contacts. "all": trunk, hips, thighs and calves collide too (evaluation).
    c.collisions = "feet"
    # joint dry friction of the spec (vendor-grade joint model) in the MJCF: MJX then solves 12
    # friction-loss rows per env (bench/env_throughput.py measures the cost); False = the
    # frictionless joints of the URDFs (the factors' frictionloss scale then does nothing)
    c.frictionloss = True
    # How MJX simulates that dry friction mu (N m). "rows": MuJoCo's frictionloss constraint rows
    # (the reference; the MuJoCo C evaluation and sim2sim always use them). "damping": no rows;
    # before every physics step each leg dof's damping gets mu / max(|qdot|, frictionloss_delta)
    # added, which MuJoCo's Euler integrator applies implicitly, so the joint feels
    # -mu qdot' / max(|qdot|, delta) ~ -mu sign(qdot) when moving and a stiff damper near rest
    # (stable at any stiffness). bench/env_throughput.py measures both speeds; on PD-driven leg
    # motions in MuJoCo C (bench/friction_model.py) its joint angles stay 0.2-5 mrad RMS from
    # the rows' (leaving the friction out: 4-12 mrad; Mini Cheetah standing 20 against 34).
    # Opt-in (docs/results_notes.md).
    c.frictionloss_model = "rows"
    c.frictionloss_delta = 0.1       # rad/s, "damping" only
    # Timing (paper "Episode Design": 20 s, dt 0.005; WTW go1_config decimation 4 -> 50 Hz).
    c.sim_dt = 0.005
    c.decimation = 4
    c.episode_length_s = 20.0
    # Observation.
    c.history_len = 30
    c.obs = ml_collections.ConfigDict()
    c.obs.lin_vel_scale = 2.0        # LG obs_scales.lin_vel (the teacher's privileged velocity)
    c.obs.ang_vel_scale = 0.25       # LG/WTW obs_scales.ang_vel
    c.obs.dof_pos_scale = 1.0        # LG/WTW obs_scales.dof_pos
    c.obs.dof_vel_scale = 0.05       # LG/WTW obs_scales.dof_vel
    c.obs.command_scale = (2.0, 2.0, 0.25)  # LG commands_scale = (lin_vel, lin_vel, ang_vel)
    c.obs.add_noise = True           # LG noise.add_noise
    c.obs.noise_level = 1.0          # LG noise.noise_level
    c.obs.noise_ang_vel = 0.2        # LG noise_scales (uniform +-, times the obs scale)
    c.obs.noise_gravity = 0.05
    c.obs.noise_dof_pos = 0.01
    c.obs.noise_dof_vel = 1.5
    c.obs.clip = 100.0               # LG normalization.clip_observations
    # Actions.
    c.clip_actions = 100.0           # LG normalization.clip_actions
    # first-order low-pass on the actions the PD targets are made of (joystick.py "Step"):
    # applied = action_filter * clip(action) + (1 - action_filter) * the previous applied
    # action (0 at an episode start: the default pose); the actor's "last action" input, the
    # action terms of the reward, the latency's held target, sim2sim and the deployed
    # controller all use the applied action. 1 = off (legged_gym, walk-these-ways). At the
    # 50 Hz policy step 0.5 puts the -3 dB point at 5.8 Hz and passes 1/3 of a 25 Hz
    # alternation, 0.3 at 2.9 Hz and 0.18. Opt-in: it acts on Mini Cheetah's 10-25 Hz gait
    # (docs/results_notes.md).
    c.action_filter = 1.0
    # Commands (vx, vy, wz) of the shipped uniform sampler; LG commands.ranges.
    c.command = ml_collections.ConfigDict()
    c.command.low = (-1.0, -1.0, -1.0)
    c.command.high = (1.0, 1.0, 1.0)
    c.command.bins = (1, 1, 1)       # uniform sampler's bin grid (bin_id = ravelled cell index)
    # mid-episode resampling period (s); 0 = off (the paper: one command per episode). With a
    # curriculum each segment is a curriculum event and gets the curriculum's next command
    # (walk-these-ways' resampling_time, 10 s in its go1_config; joystick.py "Done and reset")
    c.command.resample_s = 0.0
    # probability that an episode's command is (0, 0, 0): stand still (mujoco_playground's Go1
    # joystick draws a zero command with probability 0.1). Such an episode has bin id -1: the
    # curriculum neither sets its command nor scores it. 0 = off (the paper's sampling).
    c.command.zero_prob = 0.0
    # Env factors (the teacher's privileged input), WTW go1_config domain_rand ranges; the
    # joint model (issue 10) as scales of the MJCF's vendor-grade values (specs.py).
    c.factors = ml_collections.ConfigDict()
    c.factors.randomize = True       # False: nominal factors (friction 1, e 0, 0 kg, 0 m, 1)
    c.factors.friction = (0.05, 4.5)
    c.factors.restitution = (0.0, 0.5)      # WTW [0, 1]; narrowed for MuJoCo (factors.py)
    c.factors.payload = (-1.0, 3.0)          # kg added to the trunk
    c.factors.com_displacement = (-0.1, 0.1)  # m, trunk COM shift per axis
    c.factors.motor_strength = (0.9, 1.1)    # per-joint factor on the actuator gains
    # joint damping x[0, 2] of the vendor 1-2 N m s/rad (0: URDF / Isaac Gym joints, 2x: 4 on
    # the knee); dry friction x[0, 2] of 0.2 N m; armature x[0.3, 2.5] of 0.01 kg m^2 (0.003
    # is below J*N^2 = 0.004 for N = 6; lower leaves the explicit Kd term of the calf,
    # I ~ 1e-3, near Euler's stability bound at dt 0.005; 2.5x = 0.025 covers the grid's x2.5).
    c.factors.damping = (0.0, 2.0)
    # the fraction of episodes with undamped joints (damping scales 0, as Mini Cheetah's model:
    # 0.01 N m s/rad); 0 = the uniform draw alone (factors.sample)
    c.factors.damping_zero_prob = 0.0
    c.factors.frictionloss = (0.0, 2.0)
    c.factors.armature = (0.3, 2.5)
    # action latency (s): the previous PD target is held for round(latency / sim_dt) physics
    # steps of each policy step; 0-20 ms (one policy step; walk-these-ways lag_timesteps 6 x
    # 5 ms at most in its actuator-net setup, WTW_CFG).
    c.factors.latency = (0.0, 0.02)
    # foot-contact softness: 0 = MuJoCo's default solimp (the generated models), 1 = the soft
    # vendor-grade foot of menagerie's Unitree models (factors.py); the whole range
    c.factors.contact_softness = (0.0, 1.0)
    # The body the morphology vector does not describe (factors.py), off (a point) by default;
    # a randomised one joins the privileged vector. Ranges that cover the four robots' own
    # models against the edit of Go1's (bench/body_gap.py): trunk inertia x(0.8, 1.25) per
    # axis, leg-link inertia x(0.5, 2.0), leg-link COM shift +-0.04 m, default pose (front
    # thigh, rear thigh, calf) +-0.2 rad.
    c.factors.trunk_inertia = (1.0, 1.0)
    c.factors.leg_inertia = (1.0, 1.0)
    c.factors.leg_com = (0.0, 0.0)
    c.factors.default_pose = (0.0, 0.0)
    # Pushes (not in the paper; off in the env's and the paper scale's defaults, on at the CPU
    # run scales, mcarl/config.py: _cpu_pushes): every `interval_s` of an episode the base's
    # world-frame horizontal velocity gets a uniform random change in [-max_vel_xy, max_vel_xy]
    # per axis. legged_gym (LeggedRobotCfg.domain_rand: push_robots True, push_interval_s 15,
    # max_push_vel_xy 1.0) *sets* the velocity to such a draw; adding it keeps the gait's own
    # motion, as bench/robustness.py's push cells (sim2sim.Push) do. 0 = off.
    c.push = ml_collections.ConfigDict()
    c.push.interval_s = 0.0
    c.push.max_vel_xy = 1.0          # m/s per axis (legged_gym max_push_vel_xy)
    # Uneven ground (not in the paper, off by default; mcarl/envs/terrain.py): each episode
    # walks on its own random height lattice (heights uniform in +-a on a `spacing` m grid,
    # linear between the points as MuJoCo's height field, flat around the start), a drawn
    # uniformly in [0, amplitude] per episode. MJX does not collide with the lattice itself:
    # before every physics step each foot's floor plane (to_mjcf foot_floors) is moved to the
    # ground's triangle under that foot, so a foot sphere meets the height field's surface at
    # the cost of the flat floor (a height field in MJX: bench/env_throughput.py). Only the
    # feet feel the ground; the trunk / hip termination, the collision penalty and the base
    # height read z = 0. The policies stay blind to it (no height scan, nothing privileged).
    # legged_gym's rough terrain: +-5 cm on a 0.2 m grid (random_uniform_terrain).
    c.terrain = ml_collections.ConfigDict()
    c.terrain.amplitude = 0.0        # m; 0 = the flat floor
    c.terrain.spacing = 0.2          # m between lattice points
    c.terrain.flat_half_width = 0.5  # m: lattice points within it of the start are at 0
    #                                  (>= 0.3: the four robots' standing feet lie within it)
    # Ramps (not in the paper, off by default): each episode a ramp angle uniform in
    # [0, slope] deg rising towards a direction uniform over 360 deg, made by turning gravity
    # (the floor stays level; envs/joystick.py). legged_gym's slope terrain reaches 0.4 rad
    # (23 deg) at the top of its curriculum.
    c.terrain.slope = 0.0            # deg; 0 = no ramp
    # Initial state.
    c.init = ml_collections.ConfigDict()
    c.init.joint_noise = 0.05        # rad, uniform +- around the default pose
    c.init.base_vel_noise = 0.0      # m/s and rad/s, uniform +- on the base velocities
    # Termination (our choices; LG terminates on base contact only).
    c.termination = ml_collections.ConfigDict()
    # lowest geom point below the floor; trunk / hip contact ends the episode, thigh / calf
    # contact is penalised (rewards.collision_bodies), as the paper's collision term
    c.termination.contact_bodies = ("trunk", "hip")
    c.termination.max_tilt = 1.0     # rad between the base z axis and the world z axis
    c.termination.min_base_height = 0.12  # m
    # Gait clock (not in the paper; off by default). With frequency > 0 the env keeps a phase
    # phi advancing at `frequency` Hz, observes each foot's clock sin(2 pi (phi + offset_i))
    # (obs['clock'], 4; walk-these-ways' clock_inputs) and scores the feet_phase reward term:
    # exp(-sum_i (z_i - z*_i)^2 / sigma), z_i the foot's lowest point above the floor, z*_i a
    # half-sine of height swing_height over the foot's swing phase (phase >= duty) while a
    # command is given, 0 otherwise. Offsets (FR, FL, RR, RL) 0, 0.5, 0.5, 0 are a trot.
    c.gait = ml_collections.ConfigDict()
    c.gait.frequency = 0.0           # Hz; 0 = no clock (the paper's observation set)
    c.gait.offsets = (0.0, 0.5, 0.5, 0.0)
    c.gait.duty = 0.5                # stance fraction of the cycle
    c.gait.swing_height = 0.08       # m (walk-these-ways footswing_height nominal 0.08-0.09)
    c.gait.sigma = 0.01              # m^2
    # Rewards.
    c.rewards = ml_collections.ConfigDict()
    c.rewards.scales = ml_collections.ConfigDict(dict(REWARD_SCALES))
    c.rewards.tracking_sigma = 0.25          # LG/WTW rewards.tracking_sigma
    c.rewards.tracking_sigma_fine = 0.02     # the *_fine tracking terms (not in the paper)
    c.rewards.only_positive = True           # LG/WTW rewards.only_positive_rewards
    # > 0: WTW's only_positive_rewards_ji22_style instead, (sum of the positive scaled terms) x
    # exp((sum of the negative ones) / negative_sigma) (WTW scripts/train.py: 0.02;
    # rewards.combine); 0: the plain sum (clipped at 0 with only_positive)
    c.rewards.negative_sigma = 0.0
    c.rewards.soft_dof_pos_limit = 0.9       # WTW go1_config
    c.rewards.soft_dof_vel_limit = 1.0       # LG/WTW
    c.rewards.soft_torque_limit = 1.0        # LG/WTW
    c.rewards.dof_vel_max = (30.1, 30.1, 20.06)  # rad/s hip/thigh/calf, Go1 URDF (robots.md)
    c.rewards.base_height_target = -1.0      # m; < 0: the standing height of each morphology
    c.rewards.max_contact_force = 100.0      # LG/WTW rewards.max_contact_force (N)
    c.rewards.feet_air_time_target = 0.5     # LG _reward_feet_air_time (s)
    c.rewards.min_command = 0.1              # LG command gate for air time (||v_xy||, m/s) and
    #                                          stand still / the gait clock (also |w_z|, rad/s)
    c.rewards.energy_eps = 1e-3              # m; paper gives no value
    c.rewards.contact_force_threshold = 1.0  # N, LG foot contact test (F_z > 1)
    c.rewards.collision_bodies = ("thigh", "calf")  # WTW go1_config penalize_contacts_on
    # heading term (rewards.heading): exp(-e^2 / heading_sigma) of the integrated yaw-rate error
    # e, clipped at +-heading_clip. 0.05 rad^2: 0.56 at 10 deg (the issue-10 heading target
    # over 8 s), 0.95 at 3 deg; its gradient peaks at 9 deg. Our choice, no source. Tried once
    # with `drift`, both at scale 2.0 on the quickstart (runs/qs10, docs/results_notes.md): the
    # policy stopped following the command (0.16-0.41 m/s at every command, 16-36 deg of
    # heading change at zero command); neither the teacher nor the student observes the
    # integrated errors, so the terms are rewards of a state no input shows. Off by default.
    c.rewards.heading_sigma = 0.05           # rad^2
    c.rewards.heading_clip = 0.5             # rad
    # drift term (rewards.drift): the same for the body-frame xy velocity error (m): 0.05 m^2
    # is 0.82 at 10 cm of creep or sideways drift, 0.04 at the 0.4 m a 0.05 m/s bias gives in
    # 8 s. Our choice, no source.
    c.rewards.drift_sigma = 0.05             # m^2
    c.rewards.drift_clip = 0.5               # m, per component
    return c


def _number(name, v, *, low=-math.inf, high=math.inf, low_open=False, high_open=False):
    """Raise ValueError naming ``name`` unless ``v`` is a finite real number in the domain.

    Comparisons alone let NaN through (``nan > 0`` and ``nan <= 0`` are both False) and
    ``inf > 0`` holds, so every numeric field is first checked to be a finite int/float.
    """
    lb = "(" if low_open or low == -math.inf else "["
    hb = ")" if high_open or high == math.inf else "]"
    domain = f"{lb}{low:g}, {high:g}{hb}"
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        where = "" if (low, high) == (-math.inf, math.inf) else f" in {domain}"
        raise ValueError(f"{name}: must be a finite number{where}, got {v!r}")
    if (v <= low if low_open else v < low) or (v >= high if high_open else v > high):
        raise ValueError(f"{name}: must be in {domain}, got {v!r}")


def _count(name, v):
    """An integer >= 1 (an integral float such as 4.0 is accepted, as before)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or \
            int(v) != v or v < 1:
        raise ValueError(f"{name}: must be an integer >= 1, got {v!r}")


def _flag(name, v):
    if not isinstance(v, bool):
        raise ValueError(f"{name}: must be a bool, got {v!r}")


def _range(c, name):
    lo, hi = c
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ValueError(f"{name}: bounds must be finite, got {c!r}")
    if lo > hi:
        raise ValueError(f"{name}: min {lo} > max {hi}")


def validate(c: ml_collections.ConfigDict) -> None:
    """Raise ValueError naming the offending field; called by the env before any compile."""
    if c.robot not in ROBOTS:
        raise ValueError(f"robot: unknown robot {c.robot!r}; allowed {ROBOTS}")
    if c.morph_mode not in MORPH_MODES:
        raise ValueError(f"morph_mode: {c.morph_mode!r}; allowed {MORPH_MODES}")
    if c.morph_preset not in PRESETS:
        raise ValueError(f"morph_preset: {c.morph_preset!r}; allowed {PRESETS}")
    _flag("frictionloss", c.frictionloss)
    if c.get("frictionloss_model", "rows") not in FRICTIONLOSS_MODELS:
        raise ValueError(f"frictionloss_model: {c.frictionloss_model!r}; allowed "
                         f"{FRICTIONLOSS_MODELS}")
    _number("frictionloss_delta", c.get("frictionloss_delta", 0.1), low=0, low_open=True)
    if c.collisions not in COLLISIONS:
        raise ValueError(f"collisions: {c.collisions!r}; allowed {COLLISIONS}")
    _number("sim_dt", c.sim_dt, low=0, low_open=True)
    _count("decimation", c.decimation)
    # at least one policy step (decimation * sim_dt) per episode
    _number("episode_length_s", c.episode_length_s, low=c.decimation * c.sim_dt)
    _count("history_len", c.history_len)
    if len(c.obs.command_scale) != 3:
        raise ValueError(f"obs.command_scale: need 3 values, got {c.obs.command_scale!r}")
    for i, v in enumerate(c.obs.command_scale):
        _number(f"obs.command_scale[{i}]", v, low=0, low_open=True)
    for f in ("lin_vel_scale", "ang_vel_scale", "dof_pos_scale", "dof_vel_scale", "clip"):
        _number(f"obs.{f}", c.obs[f], low=0, low_open=True)
    _flag("obs.add_noise", c.obs.add_noise)
    for f in ("noise_level", "noise_ang_vel", "noise_gravity", "noise_dof_pos", "noise_dof_vel"):
        _number(f"obs.{f}", c.obs[f], low=0)
    if not c.clip_actions > 0:  # +inf allowed: no clipping
        raise ValueError(f"clip_actions: must be > 0, got {c.clip_actions}")
    _number("action_filter", c.get("action_filter", 1.0), low=0, low_open=True, high=1.0)
    _number("push.interval_s", c.push.interval_s, low=0)
    if 0 < c.push.interval_s < c.decimation * c.sim_dt:
        raise ValueError(f"push.interval_s: must be 0 (off) or at least one policy step "
                         f"({c.decimation * c.sim_dt:g} s), got {c.push.interval_s}")
    _number("push.max_vel_xy", c.push.max_vel_xy, low=0)
    if "terrain" in c:  # (run configs written before it have none: the flat floor)
        _number("terrain.amplitude", c.terrain.amplitude, low=0, high=0.2)
        _number("terrain.spacing", c.terrain.spacing, low=0, low_open=True)
        # an episode's first step keeps the foot planes level (joystick._ground_under_feet):
        # the standing feet (at most ~0.2 m from the base in x, 0.15 in y) must be on the flat
        _number("terrain.flat_half_width", c.terrain.flat_half_width, low=0.3)
        _number("terrain.slope", c.terrain.get("slope", 0.0), low=0, high=30)
    for f in ("low", "high", "bins"):
        if len(c.command[f]) != 3:
            raise ValueError(f"command.{f}: need 3 values (vx, vy, wz), got {c.command[f]!r}")
    for i, ax in enumerate(("vx", "vy", "wz")):
        _range((c.command.low[i], c.command.high[i]), f"command.low/high[{ax}]")
        _count(f"command.bins[{ax}]", c.command.bins[i])
    g = c.gait
    if not (math.isfinite(g.frequency) and g.frequency >= 0):
        raise ValueError(f"gait.frequency: must be >= 0 Hz (0 = off), got {g.frequency!r}")
    if len(g.offsets) != 4 or not all(0.0 <= o < 1.0 for o in g.offsets):
        raise ValueError(f"gait.offsets: need 4 phase offsets in [0, 1) (FR, FL, RR, RL), got "
                         f"{g.offsets!r}")
    if not 0.0 < g.duty < 1.0:
        raise ValueError(f"gait.duty: must be in (0, 1), got {g.duty!r}")
    _number("gait.swing_height", g.swing_height, low=0)
    _number("gait.sigma", g.sigma, low=0, low_open=True)
    _number("command.resample_s", c.command.resample_s, low=0)  # 0 = off
    if 0 < c.command.resample_s < c.decimation * c.sim_dt:
        raise ValueError(f"command.resample_s: 0 (off) or at least one policy step "
                         f"({c.decimation * c.sim_dt:g} s), got {c.command.resample_s}")
    _number("command.zero_prob", c.command.get("zero_prob", 0.0), low=0, high=1)
    _flag("factors.randomize", c.factors.randomize)
    from mcarl.envs import factors as faclib
    for f in faclib.NAMES:
        if f not in c.factors:
            raise ValueError(f"factors.{f}: missing (every factor needs a (low, high) range)")
        _range(c.factors[f], f"factors.{f}")
    _number("factors.damping_zero_prob", c.factors.get("damping_zero_prob", 0.0), low=0,
            high=1)
    for f in ("damping", "frictionloss", "armature"):
        if c.factors[f][0] < 0:
            raise ValueError(f"factors.{f}: scales must be >= 0, got {c.factors[f]!r}")
    if c.factors.contact_softness[0] < 0 or c.factors.contact_softness[1] > 1:
        raise ValueError(f"factors.contact_softness: must lie in [0, 1], got "
                         f"{c.factors.contact_softness!r}")
    max_lat = c.decimation * c.sim_dt
    if c.factors.latency[0] < 0 or c.factors.latency[1] > max_lat + 1e-9:
        raise ValueError(f"factors.latency: must lie in [0, decimation * sim_dt = {max_lat}] s "
                         f"(one policy step), got {c.factors.latency!r}")
    if c.factors.friction[0] <= 0:
        raise ValueError(f"factors.friction: must be > 0, got {c.factors.friction!r}")
    if c.factors.restitution[0] < 0 or c.factors.restitution[1] > 1:
        raise ValueError(f"factors.restitution: must lie in [0, 1], got {c.factors.restitution!r}")
    for f in ("motor_strength", "trunk_inertia", "leg_inertia"):
        if c.factors[f][0] <= 0:
            raise ValueError(f"factors.{f}: must be > 0, got {c.factors[f]!r}")
    for f, bound in (("leg_com", 0.1), ("default_pose", 0.5)):
        if max(abs(c.factors[f][0]), abs(c.factors[f][1])) > bound:
            raise ValueError(f"factors.{f}: must lie in [-{bound}, {bound}], got {c.factors[f]!r}")
    _number("init.joint_noise", c.init.joint_noise, low=0)
    _number("init.base_vel_noise", c.init.base_vel_noise, low=0)
    allowed_bodies = ("trunk", "hip", "thigh", "calf")
    for f, bodies in (("termination.contact_bodies", c.termination.contact_bodies),
                      ("rewards.collision_bodies", c.rewards.collision_bodies)):
        for b in bodies:
            if b not in allowed_bodies:
                raise ValueError(f"{f}: unknown body {b!r}; allowed {allowed_bodies}")
    if not 0 < c.termination.max_tilt <= math.pi:
        raise ValueError(f"termination.max_tilt: must be in (0, pi], got {c.termination.max_tilt}")
    _number("termination.min_base_height", c.termination.min_base_height, low=0)
    unknown = set(c.rewards.scales.keys()) - set(rw.TERMS)
    if unknown:
        raise ValueError(f"rewards.scales: unknown terms {sorted(unknown)}; allowed {rw.TERMS}")
    missing = set(rw.TERMS) - set(c.rewards.scales.keys())
    if missing:
        raise ValueError(f"rewards.scales: missing terms {sorted(missing)}")
    for k, v in c.rewards.scales.items():
        _number(f"rewards.scales.{k}", v)  # any sign (penalties < 0), but finite
    _number("rewards.tracking_sigma", c.rewards.tracking_sigma, low=0, low_open=True)
    _number("rewards.tracking_sigma_fine", c.rewards.tracking_sigma_fine, low=0, low_open=True)
    _number("rewards.heading_sigma", c.rewards.heading_sigma, low=0, low_open=True)
    _number("rewards.heading_clip", c.rewards.heading_clip, low=0, low_open=True)
    _number("rewards.drift_sigma", c.rewards.drift_sigma, low=0, low_open=True)
    _number("rewards.drift_clip", c.rewards.drift_clip, low=0, low_open=True)
    _flag("rewards.only_positive", c.rewards.only_positive)
    _number("rewards.negative_sigma", c.rewards.negative_sigma, low=0)
    if c.rewards.negative_sigma > 0 and c.rewards.only_positive:
        raise ValueError(
            f"rewards.negative_sigma = {c.rewards.negative_sigma} (the ji22-style product, "
            "never negative) and rewards.only_positive = True (a clip of the plain sum) are two "
            "ways of combining the terms: set rewards.only_positive = False, or "
            "rewards.negative_sigma = 0")
    _number("rewards.base_height_target", c.rewards.base_height_target)  # < 0: per morphology
    _number("rewards.max_contact_force", c.rewards.max_contact_force, low=0, low_open=True)
    for f in ("feet_air_time_target", "min_command", "contact_force_threshold"):
        _number(f"rewards.{f}", c.rewards[f], low=0)
    for f in ("soft_dof_pos_limit", "soft_dof_vel_limit", "soft_torque_limit"):
        if not 0 < c.rewards[f] <= 1:
            raise ValueError(f"rewards.{f}: must be in (0, 1], got {c.rewards[f]}")
    if len(c.rewards.dof_vel_max) != 3:
        raise ValueError("rewards.dof_vel_max: need 3 values (hip, thigh, calf)")
    for i, v in enumerate(c.rewards.dof_vel_max):
        _number(f"rewards.dof_vel_max[{i}]", v, low=0, low_open=True)
    _number("rewards.energy_eps", c.rewards.energy_eps, low=0, low_open=True)
