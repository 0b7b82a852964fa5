"""The training run: config -> compiled trainer -> iterations with logging and checkpoints.

``launch/train.py`` is a thin absl front end over :func:`train`; tests call :func:`train` directly.

Per iteration the host only (a) calls the one jitted ``train_iteration`` (the whole rollout +
update + curriculum update is one XLA program, optionally ``run.iterations_per_call`` of them
scanned), (b) every ``run.log_every`` iterations pulls the small metrics dict to the host, writes
a CSV row and TensorBoard scalars per seed and refreshes the progress bar, and (c) every
``run.checkpoint_every`` iterations saves the WHOLE TrainState (params, optimiser states, adaptive
lr, normaliser, env state, curriculum carry, rng, counters) with :mod:`mcarl.checkpoint`
(atomic, last K kept). ``resume=True`` restores the newest checkpoint of ``workdir`` and carries
on; because the TrainState holds every bit of state (including the rng), a resumed run computes
exactly what the uninterrupted run would have (tests/test_run.py checks this).

Provenance: every start appends a record to ``<workdir>/code.json``: the git commit (and
whether the checkout had uncommitted changes) and the host (CPU model and instruction-set
extensions, cores, devices, jax / jaxlib / mujoco / brax / flax / optax versions, ``XLA_FLAGS``),
the things besides config and seed that decide a run's numbers.

Seeds: ``num_seeds = S > 1`` vmaps ``init`` and ``iteration`` over S keys: S seeds in one compiled
program, every TrainState leaf with a leading seed axis; metrics are logged per seed.

A run that cannot silently go bad
---------------------------------
* Config: :func:`mcarl.config.validate` checks every field's domain before anything compiles.
* Non-finite state: after every call a tiny jitted reduction folds "are the parameters and the
  metrics all finite?" into a device scalar holding the first bad iteration; it is dispatched
  asynchronously (no device->host sync per iteration) and read on the host at every log step
  and before every checkpoint save, when the host syncs anyway. A bad value stops the run with
  :class:`NonFiniteError` naming the first bad iteration, *before* that state is logged or
  saved: the newest checkpoint stays the last good one (``resume=True`` restarts from it;
  with the same rng it would reach the same NaN, so change the config first).
* Unreadable checkpoints: ``resume=True`` restores the newest checkpoint that can be read and
  whose parameters are finite (:func:`mcarl.checkpoint.restore_newest`, a warning naming each
  skipped path); the skipped newer steps are moved to ``checkpoints/.unreadable/`` so that the
  resumed run saves those steps again; if none can be read the run fails listing every path.
* A fresh run in a workdir holding an earlier run's checkpoints is refused
  (:func:`prepare_workdir`; ``overwrite=True`` moves the earlier run aside first): its saves
  would be skipped at every existing step and the earlier policy would stay the newest.
* Resume under another recipe: ``resume=True`` first compares the config with the workdir's
  ``config.json`` and refuses (naming each field) when anything but the ``run`` / ``eval``
  sections differs (:func:`check_resume_config`), so a resumed run is the run it continues.
* ``kill -9``: checkpoints are atomic (see :mod:`mcarl.checkpoint`); metrics.csv rows a killed
  run had logged after its last checkpoint are dropped on resume (the resumed run logs those
  iterations again), so every (iteration, seed) row appears once. TensorBoard event files are
  append-only: there such iterations appear twice (the later point is the resumed run's).
"""
from __future__ import annotations

import collections
import csv
import hashlib
import json
import os
import platform
import subprocess
import time
from typing import Any, Dict, List, Optional

import jax
import jax.numpy as jnp
import numpy as np

from mcarl import api
from mcarl import checkpoint as ckpt
from mcarl import config as mcfg


class NonFiniteError(RuntimeError):
    """Training produced a NaN / inf parameter or metric; the bad state was not checkpointed.

    ``iteration``: the first iteration (iteration count after the call) whose parameters or
    metrics were non-finite; ``detected_at``: the iteration at which the host saw it (the next
    log / checkpoint step); ``last_checkpoint``: the newest checkpoint's step (None if none).
    """

    def __init__(self, message: str, *, iteration: int, detected_at: int,
                 last_checkpoint: Optional[int]):
        super().__init__(message)
        self.iteration = iteration
        self.detected_at = detected_at
        self.last_checkpoint = last_checkpoint


