"""The programmatic API: load a trained policy, roll it out on any robot, build envs / trainers.

    import jax, mcarl

    # a zero-action rollout (PD control to the default pose) needs no checkpoint:
    traj = mcarl.rollout(None, robot="go2", commands=[1.0, 0.0, 0.0], num_envs=2, steps=50,
                         key=jax.random.PRNGKey(0))
    print(traj.qpos.shape)                       # (50, 2, 19)
    print(float(traj.base_lin_vel[..., 0].mean()))   # forward speed (m/s, body frame)

and with a trained policy (a run dir -> its newest checkpoint, or one checkpoint step dir)::

    policy = mcarl.load_policy("runs/p3_quickstart")
    traj = mcarl.rollout(policy, robot="mini_cheetah", commands=[1.5, 0.0, 0.0], num_envs=16,
                         steps=500, key=jax.random.PRNGKey(0))
    action = policy.apply(traj.obs_at(0))   # pure, jit-able, vmap-able (student path)

``load_policy``
  reads the run's config (``config.json``) and the policy spec (``policy_spec_json``: network
  config, observation shapes, the parts the policy reads, normaliser keys and constants) from
  the checkpoint metadata -- or, for checkpoints saved without one, derives the same spec from
  the config (no env or trainer is built) -- and restores only the network params and the
  observation normaliser of the TrainState (``checkpoint.restore_partial``; of seed ``seed``
  for ``num_seeds > 1`` runs). The rest of the stored TrainState is never read, so a run whose
  other state (e.g. the curriculum carry) has an older layout still loads. ``Policy.apply(obs)``
  is exactly the trainer's ``deploy_policy``: the deterministic student path (actor mean with
  the adaptation module's latent from the observation history; no privileged observation
  needed).

``rollout``
  runs the joystick env in fixed-robot mode (``morph_mode = "fixed"``: the robot's own MJCF and
  its true morphology / control vector as the policy's ``morph`` / ``ctrl`` input) as ONE jitted
  ``lax.scan`` over ``steps`` policy steps of ``num_envs`` envs. Given ``morph`` (14) and/or
  ``ctrl`` (8), the robot's model is edited with those vectors by ``mcarl.systems.edit.apply``
  (the missing one is the robot's true vector) and they are what the policy observes. The
  command of every env is written into the env state before every step (``env.set_commands``),
  so it holds through auto-resets. Env domain randomisation (factors) and observation noise are
  off unless ``noisy=True``. Compiled rollouts are memoised per (env config, robot, policy
  structure, num_envs, steps): a second call with new params, vectors, commands or key does not
  recompile.

``rollout_robots``
  the same for several robots of one MJCF topology (go1, go2, a1, mini_cheetah) with ONE
  compile: each robot's model numbers are arguments of a single-robot program (see "Several
  robots in one program" below). ``mcarl.evaluate`` uses it.

Trajectory time indexing (``T = steps``): ``obs[t]``, ``commands[t]``, ``actions[t]`` are what the
policy saw / did at step t (``actions``: its output; an env with ``action_filter`` < 1 applies
its low-pass to it, and ``obs['state']``'s last action is the applied one); ``qpos[t]``,
``qvel[t]``, ``base_lin_vel[t]``, ``rewards[t]``, ``dones[t]``, ``terminated[t]`` are the
outcome of step t. Where ``dones[t]`` is set the env has
already been auto-reset, so ``qpos[t]`` / ``qvel[t]`` are the new episode's first state.
``qpos0`` holds the state before step 0 (for rendering).

Not here: the env's internals. The morphology edit of a fixed-mode env is done on a shallow copy
of the env whose ``base_sys`` / ``sysb`` / ``true_morph`` / ``true_ctrl`` are the edited ones (see
``_edited_view``), because ``JoystickEnv`` has no constructor argument for a fixed custom vector.
"""
from __future__ import annotations

import contextlib
import copy
import dataclasses
import functools
import json
import logging
import math
import os
from typing import Any, Dict, Optional, Sequence, Tuple

import flax.struct
import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

__all__ = ["Policy", "PolicySpec", "Trajectory", "load_curriculum", "load_policy", "rollout",
           "rollout_robots", "make_env", "make_train", "env_config_for", "resolve_checkpoint",
           "read_config", "open_checkpoint"]

# --------------------------------------------------------------------------------------------
# Policy


@dataclasses.dataclass(frozen=True)
class PolicySpec:
    """The static (hashable) structure of a policy: what its networks are and what they read."""

    network: Any  # mcarl.networks.NetworkConfig (frozen, hashable)
    action_size: int
    obs_shapes: Tuple[Tuple[str, Tuple[int, ...]], ...]  # single-env observation part shapes
    used_keys: Tuple[str, ...]  # observation parts the policy path reads
    norm_std_min: float
    norm_clip: float
    # "student": deployable (adaptation-module latent from the history); "teacher": the
    # training-time actor on the privileged env factors (simulation only: a diagnostic upper
    # bound on what the student path can reach)
    path: str = "student"


@functools.lru_cache(maxsize=16)
def _networks(spec: PolicySpec):
    from mcarl.networks import make_networks

    obs_ex = {k: jnp.zeros(s, jnp.float32) for k, s in spec.obs_shapes}
    return make_networks(spec.network, obs_ex, spec.action_size)


