"""The top-level experiment config: one ml_collections ConfigDict for env, networks, PPO,
curriculum and the run, built from a paper *variant* (P0-P5) and a *scale*.

    from mcarl import config as mc
    cfg = mc.make("p3", "quickstart")     # what configs/p3.py:quickstart returns
    mc.validate(cfg)                      # ValueError naming the field, before any compile
    env, curriculum, ppo_config, hparams = mc.build(cfg)

Variants (the paper's Table 3, "PPO Variants"):

======  =====================  =============================================================
name    inputs                 curriculum
======  =====================  =============================================================
p0      state                  HACL
p1      state + robot ID       "Non-History": the fixed-rule grid curriculum (walk-these-ways)
p2      state + morph          "Non-History": the fixed-rule grid curriculum
p3      state + morph          HACL                      (the paper's headline McARL)
p4      state + morph + ctrl   HACL
p5      state + ctrl           HACL
======  =====================  =============================================================

The paper does not say which non-history curriculum P1/P2 used; it names both the fixed-rule
(walk-these-ways) and the game-inspired (legged_gym) curricula as the ones HACL extends. We take
the fixed-rule grid, which shares HACL's bins; ``--config.curriculum.kind`` is not a safe override
(the kind's own section would be missing): pick the variant, or build with ``make(..., curriculum=)``.

Scales:

* ``quickstart``: CPU (2 cores), 3.6M steps, about 30 minutes end to end (train -> evaluate ->
  plot; 22-36 min measured on the 2-core machines used, runs/qs39, runs/qs19).
* ``long``: CPU, 512 envs and 16M steps (~3 h on 2 cores: 8.3 s per 12,288-step iteration, runs/long_p3).
* ``paper``: the paper's 4000 envs (4096 here: a power of two shards evenly) and 400M steps.

Fine-tuning (:func:`finetune`, ``configs/finetune.py``): a trained run's policy, normaliser and
curriculum carry (``run.init_from``, required) trained 1M more env steps with the actions
low-passed (``env.action_filter`` 0.5) and the integrated heading error rewarded.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Optional, Tuple

import ml_collections
from ml_collections.config_dict import placeholder

VARIANTS = {
    "p0": ("state", "hacl"),
    "p1": ("state+id", "grid"),
    "p2": ("state+morph", "grid"),
    "p3": ("state+morph", "hacl"),
    "p4": ("state+morph+ctrl", "hacl"),
    "p5": ("state+ctrl", "hacl"),
}
SCALES = ("quickstart", "long", "paper", "test")


def _ppo_section():
    from mcarl.ppo.config import HParams, PPOConfig

    c = ml_collections.ConfigDict()
    for f in dataclasses.fields(PPOConfig):
        # num_iterations is derived from total_env_steps (ppo_config), not a config field
        if f.name not in ("network", "num_iterations"):
            c[f.name] = f.default
    c.hparams = ml_collections.ConfigDict(
        {f.name: float(f.default) for f in dataclasses.fields(HParams)})
    return c


def _network_section():
    from mcarl.networks import NetworkConfig

    return ml_collections.ConfigDict(
        {f.name: f.default for f in dataclasses.fields(NetworkConfig)})


def _cpu_env(c: ml_collections.ConfigDict) -> None:
    """Env settings of the CPU scales: an easier start than the paper's, so a few million steps
    learn to walk.

    * morphology ranges: the "span" preset (the four robots' true vectors with a margin) instead
      of the paper's Table 1, whose degenerate ranges (calf-to-foot and hip-to-thigh lengths from
      0.0) make 30% of sampled robots fall within 2 s under their default PD (measured, zero
      action) against 4% with "span";
    * env factors narrowed to legged_gym-like ranges: friction [0.5, 1.25] (legged_gym
      friction_range), payload [-1, 2] kg, COM shift +-0.05 m (mujoco_playground's torso COM
      randomisation), restitution [0, 0.2]; walk-these-ways' wider ranges (friction down to 0.05,
      payload to +3 kg, COM +-0.1 m) topple 17% of Go1s with zero action within 2 s.
    """
    c.env.morph_preset = "span"
    c.env.factors.friction = (0.5, 1.25)
    c.env.factors.payload = (-1.0, 2.0)
    c.env.factors.com_displacement = (-0.05, 0.05)
    c.env.factors.restitution = (0.0, 0.2)
    # action rate: legged_gym / walk-these-ways' -0.01 instead of the paper's 0.2. With a std-1
    # exploration policy E||a_t - a_{t-1}||^2 = 24, so 0.2 costs 4.8 per second against at most
    # 6 of tracking reward: clipped at 0 (only_positive_rewards), most steps carried no signal,
    # and two 3M-step runs learned to stand still (r_lin flat at ~0.2).
    c.env.rewards.scales.action_rate = -0.01
    # A 3 Hz trot clock (obs['clock'] + the feet_phase foot-height reward, see envs/config.py)
    # and no legged_gym air-time term (its 0.5 s air-time target contradicts a 3 Hz trot's
    # 0.17 s swing). With the std cap below, a 1.84M-step run without the clock walked on
    # Go1 (1.08 m/s at a 1.0 m/s command) but fell in some low-speed transfer cells (Go2 at
    # 0.3 m/s, Mini Cheetah at 0.6 m/s: 100 %); with it, no falls on any of the four robots at
    # 0.3 / 0.6 / 1.0 m/s and 0.88-0.97 m/s at 1.0 m/s.
    c.env.gait.frequency = 3.0
    c.env.rewards.scales.feet_air_time = 0.0
    # feet_phase 4.0, not 1.0: walk-these-ways weighs its gait-shaping terms 4.0 each against
    # tracking_lin_vel 1.0 (go1_config tracking_contacts_shaped_force / _vel); at 1.0 the
    # foot-height score stayed at its standing value (0.54) through a quickstart (runs/qs6):
    # the policy never followed the clock. At 4.0 (runs/qs7) it followed it (0.65 and rising)
    # and fell in no MJX episode at 0.5-3.0 m/s on Go1, Go2 and A1 (qs6: 62 % on Go1 at 1.0).
    c.env.rewards.scales.feet_phase = 4.0
    # No stand-still episodes (env.command.zero_prob 0): runs/qs7 creeps forward at 0.2 m/s,
    # turning 16-28 deg in 8 s, when told to stand (a zero command is almost never trained:
    # HACL's lowest bin is [0, 0.3] m/s), but 10 % stand-still episodes (mujoco_playground's
    # Go1 joystick) did not cure it in a quickstart (runs/qs8: 0.11-0.13 m/s at zero command)
    # and tracked worse (0.56-0.70 m/s at 1.5 m/s on Go1 / Go2 / A1, qs7 0.88-0.93); one seed
    # each, so the field stays for longer runs to try. At the `long` scale it is on (below).
    c.env.command.zero_prob = 0.0


def _cpu_ppo(c: ml_collections.ConfigDict) -> None:
    """PPO settings of the CPU scales.

    * lr: starts at 3e-4 (mujoco_playground's Go1 joystick PPO lr) and follows the KL once per
      iteration (``lr_schedule="adaptive_iteration"``, target 0.01) instead of the paper's
      per-minibatch adaptive rule. With 256 envs a minibatch holds only 1536 samples; the
      per-minibatch rule (20 lr updates per iteration, x or / 1.5 each) oscillated and sat at
      its 1e-5 floor for most of a 3M-step run (measured: lr 1e-5 to 7.6e-5 at KL ~0.01 from
      iteration 2 on). A fixed 3e-4 kept KL at 0.01-0.025 early, but as the std cap below
      shrinks the same step moves the policy more: KL rose to 0.09-0.12 per iteration late in
      the quickstart (runs/qs4).
    * critic: reads stop_gradient of the encoder outputs (``network.critic_encoder_grad=False``;
      walk-these-ways back-propagates the value loss into its encoder, the paper scale keeps
      that). With shared gradients the value loss (coef 1.0) dominated the encoders and moved
      the policy (measured: KL ~0.01 per iteration even at lr 1e-5).
    """
    c.ppo.lr_schedule = "adaptive_iteration"
    c.ppo.hparams.learning_rate = 3e-4
    c.ppo.hparams.desired_kl = 0.01
    c.network.critic_encoder_grad = False
    # Teacher-student gap: with the paper's plain teacher-student training the actor only ever
    # sees the teacher latent e_t; a fixed-Go1 run that tracked 0.18 m/s in training fell in
    # 100 % of evaluation episodes on the student latent l_t. ROA (Fu et al. 2022): half the
    # envs act on l_t (rollout and loss) and MSE(e_t, sg(l_t)) is in the PPO loss; the same run
    # then tracks on the student path (-0.60 m/s at a -0.8 command, no falls).
    c.ppo.student_rollout_frac = 0.5
    c.ppo.hparams.latent_reg_coef = 0.2
    # Exploration-std cap 1.0 -> 0.2 over the run. With rsl_rl's free learned std (init 1.0,
    # entropy 0.01) the std *grew* (to 1.45 by 1M steps): the noise itself moved the robots
    # (training speed tracked the command) while the deterministic policy stood still at every
    # command in evaluation. A lower fixed start (0.5, entropy 0.003) found no gait at all in
    # 1.8M steps. Capped, the mean action learns the gait: 0.97 m/s on Go1 at a 1.0 m/s command.
    # The std is cap * sigmoid(raw) below the cap (ppo/train.py), so entropy_coef still acts.
    c.ppo.max_std = (1.0, 0.2)


def _cpu_curriculum(c: ml_collections.ConfigDict) -> None:
    """Command space of the CPU scales: forward first, no lateral commands.

    * vx: max box [0, 6] (forward only, up to the paper's forward maximum), initial box
      [0, 1.5], the commands the evaluation's targets use (0.5 / 1.0 / 1.5 m/s). With an initial
      [0, 1] and the fall-aware frontier (predicted and observed r_lin >= 0.8 in a bin) HACL
      opened no bin in a 3M-step quickstart (vx_max 0.9 throughout, runs/qs5): commands
      above 0.9 m/s were never trained (before that change the frontier reached 1.2 m/s at
      the end of runs/qs4, whose Go1 and Go2 fell in 69-100 % of episodes at 1.0-1.5 m/s).
      With an initial [0, 2.1] (1.5 m/s inside the box, runs/vxinit21, fric_rows' two seeds)
      both policies learned one command-blind gait: 0.3-0.5 m/s at every command from 0 to
      2 m/s on the four robots.
      With the paper's symmetric [-1, 1] start, HACL's rich-get-richer weights
      (w += 0.2 (r_lin + r_ang) / 2) amplified whichever direction was learned first: two
      1.8M-step runs learned to walk backward only (mean commanded vx -0.27 and -0.45 m/s at
      the end, standing still at +0.4 m/s), while the Table 3 evaluation commands forward
      speed. With a [-1, 6] box and the damped vendor-grade joints (issue 10) the frontier
      opened only the easy near-zero and backward bins: the mean commanded vx fell from 0.6 to
      0.02 m/s over a 3M-step run, and the policy practised standing.
    * vy: one bin in [-0.1, 0.1] (the paper gives no vy range; with legged_gym's [-1, 1] from
      the start a 3M-step random-morphology run learned no linear tracking at all).
    """
    cur = c.curriculum
    if "vx_max" in cur:
        cur.vx_max = (0.0, 6.0)
        cur.vx_init = (0.0, 1.5)
        cur.vy_max = (-0.1, 0.1)
        cur.vy_init = (-0.1, 0.1)
        cur.n_bins = (20, 1, 20)


def _cpu_pushes(c: ml_collections.ConfigDict) -> None:
    """Pushes during training at the CPU run scales (quickstart, long; not the paper's recipe,
    which has none, and not the test scale): every 10 s of an episode the base's horizontal
    velocity changes by up to 1 m/s per axis (legged_gym's push_robots: 15 s, 1.0 m/s; 10 s
    here so a 20 s episode sees one). Measured on the MuJoCo C robustness grid (entries that
    meet >= 85 % of 0.5 / 1.0 / 1.5 m/s with <= 5 % falls, of 228), three draws each of the
    quickstart recipe: without pushes 43 (qs7), 19 and 72 (the seed-0 rerun and seed 1 of
    session 10); with pushes 99, 81 (qs11, qs12) and 63 (seed 2). 8 of the 9 pairs favour
    pushes, and they fall less after a 1 m/s shove; the spread of the draws is as large as
    the gain (docs/results_notes.md)."""
    c.env.push.interval_s = 10.0
    c.env.push.max_vel_xy = 1.0


def _apply_scale(c: ml_collections.ConfigDict, scale: str) -> None:
    if scale in ("quickstart", "long", "test"):
        _cpu_env(c)
    if scale in ("quickstart", "long"):
        _cpu_pushes(c)
        # on 2 CPU cores MuJoCo C runs the evaluation sweep ~7x faster than MJX (no compile,
        # ~5x the throughput; bench/eval_time.py); where no episode falls the speeds agree
        # within 0.025 m/s (mcarl/evaluate.py, "Backends")
        c.eval.backend = "mujoco"
    if scale in ("quickstart", "long"):
        _cpu_curriculum(c)
    if scale in ("quickstart", "long"):
        _cpu_ppo(c)
    if scale == "paper":
        c.ppo.num_envs = 4096
        c.total_env_steps = 400_000_000
        c.run.checkpoint_every = 100
        c.run.log_every = 10
        c.eval.speeds = tuple(0.5 * i for i in range(13))  # 0.0 .. 6.0 m/s
    elif scale == "long":
        c.ppo.num_envs = 512
        # 1,303 iterations: 49 min on session 30's 2 cores (2.2 s an iteration, runs/long2),
        # ~3 h on session 14's (8.3 s an iteration, runs/long_p3)
        c.total_env_steps = 16_000_000
        c.network.actor_hidden = (256, 128, 64)
        c.network.critic_hidden = (256, 128, 64)
        c.run.checkpoint_every = 50
        c.run.log_every = 5
        c.eval.speeds = (0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0)
        # 10 % stand-still episodes (mujoco_playground's Go1 joystick). On long2's command and
        # key (runs/long_zero against runs/long2, docs/results_notes.md): at a zero command
        # |vx|, |vy| <= 0.01 m/s and 2-6 deg of heading in 8 s on all four robots (long2:
        # 0.07-0.40 m/s, Go1 18 deg, Mini Cheetah walking backward at 0.4 m/s), and the 28-cell
        # MuJoCo C grid met in 316 of 336 entries (long2 282; Mini Cheetah 66 of 84, long2 31).
        c.env.command.zero_prob = 0.1
    elif scale == "quickstart":
        c.ppo.num_envs = 256
        # 3.6M steps (586 iterations), not 3.0M: on the same two seeds (fric_rows' keys, one
        # num_seeds=2 program each) 3.6M met issue 10's targets in 104 / 118 of the 204 MuJoCo
        # C grid entries against 36 / 114, fell in 19 / 13 against 25 / 26, tracked 0.5-1.5 m/s
        # with a mean error of 0.09-0.11 on Go1 / Go2 / A1 against 0.23-0.27 and fell at none
        # of those commands on them (runs/qs36, docs/results_notes.md); the README command at
        # 3.6M (seed 0, runs/qs19) fell at none of them either (qs18 at 3.0M: all three at 1.5).
        # Its cost: 36 min end to end on 2 cores in session 28 (3.39 s an iteration), 21.9 min
        # on a fresh clone at f2742be (runs/qs39: 2.09 s an iteration, pip install included).
        c.total_env_steps = 3_600_000
        # smaller MLPs than the paper's [512, 256, 128]: ~2x cheaper updates on 2 CPU cores
        c.network.actor_hidden = (256, 128, 64)
        c.network.critic_hidden = (256, 128, 64)
        c.run.checkpoint_every = 25
        c.run.log_every = 2
        # 0.0 (standing: drift at zero command) to 4 m/s in 0.5 m/s steps, as the default
        c.eval.speeds = (0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0)
        c.eval.seconds = 8.0
    elif scale == "test":  # tiny: for the test suite only
        c.ppo.num_envs = 8
        c.ppo.rollout_length = 8
        c.ppo.num_epochs = 1
        c.ppo.num_minibatches = 2
        c.total_env_steps = 8 * 8 * 3
        c.run.checkpoint_every = 1
        c.run.log_every = 1
        c.env.history_len = 4
        c.network.actor_hidden = (32, 32)
        c.network.critic_hidden = (32, 32)
        c.network.morph_layers = (16, 8)
        c.network.env_encoder_hidden = (16,)
        c.network.adapt_hidden = (16,)
        c.curriculum.n_bins = (6, 2, 6)


def make(variant: str = "p3", scale: str = "quickstart", *, curriculum: Optional[str] = None,
         robot: str = "go1") -> ml_collections.ConfigDict:
    """The full config for a paper variant at a scale (see the module docstring)."""
    from mcarl.curriculum import default_config as curriculum_default
    from mcarl.envs.config import default_config as env_default

    if variant not in VARIANTS:
        raise ValueError(f"variant: {variant!r}; allowed {tuple(VARIANTS)}")
    if scale not in SCALES:
        raise ValueError(f"scale: {scale!r}; allowed {SCALES}")
    input_set, kind = VARIANTS[variant]
    c = ml_collections.ConfigDict()
    c.variant = variant
    c.scale = scale
    c.seed = 0
    c.num_seeds = 1                      # >1: seeds vmapped in one compiled program
    c.total_env_steps = 0                # set by the scale
    c.env = env_default()
    c.env.robot = robot
    c.network = _network_section()
    c.network.input_set = input_set
    c.ppo = _ppo_section()
    c.curriculum = curriculum_default(curriculum or kind)
    c.run = ml_collections.ConfigDict(dict(
        workdir="runs/default",          # checkpoints, metrics.csv, TensorBoard events
        checkpoint_every=25,             # iterations between checkpoints
        keep_checkpoints=3,
        log_every=2,                     # iterations between log lines / CSV rows
        iterations_per_call=1,           # iterations scanned inside one jitted call
        # warm start (mcarl/run.py, "Warm start"): a run dir or checkpoint step dir whose
        # policy (params + observation normaliser) a fresh run starts from, with its curriculum
        # carry if init_curriculum; optimisers, env, rng and counters start afresh. "" = none
        init_from="",
        init_curriculum=True,
    ))
    c.eval = ml_collections.ConfigDict(dict(
        robots=("go1", "go2", "mini_cheetah", "a1"),
        # forward speed sweep (m/s): 0.0 (standing: the drift check at zero command), then
        # 0.5 .. 4.0 in 0.5 m/s steps (the paper scale goes on to 6.0); one jitted rollout per
        # robot; the Table 3 cell is the last command before the first failing one
        speeds=(0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0),
        num_envs=16,                     # envs per (robot, speed)
        seconds=10.0,
        settle_seconds=2.0,              # ignored at the start of the speed average
        max_fall_rate=0.5,               # Table 3 cell: below the first cmd with >= this fall rate
        # speeds per compiled call: the sweep stops after the call in which every robot
        # reached a failing command (mcarl/evaluate.py); 0 = all speeds in one call
        speeds_per_call=3,
        # gain (1/s) of an operator's heading loop on the yaw-rate command (None: the policy
        # alone; 1.0: launch/evaluate.py --heading_hold=1, see mcarl/sim2sim.py); a float
        # placeholder, so --config.eval.heading_hold=1.0 can set it
        heading_hold=placeholder(float),
        # action latency (s) of every evaluation env (mcarl/evaluate.py, "Action latency"):
        # None = the env's own factor (0 ms, the training range's edge); 0.01:
        # launch/evaluate.py --latency=0.01 or --config.eval.latency=0.01
        latency=placeholder(float),
        # the simulator of the evaluation rollouts (mcarl/evaluate.py, "Backends"): "mjx" (the
        # training env, one compiled program) or "mujoco" (MuJoCo C, same MJCF; the CPU scales)
        backend="mjx",
    ))
    _apply_scale(c, scale)
    return c


def finetune(c: ml_collections.ConfigDict) -> ml_collections.ConfigDict:
    """The fine-tuning recipe on ``c`` (the trained run's variant and scale, so that the
    networks match): a warm start from ``run.init_from`` (a placeholder: a config without it
    fails validation naming the field), 1M env steps with ``env.action_filter = 0.5`` (the
    deploy bundle applies the same filter), ``rewards.scales.heading = 1.0`` and a quarter of
    the episodes standing still (``command.zero_prob = 0.25``), the exploration-std cap held
    at the scale's final value.

    Measured (docs/results_notes.md, "Fine-tuning long_zero's policy"; one seed): from
    runs/long_zero, Mini Cheetah's share of joint-velocity power above 10 Hz fell from 0.87 to
    0.27 on its nominal model, the 28-cell MuJoCo C grid went from 316 to 324 of 336 entries
    met (Mini Cheetah 66 -> 74), Go1 / Go2 / A1 stand at a zero command within 10 deg and
    0.05 m/s in every cell, and the 1.0 m/s overshoot went (Go1 1.19 -> 1.05 m/s). A second
    seed (runs/ft_f05h_s1): 325 of 336 (Mini Cheetah 73), the Unitree robots 252 of 252 but
    overshooting (Go1 0.76 m/s at 0.5) and turning up to 22 deg at a zero command.
    1M, not the 3M those runs trained (docs/results_notes.md, "The fine-tune's length"): over
    three seeds the grid met 328 / 330 / 327 of 336 entries at ~1M (seed 0: a 1M run, Mini
    Cheetah 77; seeds 1 and 2: their 3M runs' checkpoint at 0.92M, which a 1M run reproduces,
    as nothing in the recipe depends on its length: 79 and 75) against 324 / 325 / 300 at 3M
    (Mini Cheetah 74 / 73 / 49: the count drifts down late in two seeds of three, and 3M more,
    runs/ft_f05h2, lost it: 6 of 84); a third of the training time. The zero-command heading
    target (< 10 deg in every cell) holds on one seed of three at either length.
    Not adopted from scratch: at 0.3 the filter stopped Mini Cheetah learning to walk
    (long_f03).
    A quarter of the episodes standing still, not the long scale's tenth (docs/results_notes.md,
    "A quarter of the episodes standing still"; runs/ft_zero25, _s1, _s2, _s3): at a zero
    command Go1, Go2 and A1 turn at most 3-7 deg in 8 s in every model cell on three seeds of
    four (the fourth: Go2 13 deg; 1M with a tenth: up to 8-22 deg, < 10 deg on one seed of
    three), |vy| <= 0.04 m/s, and the grid meets 334 / 329 / 327 / 326 of 336 entries (a
    tenth, seeds 0-2: 328 / 330 / 327). The cost: walking,
    the Unitree robots' heading drifts ~1.7x as much on average (mean over the grid's model
    cells 6-24 deg in 8 s against 5-12).
    """
    c.run.init_from = placeholder(str)
    c.total_env_steps = 1_000_000
    c.env.action_filter = 0.5
    c.env.rewards.scales.heading = 1.0
    c.env.command.zero_prob = 0.25
    if c.ppo.max_std:
        c.ppo.max_std = (c.ppo.max_std[1], c.ppo.max_std[1])
    return c


def _require(cond: bool, field: str, msg: str) -> None:
    if not cond:
        raise ValueError(f"{field}: {msg}")


# Domains of the traced PPO hyperparameters (HParams): (low, high, low open, high open).
# Rates and clip ranges > 0 (a negative lr ascends the loss, a clip eps <= 0 zeroes every
# update), loss coefficients >= 0 (a negative one rewards what it should penalise), discount
# and GAE lambda in (0, 1] (> 1 diverges), the KL target of the adaptive schedule > 0.
_HPARAM_DOMAINS = {
    "learning_rate": (0.0, math.inf, True, True),
    "adapt_learning_rate": (0.0, math.inf, True, True),
    "entropy_coef": (0.0, math.inf, False, True),
    "value_coef": (0.0, math.inf, False, True),
    "clip_eps": (0.0, math.inf, True, True),
    "value_clip_eps": (0.0, math.inf, True, True),
    "desired_kl": (0.0, math.inf, True, True),
    "gamma": (0.0, 1.0, True, False),
    "gae_lambda": (0.0, 1.0, True, False),
    "latent_reg_coef": (0.0, math.inf, False, True),
}


def _int_at_least(c, field: str, low: int = 1) -> None:
    v = c
    for part in field.split("."):
        v = v[part]
    _require(isinstance(v, int) and not isinstance(v, bool) and v >= low, field,
             f"must be an int >= {low}, got {v!r}")


def validate(c: ml_collections.ConfigDict) -> None:
    """Check every section (delegating to each package's own validation) before any compile.

    Every numeric field is checked against its domain here or in the section's own validation
    (env: ``mcarl.envs.config.validate``; curriculum: ``mcarl.curriculum.config.resolve``; PPO
    structure: ``PPOConfig.validate``; network: ``NetworkConfig.validate``; eval:
    ``mcarl.evaluate.Settings.validate``), so a bad value fails here with the field's name
    instead of as a NaN loss (or a ZeroDivisionError) after minutes of compiling.
    """
    from mcarl.curriculum import make_curriculum
    from mcarl.envs.config import validate as env_validate

    _require(c.variant in VARIANTS, "variant", f"{c.variant!r}; allowed {tuple(VARIANTS)}")
    _require(isinstance(c.seed, int) and not isinstance(c.seed, bool), "seed",
             f"must be an int, got {c.seed!r}")
    _int_at_least(c, "num_seeds")
    _int_at_least(c, "total_env_steps")
    for name in ("checkpoint_every", "keep_checkpoints", "log_every", "iterations_per_call"):
        _int_at_least(c, f"run.{name}")
    _require(c.run.get("init_from", "") is not None, "run.init_from",
             "this config fine-tunes a trained run (a warm start): pass "
             "--config.run.init_from=<its run dir or checkpoint step dir>")
    _require(isinstance(c.run.get("init_from", ""), str), "run.init_from",
             f"must be a path (str; '' = no warm start), got {c.run.get('init_from')!r}")
    _require(isinstance(c.run.get("init_curriculum", True), bool), "run.init_curriculum",
             f"must be a bool, got {c.run.get('init_curriculum')!r}")
    # ppo_config divides total_env_steps by num_envs * rollout_length before PPOConfig.validate
    # sees them (num_envs = 0 was a ZeroDivisionError there): check both first.
    for name in ("num_envs", "rollout_length"):
        _int_at_least(c, f"ppo.{name}")
    env_validate(c.env)
    make_curriculum(c.curriculum)  # resolves + checks the grid; builds no XLA program
    # NetworkConfig.validate checks the structure; its float/bool fields are checked here
    for name in ("init_log_std", "actor_out_scale"):
        v = c.network[name]
        _require(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                 and (name != "actor_out_scale" or v > 0), f"network.{name}",
                 f"must be a finite number{' > 0' if name == 'actor_out_scale' else ''}, "
                 f"got {v!r}")
    for name in ("use_privileged", "critic_encoder_grad"):
        _require(isinstance(c.network[name], bool), f"network.{name}",
                 f"must be a bool, got {c.network[name]!r}")
    n_iter = ppo_config(c).num_iterations  # PPOConfig.validate / NetworkConfig.validate
    # The run loop advances `iterations_per_call` iterations per call and logs / checkpoints
    # when the count is a multiple of log_every / checkpoint_every: a cadence that is not a
    # multiple of the call size would silently happen at the lcm only, and a total that is not
    # one would overshoot the configured number of iterations.
    k = c.run.iterations_per_call
    for name in ("log_every", "checkpoint_every"):
        _require(c.run[name] % k == 0, f"run.{name}",
                 f"{c.run[name]} must be a multiple of run.iterations_per_call={k}")
    _require(n_iter % k == 0, "run.iterations_per_call",
             f"{k} must divide the number of iterations {n_iter} (= ceil(total_env_steps / "
             f"(ppo.num_envs * ppo.rollout_length))); change total_env_steps or the call size")
    hparams(c)  # finite numbers
    for name, (lo, hi, lo_open, hi_open) in _HPARAM_DOMAINS.items():
        if name not in c.ppo.hparams:  # HParams(**hp) in hparams() already named the field
            continue
        v = float(c.ppo.hparams[name])
        bad = (v <= lo if lo_open else v < lo) or (v >= hi if hi_open else v > hi)
        _require(not bad, f"ppo.hparams.{name}",
                 f"must be in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}, "
                 f"got {v!r}")
    from mcarl.evaluate import settings_from_config
    # eval section: robots, speeds, counts, durations, fall rate, latency within a policy step
    settings_from_config(c).check_latency(c.env)


def ppo_config(c: ml_collections.ConfigDict):
    """The static PPOConfig (with its NetworkConfig) of the config; validated."""
    from mcarl.networks import NetworkConfig
    from mcarl.ppo.config import PPOConfig

    net = {k: (tuple(v) if isinstance(v, (list, tuple)) else v)
           for k, v in c.network.to_dict().items()}
    known = {f.name for f in dataclasses.fields(NetworkConfig)}
    extra = set(net) - known
    _require(not extra, "network", f"unknown fields {sorted(extra)}; allowed {sorted(known)}")
    # (run configs written before num_iterations left the section still carry it: ignored)
    ppo = {k: (tuple(v) if isinstance(v, (list, tuple)) else v)
           for k, v in c.ppo.to_dict().items() if k not in ("hparams", "num_iterations")}
    known = {f.name for f in dataclasses.fields(PPOConfig)} - {"network"}
    extra = set(ppo) - known
    _require(not extra, "ppo", f"unknown fields {sorted(extra)}; allowed {sorted(known)}")
    per_iter = ppo["num_envs"] * ppo["rollout_length"]
    cfg = PPOConfig(network=NetworkConfig(**net), **ppo)
    cfg = dataclasses.replace(
        cfg, num_iterations=max(1, math.ceil(c.total_env_steps / per_iter)))
    return cfg.validate()


def hparams(c: ml_collections.ConfigDict):
    from mcarl.ppo.config import HParams

    hp = c.ppo.hparams.to_dict()
    for k, v in hp.items():
        _require(isinstance(v, (int, float)) and math.isfinite(v), f"ppo.hparams.{k}",
                 f"must be a finite number, got {v!r}")
    return HParams(**hp).as_arrays()


def num_iterations(c: ml_collections.ConfigDict) -> int:
    return ppo_config(c).num_iterations


def build(c: ml_collections.ConfigDict) -> Tuple[Any, Any, Any, Any]:
    """(env, curriculum, PPOConfig, HParams) for a validated config."""
    from mcarl.curriculum import make_curriculum
    from mcarl.envs import JoystickEnv

    validate(c)
    env = JoystickEnv(c.env)
    curriculum = make_curriculum(c.curriculum)
    return env, curriculum, ppo_config(c), hparams(c)