def _is_float(x) -> bool:
    return hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jnp.inexact)


@jax.jit
def _first_nonfinite(first_bad, iteration, params, metrics):
    """``iteration`` if ``first_bad < 0`` and a float leaf of params / metrics is non-finite,
    else ``first_bad``: one scalar on the device, read by the host only when it syncs anyway."""
    oks = [jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves((params, metrics)) if _is_float(x)]
    ok = jnp.all(jnp.stack(oks)) if oks else jnp.bool_(True)
    return jnp.where((first_bad < 0) & ~ok, jnp.asarray(iteration, jnp.int32), first_bad)


def _nonfinite_names(tree, limit: int = 8) -> List[str]:
    """Key paths of the float leaves of ``tree`` holding a NaN / inf (host side, for errors)."""
    bad = [jax.tree_util.keystr(p) for p, x in jax.tree_util.tree_flatten_with_path(
        jax.device_get(tree))[0] if _is_float(np.asarray(x)) and not np.all(np.isfinite(x))]
    return bad[:limit] + ([f"... {len(bad) - limit} more"] if len(bad) > limit else [])


def _check_finite_params(ts) -> None:
    """Restore check: a checkpoint with non-finite parameters is treated as unreadable (a
    guarded run never saves one; an older or damaged one is skipped)."""
    bad = _nonfinite_names(ts.params)
    if bad:
        raise ValueError(f"non-finite parameters {bad}")


def _scalars(m: Dict[str, Any]) -> Dict[str, np.ndarray]:
    """Host copies of the metrics that are scalars (per seed)."""
    m = jax.device_get(m)
    return {k: np.asarray(v) for k, v in m.items() if np.ndim(v) <= 1}


class _Logger:
    """CSV (one row per seed and logged iteration) + TensorBoard event files (one dir per seed).

    Not a carry: host-side I/O only, outside every jitted function.
    """

    def __init__(self, workdir: str, num_seeds: int, resume: bool, start: int = 0):
        """``resume``: continue the CSV after iteration ``start`` (the restored checkpoint's):
        rows of later iterations -- logged by a run that was killed or stopped after its last
        checkpoint -- are dropped (atomic rewrite), since the resumed run logs them again.

        ``wall_offset``: the ``wall_s`` of the last row kept, added to the ``wall`` given to
        ``write`` (this process's time), so that a resumed run's ``wall_s`` goes on counting
        from there (the time a killed process ran after its last logged row is
        not counted) instead of restarting at 0."""
        self.path = os.path.join(workdir, "metrics.csv")
        self.num_seeds = num_seeds
        self.fields: Optional[List[str]] = None
        self.wall_offset = 0.0
        if resume and os.path.exists(self.path):
            with open(self.path, newline="") as f:
                reader = csv.reader(f)
                self.fields = next(reader, None)
                rows = list(reader)
            if self.fields and "iteration" in self.fields:
                col = self.fields.index("iteration")
                # a row of another length is a line torn by the kill: dropped as well
                keep = [r for r in rows
                        if len(r) == len(self.fields) and _as_int(r[col]) <= start]
                if keep and "wall_s" in self.fields:
                    try:
                        self.wall_offset = float(keep[-1][self.fields.index("wall_s")])
                    except ValueError:
                        self.wall_offset = 0.0
                if len(keep) != len(rows):
                    tmp = self.path + ".tmp"
                    with open(tmp, "w", newline="") as f:
                        w = csv.writer(f)
                        w.writerow(self.fields)
                        w.writerows(keep)
                    os.replace(tmp, self.path)
        elif os.path.exists(self.path):
            os.remove(self.path)
        try:
            from tensorboardX import SummaryWriter

            self.tb = [SummaryWriter(os.path.join(workdir, "tb", f"seed{s}"))
                       for s in range(num_seeds)]
        except ImportError:  # pragma: no cover - tensorboardX is a core dependency
            self.tb = []

    def write(self, iteration: int, env_steps: float, wall: float, m: Dict[str, np.ndarray]):
        rows = []
        for s in range(self.num_seeds):
            row = {"iteration": iteration, "seed": s, "env_steps": env_steps,
                   "wall_s": self.wall_offset + wall}
            for k, v in m.items():
                row[k] = float(v[s] if np.ndim(v) == 1 else v)
            rows.append(row)
        if self.fields is None:
            self.fields = list(rows[0])
            with open(self.path, "w", newline="") as f:
                csv.DictWriter(f, self.fields).writeheader()
        with open(self.path, "a", newline="") as f:
            w = csv.DictWriter(f, self.fields, extrasaction="ignore")
            for r in rows:
                w.writerow(r)
        for s, tb in enumerate(self.tb):
            for k, v in rows[s].items():
                if k not in ("iteration", "seed"):
                    tb.add_scalar(k, v, int(env_steps))
            tb.flush()

    def close(self):
        for tb in self.tb:
            tb.close()