@flax.struct.dataclass
class Policy:
    """A trained deterministic student policy: network params + observation normaliser.

    A pytree (params and normaliser are its leaves; the spec and the run's config JSON are
    static), so ``jax.jit(lambda p, o: p.apply(o))`` compiles once for every policy of the same
    structure. ``apply(obs)`` takes an observation dict with any leading batch axes (parts not
    read are ignored, ``privileged`` is read only by the teacher path) and returns the action
    mean [..., 12].
    """

    params: Any
    normalizer: Any
    spec: PolicySpec = flax.struct.field(pytree_node=False)
    config_json: str = flax.struct.field(pytree_node=False, default="{}")
    step: int = flax.struct.field(pytree_node=False, default=-1)  # checkpoint step (iteration)

    @property
    def config(self) -> ml_collections.ConfigDict:
        """The run's top-level config (as trained)."""
        return config_from_dict(json.loads(self.config_json))

    @property
    def networks(self):
        return _networks(self.spec)

    def apply(self, obs: Dict[str, jax.Array]) -> jax.Array:
        from mcarl.networks import normalize

        missing = [k for k in self.spec.used_keys if k not in obs]
        if missing:
            raise ValueError(f"Policy.apply: observation lacks parts {missing}; the policy reads "
                             f"{self.spec.used_keys}")
        sel = {k: obs[k] for k in self.spec.used_keys}
        nobs = normalize(self.normalizer, sel, self.spec.norm_std_min, self.spec.norm_clip)
        if self.spec.path == "teacher":
            return self.networks.actor(self.params, nobs)[0]
        return self.networks.student_actor(self.params, nobs)

    __call__ = apply


def _tuples(x):
    """JSON lists -> tuples (the configs hold tuples; JSON has no tuples)."""
    if isinstance(x, dict):
        return {k: _tuples(v) for k, v in x.items()}
    if isinstance(x, list):
        return tuple(_tuples(v) for v in x)
    return x


def _fill_missing(d: Dict[str, Any], default: Dict[str, Any]) -> Dict[str, Any]:
    """``d`` with the keys it lacks taken from ``default`` (recursively); present keys stay."""
    out = dict(d)
    for k, v in default.items():
        if k not in out:
            out[k] = v
        elif isinstance(v, dict) and isinstance(out[k], dict):
            out[k] = _fill_missing(out[k], v)
    return out


# Fields added after runs were written whose value for those older runs is not today's
# default: eval.backend (the CPU scales now evaluate in MuJoCo C; runs written before the field
# existed were evaluated in MJX, and re-evaluating one keeps its numbers comparable).
LEGACY_VALUES = {("eval", "backend"): "mjx"}


def config_from_dict(d: Dict[str, Any]) -> ml_collections.ConfigDict:
    """A top-level config from its ``to_dict()`` / ``config.json`` form.

    Fields added to the config after the run was written (e.g. ``env.frictionloss``) take the
    current defaults of the run's variant and scale (those of ``LEGACY_VALUES`` that value), so
    older runs still load; a run whose networks no longer fit the env's observation layout
    fails at restore with orbax's shape error.
    """
    for (section, key), value in LEGACY_VALUES.items():
        if isinstance(d.get(section), dict) and key not in d[section]:
            d = dict(d, **{section: dict(d[section], **{key: value})})
    if "variant" in d and "scale" in d and "env" in d:
        from mcarl import config as mcfg

        if d["variant"] in mcfg.VARIANTS and d["scale"] in mcfg.SCALES:
            default = mcfg.make(d["variant"], d["scale"]).to_dict()
            d = _fill_missing(d, _jsonable(default))
    return ml_collections.ConfigDict(_tuples(d))


def read_config(run_dir: str) -> ml_collections.ConfigDict:
    """The config of a run directory (its ``config.json``)."""
    path = os.path.join(run_dir, "config.json")
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{run_dir}: no config.json (not a run directory)")
    with open(path) as f:
        return config_from_dict(json.load(f))


def resolve_checkpoint(path: str) -> Tuple[Optional[str], str, Optional[int]]:
    """(run dir or None, checkpoints dir, step or None = newest) of a run / checkpoint path.

    Accepted: a run dir (holds ``checkpoints/``), its ``checkpoints`` dir, or one step dir
    ``<run>/checkpoints/<step>`` (holds ``state/``).
    """
    p = os.path.abspath(os.fspath(path))
    if not os.path.isdir(p):
        raise FileNotFoundError(f"load_policy: {path!r} is not a directory")
    if os.path.isdir(os.path.join(p, "checkpoints")):
        return p, os.path.join(p, "checkpoints"), None
    name = os.path.basename(p)
    if name.isdigit() and os.path.isdir(os.path.join(p, "state")):
        ck = os.path.dirname(p)
        run = os.path.dirname(ck)
        return (run if os.path.isfile(os.path.join(run, "config.json")) else None), ck, int(name)
    if name == "checkpoints":
        run = os.path.dirname(p)
        return (run if os.path.isfile(os.path.join(run, "config.json")) else None), p, None
    raise FileNotFoundError(
        f"load_policy: {path!r} is neither a run directory (with checkpoints/) nor a "
        "checkpoint step directory (<run>/checkpoints/<step> with state/)")


POLICY_PATHS = ("student", "teacher")
# version of the JSON policy spec saved in the checkpoint metadata (``policy_spec_json``)
POLICY_SPEC_VERSION = 1
POLICY_SPEC_KEY = "policy_spec"  # its key in the checkpoint metadata


def _check_path(path: str, who: str = "policy path") -> None:
    if path not in POLICY_PATHS:
        raise ValueError(f"{who}: {path!r}; allowed {POLICY_PATHS}")


def _spec_of(d: Dict[str, Any], path: str) -> PolicySpec:
    """The ``PolicySpec`` of ``path`` from a ``policy_spec_json`` dict."""
    from mcarl.networks import NetworkConfig

    _check_path(path)
    if int(d.get("version", 0)) != POLICY_SPEC_VERSION:
        raise ValueError(f"policy spec version {d.get('version')!r}; this code reads "
                         f"{POLICY_SPEC_VERSION}")
    net = NetworkConfig(**_tuples(dict(d["network"])))
    used = tuple(k for k in d["used_keys"] if path == "teacher" or k != "privileged")
    shapes = tuple(sorted((str(k), tuple(int(n) for n in v)) for k, v in d["obs_shapes"].items()))
    return PolicySpec(network=net, action_size=int(d["action_size"]), obs_shapes=shapes,
                      used_keys=used, norm_std_min=float(d["norm_std_min"]),
                      norm_clip=float(d["norm_clip"]), path=path)