def _as_int(s: str) -> float:
    """A CSV iteration cell as a number (a torn last line of a killed run: +inf, dropped)."""
    try:
        return int(s)
    except ValueError:
        return float("inf")


# Memo of compiled trainers keyed by the config's JSON (at most _MEMO_SIZE entries): a process
# that trains, resumes or evaluates the same config reuses the compiled functions. The key leaves
# out what does not enter the compiled programs -- the eval section, the run section except
# run.iterations_per_call (_build_trainer's only read of it), and total_env_steps unless an
# exploration-std schedule (ppo.max_std, linear over the run's iterations) reads the iteration
# count -- so a run that only logs or checkpoints at another cadence, or trains for longer,
# reuses them too (the loop's iteration count comes from the config, not the trainer).
_MEMO_SIZE = 4
_TRAINERS: "collections.OrderedDict[str, tuple]" = collections.OrderedDict()


def _trainer_key(config) -> str:
    d = ckpt.to_jsonable(config.to_dict())
    d.pop("eval", None)
    d["run"] = {"iterations_per_call": config.run.iterations_per_call}
    if not config.ppo.max_std:
        d.pop("total_env_steps", None)
    return json.dumps(d, sort_keys=True)


def make_trainer(config):
    """(trainer, env, curriculum, hparams, init(key) -> TrainState, step(TrainState) -> ...)."""
    key = _trainer_key(config)
    if key not in _TRAINERS:
        _TRAINERS[key] = _build_trainer(config)
        while len(_TRAINERS) > _MEMO_SIZE:
            _TRAINERS.popitem(last=False)
    return _TRAINERS[key]


def _build_trainer(config):
    from mcarl.ppo import make_train

    env, curriculum, ppo_cfg, hparams = mcfg.build(config)
    trainer = make_train(ppo_cfg, env, curriculum)
    k = config.run.iterations_per_call

    def multi(ts):
        def body(t, _):
            t, m = trainer.iteration(t)
            return t, m

        ts, ms = jax.lax.scan(body, ts, None, length=k)
        return ts, jax.tree.map(lambda x: x[-1], ms)

    one = trainer.iteration if k == 1 else multi
    if config.num_seeds == 1:
        init = lambda key: trainer.init(key, hparams)  # noqa: E731
        step = trainer.train_iteration if k == 1 else jax.jit(multi)
    else:
        vinit = jax.jit(jax.vmap(trainer.init_fn, in_axes=(0, None)))
        init = lambda keys: vinit(keys, hparams)  # noqa: E731
        step = jax.jit(jax.vmap(one))
    return trainer, env, curriculum, hparams, init, step


def _keys(config):
    key = jax.random.PRNGKey(config.seed)
    return key if config.num_seeds == 1 else jax.random.split(key, config.num_seeds)