def _obs_sizes(env_cfg) -> Dict[str, Tuple[int, ...]]:
    """Single-env observation part shapes of a ``JoystickEnv(env_cfg)`` without building it
    (its ``observation_size``, which reads only the config and whether the gait clock is on;
    tests/test_api.py checks it against ``env.reset``)."""
    import types

    from mcarl.envs import JoystickEnv

    view = types.SimpleNamespace(cfg=env_cfg, gait_on=float(env_cfg.gait.frequency) > 0.0)
    return {k: tuple(int(n) for n in v)
            for k, v in JoystickEnv.observation_size.fget(view).items()}


def policy_spec_json(config, trainer=None, env=None) -> Dict[str, Any]:
    """The JSON policy spec of a run: everything ``load_policy`` needs besides the arrays
    (network config, action size, observation shapes, the parts the policy reads, the
    normaliser's parts and constants). Saved in the checkpoint metadata under
    ``POLICY_SPEC_KEY``; without it ``load_policy`` derives the same from ``config.json``.

    With ``trainer`` and ``env`` (the training run's) their ``used_keys`` / observation shapes
    are taken; otherwise they are derived from ``config`` as ``ppo.make_train`` does.
    """
    from mcarl import config as mcfg

    ppo = mcfg.ppo_config(config)
    ncfg = ppo.network
    if env is not None:
        sizes = {k: tuple(int(n) for n in v) for k, v in env.observation_size.items()}
        action_size = int(env.action_size)
    else:
        from mcarl.envs.joystick import ACTION_SIZE

        sizes = _obs_sizes(config.env)
        action_size = ACTION_SIZE
    if trainer is not None:
        used = tuple(trainer.used_keys)
    else:  # as mcarl.ppo.train.make_train
        used = ("state",) + ncfg.encoder_parts + (("clock",) if "clock" in sizes else ())
        if ncfg.use_privileged:
            used += ("privileged", "history")
    norm_keys = tuple(k for k in ncfg.normalize_keys if k in used) if ppo.normalize_obs else ()
    return _jsonable(dict(
        version=POLICY_SPEC_VERSION, network=dataclasses.asdict(ncfg), action_size=action_size,
        obs_shapes=sizes, used_keys=used, norm_keys=norm_keys,
        norm_std_min=float(ppo.norm_std_min), norm_clip=float(ppo.norm_clip)))


def _policy_spec(trainer, env, path: str = "student") -> PolicySpec:
    _check_path(path)
    cfg = trainer.config
    ncfg = cfg.network
    used = tuple(k for k in trainer.used_keys if path == "teacher" or k != "privileged")
    st = jax.eval_shape(env.reset, jax.random.PRNGKey(0))
    shapes = tuple(sorted((k, tuple(v.shape)) for k, v in st.obs.items()))
    return PolicySpec(network=ncfg, action_size=int(env.action_size), obs_shapes=shapes,
                      used_keys=used, norm_std_min=float(cfg.norm_std_min),
                      norm_clip=float(cfg.norm_clip), path=path)


def policy_from_train_state(ts, trainer, env, config, seed: Optional[int] = None,
                            step: int = -1, path: str = "student") -> Policy:
    """The ``Policy`` of a TrainState (``seed`` picks one along a leading seed axis)."""
    from mcarl import checkpoint as ckpt

    params, nstate = ts.params, ts.normalizer
    if seed is not None:
        params, nstate = jax.tree.map(lambda x: x[seed], (params, nstate))
    return Policy(params=params, normalizer=nstate, spec=_policy_spec(trainer, env, path),
                  config_json=json.dumps(ckpt.to_jsonable(config.to_dict()), sort_keys=True),
                  step=int(step))


def _policy_templates(spec_json: Dict[str, Any], n_seeds: int):
    """Abstract (params, normaliser) of a TrainState as ``ppo.make_train``'s ``init`` makes
    them (``jax.eval_shape``: nothing is computed), with a leading seed axis if n_seeds > 1."""
    from mcarl.networks import Normalizer

    spec = _spec_of(spec_json, "teacher")
    params = jax.eval_shape(_networks(spec).init, jax.random.PRNGKey(0))
    shapes = dict(spec.obs_shapes)
    f32 = jnp.float32
    nstate = Normalizer(
        count=jax.ShapeDtypeStruct((), f32),
        mean={k: jax.ShapeDtypeStruct(shapes[k], f32) for k in spec_json["norm_keys"]},
        var={k: jax.ShapeDtypeStruct(shapes[k], f32) for k in spec_json["norm_keys"]})
    return _seed_axis(dict(params=params, normalizer=nstate), n_seeds)


@contextlib.contextmanager
def open_checkpoint(path: str, step: Optional[int] = None, seed: int = 0,
                    who: str = "open_checkpoint"):
    """Context manager: (manager, config, metadata, step or None = newest readable) of a run or
    checkpoint step dir ``path``, with ``seed`` checked against the run's ``num_seeds``; the
    manager is read-only and closed after; errors name ``who`` (the caller, e.g.
    "load_policy", "run.init_from"). What load_policy, load_curriculum and warm starts read."""
    from mcarl import checkpoint as ckpt
    from mcarl import config as mcfg

    run_dir, ck_dir, path_step = resolve_checkpoint(path)
    if step is not None and path_step is not None and step != path_step:
        raise ValueError(f"{who}: step={step} contradicts the step dir {path!r}")
    step = path_step if step is None else step
    # orbax warns (absl WARNING) about every read-only option it adjusts: not useful here
    absl_logger = logging.getLogger("absl")
    old_level = absl_logger.level
    absl_logger.setLevel(logging.ERROR)
    try:
        manager = ckpt.make_manager(ck_dir, read_only=True, async_save=False)
        try:
            meta = ckpt.restore_metadata(manager, step)
            if run_dir is not None:
                config = read_config(run_dir)
            else:
                if "config" not in meta:
                    raise ValueError(f"{who}: {path!r} has no config.json beside it and "
                                     "no config in its checkpoint metadata")
                config = config_from_dict(meta["config"])
            mcfg.validate(config)
            n_seeds = int(config.num_seeds)
            if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < n_seeds:
                raise ValueError(f"{who}: seed={seed!r}; the run has num_seeds={n_seeds} "
                                 f"(allowed 0..{n_seeds - 1})")
            yield manager, config, meta, step
        finally:
            ckpt.close(manager)
    finally:
        absl_logger.setLevel(old_level)