def _code_record() -> Dict[str, Any]:
    """The code a run trains with: the git commit of this package's checkout and whether its
    tracked files had uncommitted changes (None where it is not a git checkout)."""
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

    def git(*args):
        try:
            return subprocess.check_output(("git", "-C", here) + args, text=True,
                                           stderr=subprocess.DEVNULL).strip()
        except (OSError, subprocess.CalledProcessError):
            return None

    commit = git("rev-parse", "HEAD")
    dirty = git("status", "--porcelain", "--untracked-files=no")
    return dict(commit=commit, dirty=None if dirty is None else bool(dirty),
                started=time.strftime("%Y-%m-%dT%H:%M:%S"), host=_host_record())


def _host_record() -> Dict[str, Any]:
    """What else decides a run's numbers besides code, config and seed: the CPU (XLA generates
    code for the host's instruction set), the cores, the library versions and ``XLA_FLAGS``.
    Two runs of one seed and commit that differ in these need not be bit-identical."""
    from importlib.metadata import PackageNotFoundError, version

    cpu = isa = None
    try:
        with open("/proc/cpuinfo") as f:
            lines = f.read().splitlines()
        cpu = next((ln.split(":", 1)[1].strip() for ln in lines
                    if ln.startswith("model name")), None)
        flags = next((ln.split(":", 1)[1].strip() for ln in lines if ln.startswith("flags")), "")
        # the instruction-set extensions XLA may generate code for (the full flag list's hash)
        isa = dict(avx512f="avx512f" in flags.split(), avx2="avx2" in flags.split(),
                   flags_sha1=hashlib.sha1(flags.encode()).hexdigest()[:12]) if flags else None
    except OSError:
        pass
    versions = {}
    for pkg in ("jax", "jaxlib", "mujoco", "mujoco-mjx", "brax", "flax", "optax"):
        try:
            versions[pkg] = version(pkg)
        except PackageNotFoundError:
            versions[pkg] = None
    return dict(cpu=cpu or platform.processor() or None, isa=isa,
                cores=len(os.sched_getaffinity(0)),
                devices=[str(d) for d in jax.devices()], versions=versions,
                xla_flags=os.environ.get("XLA_FLAGS", ""))


def _write_code_record(workdir: str, resume: bool) -> None:
    """``<workdir>/code.json``: one record per start (a resumed run appends one), so the results
    written from a run name the code that trained it (launch/write_results.py)."""
    path = os.path.join(workdir, "code.json")
    records = []
    if resume and os.path.isfile(path):
        try:
            with open(path) as f:
                records = json.load(f)
        except (OSError, ValueError):
            records = []
    with open(path, "w") as f:
        json.dump(records + [_code_record()], f, indent=1)


def _first_commit(workdir: str) -> str:
    """The commit ``workdir``'s run was started with (its code.json's first record), or '?'."""
    try:
        with open(os.path.join(workdir, "code.json")) as f:
            return str(json.load(f)[0].get("commit") or "?")[:12]
    except (OSError, ValueError, IndexError, AttributeError):
        return "?"


# Train-state leaves a resume may find missing from an older run's checkpoints and start
# afresh: the env's per-episode sums of the reward terms and its per-step metrics (a reward
# term added to the code since adds one of each). Both only feed the logs: a new term's episode
# sum starts at 0 mid-episode, and the metrics are rewritten by the next step. Not the tracking
# sums ``raw_lin`` / ``raw_ang``: the curriculum reads those.
RESUME_FILLABLE = ("env_state.info.ep_sums.", "env_state.metrics.")


def _resume_fillable(name: str) -> bool:
    return name.startswith(RESUME_FILLABLE) and not name.endswith((".raw_lin", ".raw_ang"))


def _flat(d: Dict[str, Any], prefix: str = "") -> Dict[str, Any]:
    out: Dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def checkpoint_steps_in(ck: str) -> List[int]:
    """The checkpoint steps saved in a checkpoints dir, oldest first ([] if there is none)."""
    return sorted(int(d) for d in os.listdir(ck) if d.isdigit()) if os.path.isdir(ck) else []


def _checkpoint_steps(workdir: str) -> List[int]:
    return checkpoint_steps_in(os.path.join(workdir, "checkpoints"))


def check_resume_config(config, workdir: str) -> None:
    """Refuse to resume ``workdir`` with a config that trains differently from the one it started
    with (its ``config.json``): a resumed run would otherwise silently continue the saved state
    under another recipe, and its results would name a config no iteration before the resume ran.

    Only what cannot change the computation may differ: the ``eval`` and ``run`` sections
    (logging and checkpoint cadence, workdir). A field the saved config lacks (added since) is
    compared with its default for the run's variant and scale; one this code no longer has is
    ignored. A workdir without checkpoints or without a saved config is a fresh start and
    passes. Raises ValueError naming every differing field with its
    saved and new value, before anything compiles.
    """
    saved_path = os.path.join(workdir, "config.json")
    if not (_checkpoint_steps(workdir) and os.path.isfile(saved_path)):
        return
    with open(saved_path) as f:
        raw = json.load(f)
    # the saved config as this code reads it (api.config_from_dict: fields added since take the
    # variant's and scale's defaults, as load_policy assumes), so that a field added to the
    # config does not block every run started before it; fields since removed are not compared
    saved = _flat(ckpt.to_jsonable(api.config_from_dict(raw).to_dict()))
    new = _flat(ckpt.to_jsonable(config.to_dict()))
    free = ("run.", "eval.")
    diff = sorted(k for k in new
                  if not k.startswith(free) and saved.get(k, "<absent>") != new[k])
    if diff:
        lines = "\n".join(f"  {k}: started with {saved.get(k, '<absent>')!r}, now {new[k]!r}"
                          for k in diff)
        raise ValueError(
            f"resume: the config differs from the one {workdir} was started with "
            f"({saved_path}):\n{lines}\nPass --config.<field>=<started value> for each to "
            "continue the run as it was started, or train into a new workdir.")


def check_workdir(config, workdir: str, *, resume: bool = False,
                  overwrite: bool = False) -> str:
    """``prepare_workdir``'s checks, touching nothing (launch/train.py --validate_only runs
    them): raises ValueError where the launch would be refused, else returns what it would do:
    "resume" (the config checked by :func:`check_resume_config`), "fresh" or "overwrite".
    A fresh start (or overwrite) with ``run.init_from`` also checks that path
    (:func:`check_init_from`)."""
    if resume and overwrite:
        raise ValueError("resume and overwrite: choose one (continue the run in the workdir, or "
                         "move it aside and start over)")
    if resume:
        check_resume_config(config, workdir)
        if not _checkpoint_steps(workdir):  # nothing to resume: starts fresh, warm if asked
            check_init_from(config, workdir)
        return "resume"
    check_init_from(config, workdir)
    if overwrite:
        return "overwrite"
    steps = _checkpoint_steps(workdir)
    if steps:
        raise ValueError(
            f"workdir {workdir} already holds checkpoints of an earlier run (steps "
            f"{steps[0]}..{steps[-1]}): a fresh run there would keep that run's newest "
            "checkpoint as its own. Pass --resume to continue it, --overwrite to move it "
            f"aside (to {os.path.join(workdir, '.replaced')}/) and start over, or another "
            "--workdir.")
    return "fresh"


# --------------------------------------------------------------------------------------------
# Warm start
#
# ``run.init_from`` names a run dir (its newest readable checkpoint), its checkpoints dir or one
# step dir. A fresh run then starts from that checkpoint's policy: the params (actor, critic,
# encoders, adaptation module) and the observation normaliser, and with ``run.init_curriculum``
# (default) the curriculum carry (bin weights, open mask, visits, the HACL model), so that a
# fine-tuning run keeps training where the curriculum had got to instead of re-opening it from
# ``curriculum.vx_init``. Everything else starts as in a fresh run: the optimiser states and the
# adaptive learning rate, the env states, the rng (``seed``), the iteration and env-step counters
# (so the exploration-std cap ``ppo.max_std`` and the total steps are the new run's own). The
# shapes must match the new config's (same networks, observation layout, privileged factors,
# curriculum bins): a mismatch fails before the iteration compiles, naming the leaves. A source
# with one seed warm-starts every seed of a ``num_seeds = S`` run; a source with S seeds, seed
# by seed. A resumed run restores its own checkpoint; ``init_from`` only matters at its start.
# Examples: fine-tuning with an action filter, a smoothness penalty, another robot's spec.