def _seed_axis(like, n_seeds: int):
    if n_seeds > 1:
        like = jax.tree.map(lambda x: jax.ShapeDtypeStruct((n_seeds,) + x.shape, x.dtype), like)
    return like


def load_policy(path: str, *, seed: int = 0, step: Optional[int] = None,
                policy_path: str = "student") -> Policy:
    """Load the deterministic student policy of a run dir (newest checkpoint) or a step dir.

    ``seed`` picks one seed of a ``num_seeds > 1`` run (ignored otherwise); ``step`` picks a
    checkpoint of a run dir (default: the newest); ``policy_path="teacher"`` loads the
    training-time actor on privileged env factors instead (simulation-only diagnostic).

    Only the policy is read: the spec (``policy_spec_json``) from the checkpoint metadata, or
    derived from the run's config for checkpoints without one, and the params + observation
    normaliser arrays of the TrainState (``checkpoint.restore_partial``). No env or trainer is
    built and the rest of the stored TrainState is never read.
    """
    if policy_path not in POLICY_PATHS:
        raise ValueError(f"load_policy: policy_path={policy_path!r}; allowed {POLICY_PATHS}")
    from mcarl import checkpoint as ckpt

    with open_checkpoint(path, step, seed, "load_policy") as (manager, config, meta, step):
        n_seeds = int(config.num_seeds)
        spec_json = meta.get(POLICY_SPEC_KEY) or policy_spec_json(config)
        like = _policy_templates(spec_json, n_seeds)
        parts, meta = ckpt.restore_partial(manager, like, step=step)
    params, nstate = parts["params"], parts["normalizer"]
    if n_seeds > 1:
        params, nstate = jax.tree.map(lambda x: x[seed], (params, nstate))
    return Policy(params=params, normalizer=nstate, spec=_spec_of(spec_json, policy_path),
                  config_json=json.dumps(_jsonable(config.to_dict()), sort_keys=True),
                  step=int(meta.get("step", -1)))


def load_curriculum(path: str, *, seed: int = 0, step: Optional[int] = None):
    """(curriculum, carry, step) of a run: the run's command curriculum
    (``mcarl.curriculum.make_curriculum`` of its config) and the curriculum carry
    (``CurriculumState``: bin weights, open mask, visits, the HACL model) stored in its checkpoint
    (newest readable, or ``step``; seed ``seed`` of a ``num_seeds > 1`` run), as NumPy arrays.

    Only the TrainState's ``curriculum_state`` is read (``checkpoint.restore_partial``), so
    this needs no env. ``launch/curriculum_eval.py`` uses it to evaluate the policy at the
    commands the curriculum had opened.
    """
    from mcarl import checkpoint as ckpt
    from mcarl.curriculum import make_curriculum

    with open_checkpoint(path, step, seed, "load_curriculum") as (manager, config, _, step):
        n_seeds = int(config.num_seeds)
        cur = make_curriculum(config.curriculum)
        like = _seed_axis(jax.eval_shape(cur.init, jax.random.PRNGKey(0)), n_seeds)
        parts, meta = ckpt.restore_partial(manager, {"curriculum_state": like}, step=step)
    cstate = jax.tree.map(np.asarray, parts["curriculum_state"])
    if n_seeds > 1:
        cstate = jax.tree.map(lambda x: x[seed], cstate)
    return cur, cstate, int(meta.get("step", -1))


# --------------------------------------------------------------------------------------------
# Envs


def env_config_for(robot: str, env_config=None, *, noisy: bool = False,
                   episode_seconds: Optional[float] = None) -> ml_collections.ConfigDict:
    """The env config of a fixed-robot rollout / evaluation.

    ``env_config``: a base env config (e.g. a trained run's ``config.env``; default: the env's
    defaults). Sets ``morph_mode = "fixed"``, ``robot``, no mid-episode command resampling; with
    ``noisy=False`` also observation noise off, nominal env factors (no domain
    randomisation), no pushes and the flat, level floor (``noisy=True`` keeps the training's
    uneven ground and ramps, config terrain). ``episode_seconds`` raises the episode length to at least that
    (so a rollout of that length has no time-outs).
    """
    from mcarl.envs import config as ecfg

    if robot not in ecfg.ROBOTS:
        raise ValueError(f"robot: {robot!r}; allowed {ecfg.ROBOTS}")
    c = ecfg.default_config() if env_config is None else copy.deepcopy(env_config)
    c.robot = robot
    c.morph_mode = "fixed"
    c.command.resample_s = 0.0
    if "zero_prob" in c.command:
        c.command.zero_prob = 0.0  # every env gets the commands given
    if not noisy:
        c.obs.add_noise = False
        c.factors.randomize = False
        if "push" in c:
            c.push.interval_s = 0.0  # no training shoves (a 10 s evaluation would meet one)
        if "terrain" in c:
            c.terrain.amplitude = 0.0  # the flat floor (bench/terrain.py: uneven ground)
            if "slope" in c.terrain:
                c.terrain.slope = 0.0  # and level (the grid's slope cells: ramps)
    if episode_seconds is not None:
        c.episode_length_s = float(max(c.episode_length_s, episode_seconds))
    ecfg.validate(c)
    return c


def make_env(config=None, **overrides):
    """A ``JoystickEnv`` from a robot name (fixed mode, default env config), a top-level config
    (uses its ``env`` section) or an env config; ``overrides`` set env config fields
    (dotted names allowed, e.g. ``**{"obs.add_noise": False}``)."""
    from mcarl.envs import JoystickEnv
    from mcarl.envs import config as ecfg

    if config is None:
        c = ecfg.default_config()
    elif isinstance(config, str):
        c = env_config_for(config, noisy=True)
    elif isinstance(config, ml_collections.ConfigDict):
        c = copy.deepcopy(config.env if "env" in config else config)
    else:
        raise ValueError(f"make_env: config must be None, a robot name {ecfg.ROBOTS}, a top-level "
                         f"or an env ConfigDict; got {type(config).__name__}")
    for k, v in overrides.items():
        node = c
        parts = k.split(".")
        for p in parts[:-1]:
            node = node[p]
        if parts[-1] not in node:
            raise ValueError(f"make_env: unknown env config field {k!r}")
        node[parts[-1]] = v
    return JoystickEnv(c)