def _warm_parts(config) -> tuple:
    return ("params", "normalizer") + (("curriculum_state",) if config.run.init_curriculum
                                       else ())


def _check_seeds(src: str, n_src: int, n: int) -> None:
    if n_src not in (1, n):
        raise ValueError(f"run.init_from={src!r}: the source run has num_seeds={n_src}; a run "
                         f"with num_seeds={n} starts from a 1-seed run or one with {n} seeds")


def check_init_from(config, workdir: str) -> None:
    """Refuse a ``run.init_from`` that is not a readable run / checkpoint path or that lies in
    ``workdir`` (an overwrite would move it aside), and a seed count that cannot map; nothing
    is read beyond the source's config and step list. ValueError names ``run.init_from``."""
    src = config.run.init_from
    if not src:
        return
    try:
        run_dir, ck_dir, step = api.resolve_checkpoint(src)
    except FileNotFoundError as e:
        raise ValueError(f"run.init_from={src!r}: {str(e).split(': ', 1)[-1]}") from None
    if step is None and not checkpoint_steps_in(ck_dir):  # a step dir: resolve_checkpoint
        raise ValueError(f"run.init_from={src!r}: no checkpoint to start from in {ck_dir}")
    here, there = os.path.abspath(workdir), os.path.abspath(ck_dir)
    if there == here or there.startswith(here + os.sep):
        raise ValueError(f"run.init_from={src!r} lies inside the workdir {workdir}: warm-start "
                         "from another run's directory")
    if run_dir is not None:
        _check_seeds(src, int(api.read_config(run_dir).num_seeds), int(config.num_seeds))


def load_warm_start(config, ts_like) -> tuple:
    """({part: arrays}, source step): the :func:`_warm_parts` of ``run.init_from``'s checkpoint
    shaped as ``ts_like`` (the new run's abstract TrainState, ``jax.eval_shape`` of its init);
    a 1-seed source is broadcast over the new run's seed axis."""
    src, n = config.run.init_from, int(config.num_seeds)
    parts = _warm_parts(config)
    with api.open_checkpoint(src, None, 0, "run.init_from") as (manager, src_config, _, step):
        n_src = int(src_config.num_seeds)
        _check_seeds(src, n_src, n)
        like = {p: getattr(ts_like, p) for p in parts}
        if n > 1 and n_src == 1:  # the source has no seed axis
            like = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape[1:], x.dtype), like)
        try:
            got, meta = ckpt.restore_partial(manager, like, step=step)
        except ckpt.TemplateMismatchError as e:
            hint = (" (or --config.run.init_curriculum=False to start the curriculum afresh)"
                    if "curriculum_state" in parts else "")
            raise ValueError(
                f"run.init_from={src!r}: its checkpoint does not fit this config's "
                f"{', '.join(parts)}: {e}. Warm starts need the same networks, observation "
                f"layout, privileged factors and curriculum bins{hint}") from None
    if n > 1 and n_src == 1:
        got = jax.tree.map(lambda x: np.broadcast_to(np.asarray(x), (n,) + np.shape(x)), got)
    return got, int(meta.get("step", -1))