def make_train(*args, **kwargs):
    """``mcarl.ppo.make_train`` (PPOConfig, env, curriculum=None) -> Trainer."""
    from mcarl.ppo import make_train as _mt

    return _mt(*args, **kwargs)


@functools.lru_cache(maxsize=8)
def _env_cached(env_json: str):
    from mcarl.envs import JoystickEnv

    return JoystickEnv(config_from_dict(json.loads(env_json)))


def _edited_view(env, morph, ctrl):
    """A shallow copy of a fixed-mode env whose robot is ``edit.apply(base, morph, ctrl)``.

    Works with traced vectors (inside jit): the edited System's leaves are then tracers and the
    per-env leaves (the env factors' fields) are taken from it at every reset.
    """
    from mcarl import systems
    from mcarl.envs import sysbatch

    base = systems.edit.apply(env.base_sys, morph, ctrl)
    view = copy.copy(env)
    view.base_sys = base
    view.sysb = sysbatch.SysBatch(base, env.sysb.names)
    view.true_morph = jnp.asarray(morph, jnp.float32)
    view.true_ctrl = jnp.asarray(ctrl, jnp.float32)
    return view


# --------------------------------------------------------------------------------------------
# Rollout


@flax.struct.dataclass
class Trajectory:
    """Arrays of a rollout, time-major: [T, N, ...] (see the module docstring for indexing)."""

    qpos0: jax.Array  # [N, nq] before step 0
    qpos: jax.Array  # [T, N, nq]
    qvel: jax.Array  # [T, N, nv]
    base_lin_vel: jax.Array  # [T, N, 3] body frame (x forward, y left, z up), m/s
    base_ang_vel: jax.Array  # [T, N, 3] body frame, rad/s
    obs: Dict[str, jax.Array]  # each part [T, N, ...]
    actions: jax.Array  # [T, N, 12]
    rewards: jax.Array  # [T, N]
    dones: jax.Array  # [T, N] (1 = the episode ended in this step: terminated or timed out)
    terminated: jax.Array  # [T, N] (1 = fell: contact / tilt / height termination)
    commands: jax.Array  # [T, N, 3]
    morph: jax.Array  # [N, 14] the vectors simulated (and observed)
    ctrl: jax.Array  # [N, 8]
    dt: float = flax.struct.field(pytree_node=False, default=0.02)
    robot: str = flax.struct.field(pytree_node=False, default="")

    def obs_at(self, t: int) -> Dict[str, jax.Array]:
        """The observation dict at step t ([N, ...])."""
        return {k: v[t] for k, v in self.obs.items()}


def _quat_rotate_inv(q, v):
    """R(q)^T v for a unit quaternion q = (w, x, y, z) (world -> body)."""
    w, u = q[..., :1], q[..., 1:]
    # R^T v = v - 2 w (u x v) + 2 u x (u x v)  (rotation by the conjugate quaternion)
    t = 2.0 * jnp.cross(u, v)
    return v - w * t + jnp.cross(u, t)


def _commands_array(commands, steps: int, num_envs: int) -> np.ndarray:
    c = np.asarray(commands, np.float32)
    if c.shape == (3,):
        c = np.broadcast_to(c, (steps, num_envs, 3))
    elif c.shape == (num_envs, 3):
        c = np.broadcast_to(c[None], (steps, num_envs, 3))
    elif c.shape != (steps, num_envs, 3):
        raise ValueError(f"rollout: commands must have shape (3,), (num_envs={num_envs}, 3) or "
                         f"(steps={steps}, num_envs={num_envs}, 3); got {c.shape}")
    if not np.all(np.isfinite(c)):
        raise ValueError("rollout: commands must be finite")
    return np.ascontiguousarray(c)


DEFAULT_OBS_KEYS = ("state", "privileged", "morph", "ctrl", "robot_id")


def _env_keys(key, num_envs: int, who: str):
    """A rollout's per-env reset keys [num_envs, 2] from ``key``: None (PRNGKey(0)) or one
    key [2] -> ``split(key, num_envs)``; per-env keys [num_envs, 2] as they are (env i resets
    from key[i], so a batch of envs can be split into several calls that each reproduce their
    envs of the one-call rollout). One key shape reaches the compiled rollout."""
    key = jax.random.PRNGKey(0) if key is None else jnp.asarray(key)
    if key.ndim == 1:
        key = jax.random.split(key, num_envs)
    if key.ndim != 2 or key.shape[0] != num_envs:
        raise ValueError(f"{who}: key must be a PRNG key [2] or per-env keys "
                         f"[num_envs={num_envs}, 2]; got shape {tuple(key.shape)}")
    return key


def _check_heading_hold(v, who: str) -> Optional[float]:
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)) or not (
            math.isfinite(float(v)) and float(v) > 0):
        raise ValueError(f"{who}: heading_hold must be None or a gain > 0 (1/s), got {v!r}")
    return float(v)