def prepare_workdir(config, workdir: str, *, resume: bool = False,
                    overwrite: bool = False) -> Optional[str]:
    """Check (and with ``overwrite`` clear) ``workdir`` before a run starts; nothing compiles.

    * ``resume``: :func:`check_resume_config`.
    * A fresh start in a workdir that holds checkpoints of an earlier run is refused: its saves
      would skip every step that already exists (checkpoints are never overwritten), so the
      earlier run's last checkpoint would stay the newest and be the policy every evaluation
      loads. ``overwrite=True`` moves everything in the workdir (checkpoints or not) to
      ``<workdir>/.replaced/<time>/`` first (nothing is deleted) and returns that path
      (None if the workdir was empty).
    """
    if check_workdir(config, workdir, resume=resume, overwrite=overwrite) != "overwrite":
        return None
    names = [n for n in os.listdir(workdir) if n != ".replaced"] if os.path.isdir(workdir) else []
    if not names:
        return None
    stamp = time.strftime("%Y%m%dT%H%M%S")
    dest, i = os.path.join(workdir, ".replaced", stamp), 1
    while os.path.exists(dest):
        dest, i = os.path.join(workdir, ".replaced", f"{stamp}-{i}"), i + 1
    os.makedirs(dest)
    for name in names:
        os.replace(os.path.join(workdir, name), os.path.join(dest, name))
    return dest


def train(config, workdir: Optional[str] = None, *, resume: bool = False,
          overwrite: bool = False, max_iterations: Optional[int] = None,
          progress: bool = True) -> Dict[str, Any]:
    """Train per ``config``; returns {"state", "history", "workdir", "iterations", "wall_s"}.

    ``max_iterations`` stops early (after that many iterations in total, counting the ones a
    resumed run had already done) -- used to simulate an interrupted run in tests.
    ``resume`` / ``overwrite``: what to do with a workdir that holds a run (``prepare_workdir``).
    """
    mcfg.validate(config)
    workdir = os.path.abspath(workdir or config.run.workdir)
    moved = prepare_workdir(config, workdir, resume=resume, overwrite=overwrite)
    if moved and progress:
        print(f"the earlier run in {workdir} was moved to {moved}")
    os.makedirs(workdir, exist_ok=True)
    with open(os.path.join(workdir, "config.json"), "w") as f:
        json.dump(ckpt.to_jsonable(config.to_dict()), f, indent=1)
    _write_code_record(workdir, resume)

    total = mcfg.num_iterations(config)
    k = config.run.iterations_per_call
    stop = total if max_iterations is None else min(total, max_iterations)
    trainer, env, curriculum, hparams, init, step = make_trainer(config)
    # what load_policy needs besides the arrays, saved with every checkpoint (mcarl/api.py)
    policy_spec = api.policy_spec_json(config, trainer, env)

    t0 = time.time()
    warm = None
    if config.run.init_from and not (resume and _checkpoint_steps(workdir)):
        # read (and shape-checked) before the init compiles: eval_shape only traces it
        warm, warm_step = load_warm_start(config, jax.eval_shape(init, _keys(config)))
    ts = init(_keys(config))
    placement = jax.tree.map(lambda x: x.sharding, ts)
    if warm is not None:  # placed as init's own leaves below (device_put)
        ts = ts.replace(**warm)
        if progress:
            print(f"warm start: {', '.join(warm)} from {config.run.init_from} "
                  f"(step {warm_step})")
    manager = ckpt.make_manager(os.path.join(workdir, "checkpoints"),
                                keep=config.run.keep_checkpoints)
    done = 0
    if resume and ckpt.latest_step(manager) is not None:
        try:
            got = ckpt.restore_newest(manager, like=ts, check=_check_finite_params,
                                      fill=_resume_fillable)
        except ckpt.TemplateMismatchError as e:
            # not corruption: this code's train state has other leaves (e.g. a changed network
            # or observation) than the run's checkpoints, beyond the logging accumulators
            raise ckpt.TemplateMismatchError(
                f"resume {workdir}: {e}. The code changed since the run was started (at commit "
                f"{_first_commit(workdir)}, its code.json): finish it with that code (git "
                "worktree add <dir> <commit>) or train into a new workdir") from e
        # the skipped newer steps (each already logged) are moved aside, so the resumed run
        # saves those steps again instead of skipping the save (saves never overwrite)
        for bad_step, _, _ in got.unreadable:
            ckpt.quarantine(manager, bad_step)
        ts, done = got.state, int(got.step)
        if got.filled:
            print(f"resume {workdir}: the checkpoint (commit {_first_commit(workdir)}) lacks "
                  f"{len(got.filled)} logging accumulator(s) this code has, started at 0: "
                  f"{', '.join(got.filled[:8])}{' ...' if len(got.filled) > 8 else ''}")
    # One placement for fresh and restored states: init's outputs are uncommitted, orbax's
    # restored arrays committed (some of them), and jit keys its compiled programs on that, so
    # a resumed run compiled the iteration twice more (measured: 2 x 34 s at the test size);
    # committed everywhere, the fresh, resumed and iterated states share one program.
    ts = jax.device_put(ts, placement)
    last_saved: Optional[int] = done if done > 0 else None
    logger = _Logger(workdir, config.num_seeds, resume=resume and done > 0, start=done)
    history: List[Dict[str, Any]] = []
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=stop, initial=done, unit="it", dynamic_ncols=True,
                   desc=f"{config.variant}/{config.scale}")
    steps_per_iter = config.ppo.num_envs * config.ppo.rollout_length * config.num_seeds
    last_t, last_done = time.time(), done
    first_bad = jnp.int32(-1)  # device scalar: first iteration with a non-finite value
    try:
        while done < stop:
            ts, m = step(ts)
            done += k
            first_bad = _first_nonfinite(first_bad, done, ts.params, m)
            log_now = done % config.run.log_every == 0 or done >= stop
            save_now = done % config.run.checkpoint_every == 0 or done >= stop
            if log_now or save_now:  # the host syncs here anyway (metrics / checkpoint copy)
                bad = int(first_bad)
                if bad >= 0:
                    raise _nonfinite_error(bad, done, k, ts, m, last_saved, manager)
            if log_now:
                sc = _scalars(m)
                now = time.time()
                sps = (done - last_done) * steps_per_iter / max(now - last_t, 1e-9)
                last_t, last_done = now, done
                env_steps = float(np.max(np.asarray(jax.device_get(ts.env_steps))))
                sc["env_steps_per_s"] = np.asarray(sps)
                logger.write(done, env_steps, now - t0, sc)
                history.append({"iteration": done, "env_steps": env_steps, **{
                    kk: np.asarray(v) for kk, v in sc.items()}})
                if bar is not None:
                    bar.set_postfix(_postfix(sc), refresh=False)
            if bar is not None:
                bar.update(k)
            if save_now:
                if ckpt.save(manager, done, ts, {"config": config.to_dict(),
                                                 "iteration": done,
                                                 api.POLICY_SPEC_KEY: policy_spec},
                             force=True):
                    last_saved = done
    finally:
        if bar is not None:
            bar.close()
        logger.close()
        ckpt.wait(manager)
        ckpt.close(manager)
    return {"state": ts, "history": history, "workdir": workdir, "iterations": done,
            "wall_s": time.time() - t0, "trainer": trainer, "env": env}