def _scan_rollout(e, spec: Optional[PolicySpec], n: int, obs_keys: Tuple[str, ...],
                  params, normalizer, commands, key,
                  heading_hold: Optional[float] = None) -> Trajectory:
    """The rollout of ``n`` envs of env ``e`` (traceable): reset from the per-env keys ``key``
    [n, 2] (``_env_keys``), then one ``lax.scan`` over ``commands`` [T, n, 3] (written into the
    state before every step). ``heading_hold``: the gain of an operator's heading loop
    (``sim2sim.heading_hold_commands`` with ``xp=jnp``): the command written before step t
    has the correction for the heading after t steps against the start heading plus
    cmd_wz t dt; the trajectory keeps the commands given."""
    has_policy = spec is not None
    policy = Policy(params=params, normalizer=normalizer, spec=spec) if has_policy else None
    reset = jax.vmap(e.reset)
    step = e.batch_step if hasattr(e, "batch_step") else jax.vmap(e.step)
    setc = jax.vmap(e.set_commands)
    bins = jnp.zeros((n,), jnp.int32)
    mask = jnp.ones((n,), bool)
    from mcarl.evaluate import yaw_of_quat
    from mcarl.sim2sim import heading_hold_commands

    s0 = reset(key)
    yaw0 = yaw_of_quat(s0.pipeline_state.qpos[:, 3:7], jnp)

    def body(s, xs):
        cmd, t = xs
        obs_cmd = cmd
        if heading_hold is not None:
            obs_cmd = heading_hold_commands(cmd, yaw_of_quat(s.pipeline_state.qpos[:, 3:7], jnp),
                                            yaw0, t.astype(jnp.float32) * float(e.dt),
                                            heading_hold, xp=jnp)
        s = setc(s, obs_cmd, bins, mask)
        obs = s.obs
        if has_policy:
            a = policy.apply(obs)
        else:
            a = jnp.zeros((n, e.action_size), jnp.float32)
        nxt = step(s, a)
        qpos, qvel = nxt.pipeline_state.qpos, nxt.pipeline_state.qvel
        out = dict(
            qpos=qpos, qvel=qvel,
            base_lin_vel=_quat_rotate_inv(qpos[:, 3:7], qvel[:, 0:3]),
            base_ang_vel=qvel[:, 3:6],
            obs={k: obs[k] for k in obs_keys if k in obs}, actions=a,
            rewards=nxt.reward, dones=nxt.done,
            terminated=nxt.metrics["terminated"], commands=cmd)
        return nxt, out

    _, tr = jax.lax.scan(body, s0, (commands, jnp.arange(commands.shape[0])))
    return Trajectory(qpos0=s0.pipeline_state.qpos, morph=s0.info["morph"],
                      ctrl=s0.info["ctrl"], dt=float(e.dt), robot=str(e.cfg.robot), **tr)


@functools.lru_cache(maxsize=16)
def _rollout_fn(env_json: str, num_envs: int, steps: int, edited: bool,
                spec: Optional[PolicySpec], obs_keys: Tuple[str, ...],
                heading_hold: Optional[float] = None):
    """jit(run(params, normalizer, morph, ctrl, commands, key) -> Trajectory) for one env
    config, policy structure (``spec``; None = zero actions) and shape."""
    env = _env_cached(env_json)

    def run(params, normalizer, morph, ctrl, commands, key):
        e = _edited_view(env, morph, ctrl) if edited else env
        return _scan_rollout(e, spec, num_envs, obs_keys, params, normalizer, commands, key,
                             heading_hold)

    return jax.jit(run)


# --------------------------------------------------------------------------------------------
# Several robots in one program
#
# The robots of ``ROBOTS`` share one MJCF topology: the same bodies, joints, geoms and
# actuators, only the numbers differ (masses, inertias, positions, sizes, ranges, gains, the
# home pose). ``rollout_robots`` compiles the single-robot rollout ONCE, with the robot's
# numbers as arguments (its differing System leaves, ``q_default``, ``robot_index``), and calls
# it for every robot. The program runs on a view of the first robot's env in which
#
# * the System leaves that differ between the robots are the robot's (``SysBatch.build`` of
#   them into the first robot's System; the per-env factor leaves go on top of them as in the
#   env), so each env simulates its robot's own model;
# * ``q_default`` (PD offset, joint-angle observation) and ``robot_index`` (the ``robot_id``
#   observation) are the robot's;
# * a new episode (reset and auto-reset) is drawn by the robot's own env (``lax.switch`` over
#   the robots' ``_episode_params``: its true vectors, its factor leaves, its home pose).
#
# The compiled program is one robot's rollout (the compile time of one robot, not R); the
# model numbers are data in it instead of compile-time constants (``rollout``), so results
# equal the per-robot ``rollout``s up to float round-off (~1e-7 after a step), which an
# unstable gait amplifies over a long rollout (as it amplifies any 1e-7 perturbation).
# The robots' own envs are shallow copies of the first one with the robot-specific attributes
# of ``JoystickEnv.__init__`` replaced (``_robot_env``; tests/test_api.py checks every attribute
# against a JoystickEnv built for the robot). Static (non-array) System fields may differ only
# where ``_STATIC_OK`` says (names, keyframes -- read only by the robot's own home pose --,
# site frames and height-field bounds, which the joystick model's physics does not read).

_STATIC_OK = ("names", "name_bodyadr", "name_jntadr", "name_geomadr", "name_siteadr",
              "name_actuatoradr", "name_keyadr", "key_qpos", "key_ctrl", "site_sameframe",
              "mj_model")
_STATIC_OK_IMPL = ("geom_rbound_hfield",)
# env attributes that must be equal for all robots of one program (the rest is rebuilt by
# _robot_env or traced per robot)
_SHARED_ATTRS = ("floor_geom", "foot_geoms", "foot_floors", "trunk_body", "actuators",
                 "joint_ids", "leg_dofs", "term_geoms", "term_types", "coll_geoms", "coll_types",
                 "contact_param_geoms", "pyramidal", "foot_layout", "dt", "episode_steps")