def _nonfinite_error(bad: int, done: int, k: int, ts, m, last_saved: Optional[int],
                     manager) -> NonFiniteError:
    where = f"iteration {bad}" if k == 1 else f"iterations {bad - k + 1}..{bad} (one call)"
    params, metrics = _nonfinite_names(ts.params), _nonfinite_names(m)
    newest = (f"the newest checkpoint is step {last_saved} in {manager.directory}"
              if last_saved is not None else "no checkpoint was saved yet")
    return NonFiniteError(
        f"training state became non-finite at {where} (seen at iteration {done}); non-finite "
        f"now: params {params}, metrics {metrics}. The run was stopped without saving this "
        f"state: {newest}. Resuming replays the same rng from there, so change the config "
        f"first (e.g. a lower ppo.hparams.learning_rate or ppo.max_grad_norm).",
        iteration=bad, detected_at=done, last_checkpoint=last_saved)


def _postfix(sc: Dict[str, np.ndarray]) -> Dict[str, str]:
    keys = [("episode_return", "ret"), ("r_lin", "lin"), ("r_ang", "ang"),
            ("env/forward_speed", "vx"), ("curriculum/vx_max", "vx_max"),
            ("env_steps_per_s", "sps")]
    out = {}
    for k, short in keys:
        if k in sc:
            out[short] = f"{float(np.mean(sc[k])):.3g}"
    return out