def _robot_env(template, env_cfg):
    """A fixed-mode env of ``env_cfg.robot`` (which must share the template's topology and
    config otherwise): a shallow copy of ``template`` with the robot-specific attributes of
    ``JoystickEnv.__init__`` rebuilt for the robot (no jaxpr analysis or compile needed)."""
    from mujoco import mjx

    from mcarl import systems
    from mcarl.envs import config as ecfg
    from mcarl.envs import sysbatch
    from mcarl.systems import morphology

    cfg = copy.deepcopy(env_cfg)
    ecfg.validate(cfg)
    if cfg.morph_mode != "fixed" or template.random_morph:
        raise ValueError("rollout_robots: fixed-robot envs only")
    mine = copy.deepcopy(cfg)
    mine.robot = template.cfg.robot
    if json.dumps(_jsonable(mine.to_dict()), sort_keys=True) != json.dumps(
            _jsonable(template.cfg.to_dict()), sort_keys=True):
        raise ValueError("rollout_robots: the robots' env configs may differ only in robot")
    e = copy.copy(template)
    e.cfg = cfg
    e.robot_index = ecfg.ROBOTS.index(cfg.robot)
    from mcarl.envs.joystick import robot_models

    mj, base = robot_models(cfg)
    e.mj_model = mj
    e.base_sys = base
    m0, c0 = morphology.robot_vectors(cfg.robot)
    e.true_morph = jnp.asarray(m0, jnp.float32)
    e.true_ctrl = jnp.asarray(c0, jnp.float32)
    e.q_default = jnp.asarray(np.asarray(mj.key_qpos[0, 7:19]), jnp.float32)
    e.sysb = sysbatch.SysBatch(base, template.sysb.names)
    e._data0 = mjx.make_data(base)
    return e


def _normalised_static(sys, ref):
    """``sys`` with the static fields allowed to differ (``_STATIC_OK``) taken from ``ref``."""
    kw = {k: getattr(ref, k) for k in _STATIC_OK if hasattr(ref, k)}
    out = sys.replace(**kw)
    impl = getattr(sys, "_impl", None)
    if impl is not None:
        ikw = {k: getattr(ref._impl, k) for k in _STATIC_OK_IMPL if hasattr(impl, k)}
        out = out.replace(_impl=impl.replace(**ikw))
    return out


def _differing_leaves(trees, who, skip=()) -> Tuple[str, ...]:
    """Names of the leaves that differ between pytrees of one structure (shapes and dtypes
    must agree)."""
    from mcarl.envs import sysbatch

    names = sysbatch.leaf_names(trees[0])
    ref = jax.tree_util.tree_leaves(trees[0])
    diff = set()
    for t, w in zip(trees[1:], who[1:]):
        for n, a, b in zip(names, ref, jax.tree_util.tree_leaves(t)):
            a, b = np.asarray(a), np.asarray(b)
            if a.shape != b.shape or a.dtype != b.dtype:
                raise ValueError(f"rollout_robots: leaf {n} differs in shape/dtype between "
                                 f"{who[0]} and {w}")
            if n not in skip and not np.array_equal(a, b, equal_nan=True):
                diff.add(n)
    return tuple(sorted(diff))


def _robot_leaves(envs) -> Tuple[str, ...]:
    """Names of the System leaves that differ between the envs' robots, checking that nothing
    else (System structure and static fields, the shared env attributes, the reset's Data
    template apart from qpos) does."""
    who = [e.cfg.robot for e in envs]
    ref = envs[0].base_sys
    ref_def = jax.tree_util.tree_structure(ref)
    for e in envs[1:]:
        if jax.tree_util.tree_structure(_normalised_static(e.base_sys, ref)) != ref_def:
            raise ValueError(f"rollout_robots: {e.cfg.robot} and {who[0]} do not share one "
                             "model topology (System structure or static fields differ)")
    for attr in _SHARED_ATTRS:
        a = getattr(envs[0], attr)
        for e in envs[1:]:
            if str(getattr(e, attr)) != str(a):
                raise ValueError(f"rollout_robots: env attribute {attr} differs between "
                                 f"{who[0]} and {e.cfg.robot}")
    if _differing_leaves([e._data0 for e in envs], who, skip=("qpos",)):
        raise ValueError("rollout_robots: the robots' initial mjx.Data differ beyond qpos")
    return _differing_leaves([e.base_sys for e in envs], who)


def _multi_robot_view(envs, names, r, leaves, q_default, robot_index):
    """The env view of robot ``r`` of ``envs`` (all traced; see above)."""
    from mcarl.envs import sysbatch

    t = envs[0]
    view = copy.copy(t)
    view.base_sys = sysbatch.SysBatch(t.base_sys, names).build(leaves)
    view.sysb = sysbatch.SysBatch(view.base_sys, t.sysb.names)
    view.q_default = q_default
    view.robot_index = robot_index
    branches = [e._episode_params for e in envs]
    view._episode_params = lambda key: jax.lax.switch(r, branches, key)
    return view


@functools.lru_cache(maxsize=8)
def _robots_setup(env_jsons: Tuple[str, ...]):
    """(envs, names of the differing System leaves, stacked per-robot arrays)."""
    from mcarl.envs import sysbatch

    template = _env_cached(env_jsons[0])
    envs = [template] + [_robot_env(template, config_from_dict(json.loads(j)))
                         for j in env_jsons[1:]]
    names = _robot_leaves(envs)
    per = [sysbatch.SysBatch(e.base_sys, names).base_fields() for e in envs]
    stacked = dict(
        r=jnp.arange(len(envs), dtype=jnp.int32),
        leaves={n: jnp.stack([jnp.asarray(p[n]) for p in per]) for n in names},
        q_default=jnp.stack([e.q_default for e in envs]),
        robot_index=jnp.asarray([e.robot_index for e in envs], jnp.int32))
    return envs, names, stacked


@functools.lru_cache(maxsize=8)
def _robots_rollout_fn(env_jsons: Tuple[str, ...], num_envs: int, steps: int,
                       spec: Optional[PolicySpec], obs_keys: Tuple[str, ...],
                       heading_hold: Optional[float] = None):
    """run(params, normalizer, commands, key) -> [Trajectory per robot].

    ONE compiled program -- the rollout of one robot whose arrays (differing System leaves,
    q_default, robot_index, its position for the episode switch) are arguments -- called once
    per robot (the calls are dispatched asynchronously; the robots run one after the other).
    """
    envs, names, stacked = _robots_setup(env_jsons)
    fn = jax.jit(lambda x, params, normalizer, commands, key: _scan_rollout(
        _multi_robot_view(envs, names, x["r"], x["leaves"], x["q_default"], x["robot_index"]),
        spec, num_envs, obs_keys, params, normalizer, commands, key, heading_hold))
    robots = [jax.tree.map(lambda v, i=i: v[i], stacked) for i in range(len(envs))]

    def run(params, normalizer, commands, key):
        return [fn(x, params, normalizer, commands, key) for x in robots]

    run.jitted = fn
    return run


def rollout_robots(policy: Optional[Policy], robots: Sequence[str], *,
                   commands=(1.0, 0.0, 0.0), num_envs: int = 1, steps: int = 100, key=None,
                   env_config=None, noisy: bool = False,
                   obs_keys: Sequence[str] = DEFAULT_OBS_KEYS,
                   heading_hold: Optional[float] = None) -> Dict[str, Trajectory]:
    """``rollout`` of the same policy, commands and key on several robots of one MJCF topology
    with ONE compiled program (see "Several robots in one program" above).

    Returns {robot: Trajectory}; each equals ``rollout(policy, robot, ...)`` with the same
    arguments up to float round-off (the robots' model numbers are data here, compile-time
    constants there). No ``morph`` / ``ctrl`` edits.
    """
    heading_hold = _check_heading_hold(heading_hold, "rollout_robots")
    robots = tuple(robots)
    if not robots:
        raise ValueError("rollout_robots: need at least one robot")
    if len(set(robots)) != len(robots):
        raise ValueError(f"rollout_robots: robots repeat: {robots}")
    for name, v in (("num_envs", num_envs), ("steps", steps)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"rollout_robots: {name} must be an int >= 1; got {v!r}")
    if policy is not None and not isinstance(policy, Policy):
        raise ValueError(f"rollout_robots: policy must be a mcarl Policy (load_policy) or None; "
                         f"got {type(policy).__name__}")
    if env_config is None and policy is not None:
        env_config = policy.config.env
    cfgs = [env_config_for(r, env_config, noisy=noisy) for r in robots]
    if policy is not None:
        want = dict(policy.spec.obs_shapes).get("history")
        if want is not None and int(cfgs[0].history_len) != want[0]:
            raise ValueError(f"rollout_robots: env_config.history_len={cfgs[0].history_len} "
                             f"but the policy was trained with history_len={want[0]}")
    key = _env_keys(key, int(num_envs), "rollout_robots")
    cmds = _commands_array(commands, int(steps), int(num_envs))
    env_jsons = tuple(json.dumps(_jsonable(c.to_dict()), sort_keys=True) for c in cfgs)
    spec = None if policy is None else policy.spec
    fn = _robots_rollout_fn(env_jsons, int(num_envs), int(steps), spec, tuple(obs_keys),
                            heading_hold)
    params = None if policy is None else policy.params
    nstate = None if policy is None else policy.normalizer
    trs = fn(params, nstate, jnp.asarray(cmds), key)
    return {r: tr.replace(robot=r) for r, tr in zip(robots, trs)}


def rollout(policy: Optional[Policy], robot: str = "go1", *, morph=None, ctrl=None,
            commands=(1.0, 0.0, 0.0), num_envs: int = 1, steps: int = 100, key=None,
            env_config=None, noisy: bool = False, obs_keys: Sequence[str] = DEFAULT_OBS_KEYS,
            heading_hold: Optional[float] = None) -> Trajectory:
    """Roll ``policy`` (or zero actions for ``policy=None``) out on ``robot`` in one jitted scan.

    Args:
      policy: a ``Policy`` (``load_policy``) or None (action 0 = PD to the default pose).
      robot: go1 | go2 | a1 | mini_cheetah (its own MJCF and true vectors).
      morph, ctrl: optional true vectors (14 / 8, SI units, ``mcarl.systems.MORPH_FIELDS`` /
        ``CTRL_FIELDS``) to edit the robot's model with; they are also what the policy observes.
      commands: (vx, vy, wz) for every env and step, [num_envs, 3] per env, or
        [steps, num_envs, 3] per step and env.
      env_config: the base env config (default: the policy's training env config, or the env
        defaults without a policy); see ``env_config_for`` for what is overridden.
      noisy: keep the env-factor randomisation and the observation noise of the config.
      obs_keys: observation parts recorded in ``Trajectory.obs`` (``"history"`` is large:
        [T, N, H, 45]; not recorded by default).
      heading_hold: None, or the gain (1/s) of an operator's heading loop on the yaw-rate
        command (``sim2sim.heading_hold_commands``; ``Trajectory.commands`` stays the given).
    """
    from mcarl.systems import morphology

    heading_hold = _check_heading_hold(heading_hold, "rollout")
    for name, v in (("num_envs", num_envs), ("steps", steps)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"rollout: {name} must be an int >= 1; got {v!r}")
    if policy is not None and not isinstance(policy, Policy):
        raise ValueError(f"rollout: policy must be a mcarl Policy (load_policy) or None; got "
                         f"{type(policy).__name__}")
    if env_config is None and policy is not None:
        env_config = policy.config.env
    cfg = env_config_for(robot, env_config, noisy=noisy)
    if policy is not None:
        want = dict(policy.spec.obs_shapes).get("history")
        if want is not None and int(cfg.history_len) != want[0]:
            raise ValueError(f"rollout: env_config.history_len={cfg.history_len} but the policy "
                             f"was trained with history_len={want[0]}")
    m_true, c_true = morphology.robot_vectors(robot)
    edited = morph is not None or ctrl is not None
    m = morphology.check_vector(m_true if morph is None else morph, "morph")
    c = morphology.check_vector(c_true if ctrl is None else ctrl, "ctrl")
    keys = tuple(obs_keys)
    key = _env_keys(key, int(num_envs), "rollout")
    cmds = _commands_array(commands, int(steps), int(num_envs))
    env_json = json.dumps(_jsonable(cfg.to_dict()), sort_keys=True)
    spec = None if policy is None else policy.spec
    fn = _rollout_fn(env_json, int(num_envs), int(steps), edited, spec, keys, heading_hold)
    params = None if policy is None else policy.params
    nstate = None if policy is None else policy.normalizer
    return fn(params, nstate, jnp.asarray(m, jnp.float32), jnp.asarray(c, jnp.float32),
              jnp.asarray(cmds), key)


def _jsonable(x):
    from mcarl import checkpoint as ckpt

    return ckpt.to_jsonable(x)
