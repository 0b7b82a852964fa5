"""Checkpoints of the whole training state: a thin layer over ``orbax.checkpoint``.

What is saved
-------------
One checkpoint per training step ``step`` holds two items:

* ``state``: an arbitrary pytree -- ``flax.struct`` dataclasses, dicts, lists, tuples and
  NamedTuples (optax optimiser states), ``jax.Array`` leaves of any dtype (including typed PRNG
  keys from ``jax.random.key`` and raw ``uint32`` keys from ``jax.random.PRNGKey``), NumPy arrays
  and Python ``int``/``float`` scalars. Leaves may carry leading batch axes (e.g. one axis of N
  seeds from ``vmap(train)``); they are stored as ordinary arrays. Static dataclass fields
  (``flax.struct.field(pytree_node=False)``) are not leaves: they are not saved and come back
  from the restore template.
* ``metadata``: a JSON object -- typically ``{"config": cfg.to_dict(), ...}``. The keys
  ``step`` (int) and ``saved_unix_time`` (float, ``time.time()`` at save) are added unless the
  caller gives them.

On disk (orbax's standard layout, OCDBT + zarr arrays)::

    <directory>/<step>/state/...           the arrays (StandardCheckpointHandler)
    <directory>/<step>/metadata/metadata   the JSON object (JsonCheckpointHandler)
    <directory>/<step>/commit_success.txt  written just before the final rename

Atomicity
---------
orbax writes every checkpoint into ``<directory>/<step>.orbax-checkpoint-tmp-<n>/`` and, once all
items are written and flushed, renames that directory to ``<directory>/<step>``
(``orbax.checkpoint._src.path.atomicity.AtomicRenameTemporaryPath``, the default on local and
POSIX file systems). A rename within one directory is atomic on POSIX, so ``<directory>/<step>``
either does not exist or is complete: a process killed mid-save leaves only the ``*-tmp-*``
directory, which is never listed as a step and is deleted the next time a manager is opened on
the directory (``cleanup_tmp_directories=True``). ``tests/test_checkpoint.py`` kills a saving
process just before the rename and checks that the previous checkpoint is the latest and
restores bit for bit.

Retention
---------
After each save the oldest checkpoints beyond ``keep`` are removed. A recursive delete is not
atomic, so a process killed mid-delete would leave a half-deleted ``<directory>/<step>`` that
still looks like a checkpoint. orbax is therefore told (``todelete_subdir``) to first *rename*
the step into ``<directory>/.trash/`` (atomic), and this module empties ``.trash`` after each
save, at :func:`close` and when a manager is opened. Between saves ``keep + 1`` checkpoints
may be on disk for a moment; at least ``keep`` complete ones always are (once written).

Asynchronous saves and process exit
-----------------------------------
With ``async_save=True`` (default), :func:`save` returns once the arrays have been copied to
host memory; the write to disk runs in a background thread. The caller may therefore donate or
overwrite the device buffers right after ``save`` returns, but must call :func:`wait` (or
:func:`close`, or use :func:`open_manager` as a context manager) before the process exits,
otherwise the last checkpoint is silently lost (it stays a tmp directory). orbax also
waits for the previous save at the start of the next one, so at most one save is in flight.

Restoring
---------
:func:`restore` takes a template ``like`` -- either a concrete state (e.g. the freshly
initialised one) or an abstract one from ``jax.eval_shape(init_fn, ...)`` -- and returns a state
with exactly its pytree structure, shapes, dtypes, weak types and shardings. A template whose
structure, shapes or dtypes differ from the stored ones raises :class:`TemplateMismatchError`
(a ``ValueError``) naming the leaf (orbax would otherwise silently cast dtypes). Without a
template the stored tree comes back as nested dicts/lists of arrays. :func:`restore_newest`'s
``fill`` names template leaves (held in dicts) that may be missing from the checkpoint: they are
taken from the template and listed in ``Restored.filled`` (a resumed run whose code has added a
logging accumulator since, ``mcarl.run``).

Unreadable checkpoints
----------------------
The rename makes a step directory complete, not intact: a disk error, a full disk that an
external tool "repaired", a copy cut short or a stray write can still leave a listed step whose
files cannot be read (or whose arrays fail the caller's ``check``). :func:`restore` and
:func:`restore_metadata` without an explicit ``step`` therefore try the steps newest first: each
one that cannot be read is logged as a warning naming its path and the next older one is tried;
if none can be read, :class:`UnreadableCheckpointError` lists every path tried with its error.
A template that does not match (:class:`TemplateMismatchError`) is not corruption (every step of
a run has the same structure): it is raised at once. An explicit ``step`` is read or fails,
never replaced by another. :func:`restore_newest` also reports which steps were skipped, and
:func:`quarantine` moves such a step out of the way (into ``<directory>/.unreadable/``, kept for
inspection) so that a resumed run can save that step again (saves never overwrite).

Resume pattern (what ``launch/train.py --resume`` does)::

    with checkpoint.open_manager(workdir / "ckpt", keep=3) as mgr:
        state = init(key)                       # also the restore template
        start = 0
        if resume and checkpoint.latest_step(mgr) is not None:
            state, meta = checkpoint.restore(mgr, like=state)
            start = meta["step"]
        for it in range(start, n_iters):
            state = train_step(state)           # jitted, fed its own output
            checkpoint.save(mgr, it + 1, state, {"config": cfg.to_dict()})
    # leaving the block waits for the last asynchronous save
"""
from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import os
import shutil
import time
from collections.abc import Callable, Iterator, Mapping
from typing import Any, NamedTuple

import jax
import numpy as np
import orbax.checkpoint as ocp

try:  # jax has no public way to set weak_type; without it restored leaves are strongly typed
    from jax._src.lax.lax import _convert_element_type
except ImportError:  # pragma: no cover
    _convert_element_type = None

STATE = "state"
METADATA = "metadata"
TRASH = ".trash"  # old steps are renamed in here, then deleted (see "Retention" above)
UNREADABLE = ".unreadable"  # quarantine() renames unreadable steps in here (never deleted)

_LOG = logging.getLogger(__name__)

__all__ = [
    "make_manager",
    "open_manager",
    "save",
    "wait",
    "close",
    "latest_step",
    "all_steps",
    "restore",
    "restore_newest",
    "restore_partial",
    "restore_metadata",
    "quarantine",
    "step_path",
    "to_jsonable",
    "TemplateMismatchError",
    "UnreadableCheckpointError",
]


class TemplateMismatchError(ValueError):
    """The restore template's structure, shapes or dtypes differ from the stored tree."""


class UnreadableCheckpointError(RuntimeError):
    """No checkpoint of a directory could be read; ``tried`` lists (step, path, error)."""

    def __init__(self, message: str, tried: list[tuple[int, str, str]]):
        super().__init__(message)
        self.tried = tried


class Restored(NamedTuple):
    """What :func:`restore_newest` read, and the newer steps it had to skip."""

    state: Any
    metadata: dict
    step: int
    unreadable: tuple[tuple[int, str, str], ...]  # (step, path, error), newest first
    filled: tuple[str, ...] = ()  # template leaves the checkpoint lacks, taken from ``like``


def _check_positive_int(name: str, value: Any, *, allow_none: bool = False) -> None:
    if value is None and allow_none:
        return
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        allowed = "a positive int or None" if allow_none else "a positive int"
        raise ValueError(f"{name} must be {allowed}; got {value!r}")


def _check_step(step: Any) -> int:
    if isinstance(step, bool) or not isinstance(step, (int, np.integer)) or step < 0:
        raise ValueError(f"step must be a non-negative int; got {step!r}")
    return int(step)


def _purge_trash(directory: str) -> None:
    """Delete the step directories orbax has (atomically) renamed into ``<directory>/TRASH``.

    Each entry appeared by a rename, so it is complete when listed; one half-deleted by a killed
    process is finished off here the next time.
    """
    trash = os.path.join(directory, TRASH)
    if os.path.isdir(trash):
        for name in os.listdir(trash):
            shutil.rmtree(os.path.join(trash, name), ignore_errors=True)


def make_manager(
    directory: str | os.PathLike,
    *,
    keep: int | None = 3,
    save_interval_steps: int = 1,
    async_save: bool = True,
    read_only: bool = False,
) -> ocp.CheckpointManager:
    """Open (and create unless ``read_only``) a checkpoint directory.

    Args:
      directory: where the step directories live; made absolute.
      keep: number of most recent checkpoints kept (older ones are deleted after each save);
        ``None`` keeps all.
      save_interval_steps: :func:`save` only writes steps that are multiples of this
        (``force=True`` overrides).
      async_save: write to disk in a background thread (see the module docstring).
      read_only: never write or delete (e.g. for evaluation of a running job's directory).
    """
    if not isinstance(directory, (str, os.PathLike)) or not os.fspath(directory):
        raise ValueError(f"directory must be a non-empty path; got {directory!r}")
    _check_positive_int("keep", keep, allow_none=True)
    _check_positive_int("save_interval_steps", save_interval_steps)
    directory = os.path.abspath(os.fspath(directory))
    if read_only and not os.path.isdir(directory):
        raise FileNotFoundError(f"checkpoint directory {directory} does not exist")
    if not read_only:
        _purge_trash(directory)
    options = ocp.CheckpointManagerOptions(
        max_to_keep=keep,
        todelete_subdir=None if read_only else TRASH,
        save_interval_steps=int(save_interval_steps),
        enable_async_checkpointing=bool(async_save),
        cleanup_tmp_directories=not read_only,
        create=not read_only,
        read_only=bool(read_only),
    )
    return ocp.CheckpointManager(
        directory,
        options=options,
        item_handlers={
            STATE: ocp.StandardCheckpointHandler(),
            METADATA: ocp.JsonCheckpointHandler(),
        },
    )


@contextlib.contextmanager
def open_manager(directory: str | os.PathLike, **kwargs) -> Iterator[ocp.CheckpointManager]:
    """:func:`make_manager` as a context manager that waits for pending saves and closes."""
    manager = make_manager(directory, **kwargs)
    try:
        yield manager
    finally:
        close(manager)


def to_jsonable(obj: Any) -> Any:
    """Convert ``obj`` to plain JSON types (dict/list/str/int/float/bool/None).

    Handles ml_collections ``ConfigDict`` (``to_dict``), dataclasses, mappings, tuples/lists,
    NumPy/JAX scalars and small arrays (to nested lists), paths. Raises ``TypeError`` naming
    the offending key path for anything else.
    """

    def conv(x: Any, path: str) -> Any:
        if x is None or isinstance(x, (bool, str)):
            return x
        if isinstance(x, (int, np.integer)):
            return int(x)
        if isinstance(x, (float, np.floating)):
            x = float(x)
            if not math.isfinite(x):
                raise TypeError(f"metadata{path}: non-finite float {x} is not valid JSON")
            return x
        if hasattr(x, "to_dict") and callable(x.to_dict):  # ml_collections.ConfigDict
            return conv(x.to_dict(), path)
        if dataclasses.is_dataclass(x) and not isinstance(x, type):
            return {f.name: conv(getattr(x, f.name), f"{path}.{f.name}") for f in
                    dataclasses.fields(x)}
        if isinstance(x, Mapping):
            out = {}
            for k, v in x.items():
                if not isinstance(k, (str, int)):
                    raise TypeError(f"metadata{path}: key {k!r} must be str or int")
                out[str(k)] = conv(v, f"{path}[{k!r}]")
            return out
        if isinstance(x, (list, tuple)):
            return [conv(v, f"{path}[{i}]") for i, v in enumerate(x)]
        if isinstance(x, os.PathLike):
            return os.fspath(x)
        if isinstance(x, (np.ndarray, jax.Array)) and not jax.dtypes.issubdtype(
            x.dtype, jax.dtypes.prng_key
        ):
            return conv(np.asarray(x).tolist(), path)
        raise TypeError(f"metadata{path}: {type(x).__name__} is not JSON-serialisable")

    return conv(obj, "")


def save(
    manager: ocp.CheckpointManager,
    step: int,
    state: Any,
    metadata: Mapping[str, Any] | None = None,
    *,
    force: bool = False,
) -> bool:
    """Checkpoint ``state`` and ``metadata`` as ``step``.

    Returns True if a save was started, False if it was skipped because ``step`` is not a
    multiple of ``save_interval_steps`` (and not ``force``) or because ``step`` already has a
    checkpoint (checkpoints are never overwritten; a final save after a periodic one at the same
    step is a no-op). With async saves the write may still be in flight: see :func:`wait`.
    """
    step = _check_step(step)
    if metadata is not None and not isinstance(metadata, Mapping):
        raise ValueError(f"metadata must be a mapping or None; got {type(metadata).__name__}")
    if step in manager.all_steps():  # includes a step whose save is still in flight
        return False
    meta = to_jsonable(dict(metadata or {}))
    meta.setdefault("step", step)
    meta.setdefault("saved_unix_time", time.time())
    started = manager.save(
        step,
        args=ocp.args.Composite(
            **{STATE: ocp.args.StandardSave(_strip_empty(state)),
               METADATA: ocp.args.JsonSave(meta)}
        ),
        force=force,
    )
    # orbax's save first waited for the previous save and its retention renames: purge them
    _purge_trash(os.fspath(manager.directory))
    return bool(started)


def wait(manager: ocp.CheckpointManager) -> None:
    """Block until every asynchronous save of ``manager`` is on disk (renamed into place)."""
    manager.wait_until_finished()


def close(manager: ocp.CheckpointManager) -> None:
    """Wait for pending saves, then release the manager's threads."""
    manager.wait_until_finished()
    manager.close()
    if not getattr(getattr(manager, "_options", None), "read_only", False):
        _purge_trash(os.fspath(manager.directory))


def latest_step(manager: ocp.CheckpointManager) -> int | None:
    """The newest complete checkpoint's step, or None if the directory has none.

    Waits for this manager's own pending save first, then re-lists the directory (so steps
    written by another process are seen).
    """
    manager.wait_until_finished()
    manager.reload()
    return manager.latest_step()


def all_steps(manager: ocp.CheckpointManager) -> list[int]:
    """All complete checkpoints' steps, ascending (waits for pending saves, re-lists)."""
    manager.wait_until_finished()
    manager.reload()
    return sorted(manager.all_steps())


def _resolve_step(manager: ocp.CheckpointManager, step: int | None) -> int:
    steps = all_steps(manager)
    if not steps:
        raise FileNotFoundError(f"no checkpoint in {manager.directory}")
    if step is None:
        return steps[-1]
    step = _check_step(step)
    if step not in steps:
        raise ValueError(f"step {step} has no checkpoint in {manager.directory}; have {steps}")
    return step


def _path_str(path: tuple) -> str:
    """Key path -> orbax's dotted leaf name (``opt.1.0.mu.w``)."""
    parts = []
    for k in path:
        for attr in ("name", "key", "idx"):
            if hasattr(k, attr):
                parts.append(str(getattr(k, attr)))
                break
        else:
            parts.append(str(k))
    return ".".join(parts)


def _check_template(stored_tree: Any, like: Any) -> None:
    """Raise ValueError if ``like`` does not match the stored tree leaf for leaf."""
    stored = {_path_str(p): m for p, m in jax.tree_util.tree_flatten_with_path(stored_tree)[0]}
    wanted = {_path_str(p): x for p, x in jax.tree_util.tree_flatten_with_path(like)[0]}
    missing = sorted(set(wanted) - set(stored))
    extra = sorted(set(stored) - set(wanted))
    if missing or extra:
        raise TemplateMismatchError(
            "restore template does not match the checkpoint: "
            f"leaves only in the template: {missing[:8]}; only in the checkpoint: {extra[:8]}"
        )
    for name, x in wanted.items():
        meta = stored[name]
        if isinstance(x, (bool, int, float, complex)):
            continue  # Python scalars are restored as the template's Python type
        shape, dtype = tuple(np.shape(x)), getattr(x, "dtype", None)
        if dtype is not None and jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key):
            # typed keys are stored as their key data: shape + impl key shape, uint32
            data = jax.eval_shape(jax.random.key_data, x)
            shape, dtype = tuple(data.shape), data.dtype
        if tuple(meta.shape) != shape:
            raise TemplateMismatchError(
                f"restore template leaf {name!r} has shape {shape}, checkpoint has {meta.shape}"
            )
        if type(meta).__name__ == "ScalarMetadata":
            # a Python scalar was saved (as int64/float64); an abstract template holds it as
            # a 0-d int32/float32 array: accept the same kind (integer vs floating)
            if dtype is not None and np.dtype(meta.dtype).kind.replace("u", "i") != np.dtype(
                dtype
            ).kind.replace("u", "i"):
                raise TemplateMismatchError(
                    f"restore template leaf {name!r} has dtype {np.dtype(dtype)}, checkpoint "
                    f"has a Python {'int' if np.dtype(meta.dtype).kind in 'iu' else 'float'}"
                )
            continue
        stored_dtype = np.dtype(meta.dtype)
        if isinstance(x, jax.ShapeDtypeStruct):
            # jax.eval_shape turns a NumPy float64/int64 leaf into float32/int32 (x64 off)
            stored_dtype = np.dtype(jax.dtypes.canonicalize_dtype(stored_dtype))
        if dtype is not None and stored_dtype != np.dtype(dtype):
            raise TemplateMismatchError(
                f"restore template leaf {name!r} has dtype {np.dtype(dtype)}, "
                f"checkpoint has {np.dtype(meta.dtype)}"
            )


def _is_empty(x: Any) -> bool:
    """A zero-size array leaf (e.g. mjx Data.act of a model without actuator state).

    orbax refuses to save zero-size arrays; they carry no information, so they are left out of
    the checkpoint and re-created (zeros of the template's shape and dtype) on restore.
    """
    return isinstance(x, (jax.Array, np.ndarray, jax.ShapeDtypeStruct)) and int(
        np.prod(np.shape(x))) == 0 and not _is_key(x)


def _strip_empty(tree: Any) -> Any:
    return jax.tree.map(lambda x: None if _is_empty(x) else x, tree)


def _refill_empty(restored: Any, like: Any, gaps: list[bool] | None = None) -> Any:
    """``restored`` with the template's structure: zero-size leaves re-created as zeros, and
    where ``gaps`` marks a leaf the checkpoint lacks, the template's own value (zeros for an
    abstract template)."""
    leaves, treedef = jax.tree_util.tree_flatten(like)
    gaps = gaps or [False] * len(leaves)
    it = iter(jax.tree_util.tree_leaves(restored))

    def take(x, gap):
        if _is_empty(x) or (gap and isinstance(x, jax.ShapeDtypeStruct)):
            return jax.numpy.zeros(np.shape(x), x.dtype)
        return x if gap else next(it)

    out = [take(x, g) for x, g in zip(leaves, gaps)]
    return jax.tree_util.tree_unflatten(treedef, out)


def _is_key(x: Any) -> bool:
    dtype = getattr(x, "dtype", None)
    return dtype is not None and jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key)


def _conform(restored: Any, like: Any) -> Any:
    """Make each restored leaf the same kind of object as its template leaf.

    orbax restores typed PRNG keys as typed keys (and raw ones as raw) whatever the template
    says, gives NumPy arrays for abstract 0-d templates and drops weak types. Converting here
    keeps the restored state's abstract signature equal to the template's, so a jitted train
    step compiled for the template is not recompiled after a resume.
    """

    def fix(r: Any, t: Any) -> Any:
        if not isinstance(t, (jax.Array, jax.ShapeDtypeStruct)):
            return r  # Python scalars, NumPy arrays: orbax already returns the template's type
        if _is_key(t) and not _is_key(r):
            impl = jax.random.key_impl(t) if isinstance(t, jax.Array) else t.dtype._impl
            r = jax.random.wrap_key_data(r, impl=impl)
        elif _is_key(r) and not _is_key(t):
            r = jax.random.key_data(r)
        if not isinstance(r, jax.Array):
            sharding = getattr(t, "sharding", None)
            r = jax.device_put(r, sharding) if sharding is not None else jax.numpy.asarray(r)
        if _convert_element_type is not None and getattr(t, "weak_type", False):
            r = _convert_element_type(r, r.dtype, weak_type=True)
        return r

    return jax.tree.map(fix, restored, like)


def step_path(manager: ocp.CheckpointManager, step: int) -> str:
    """The directory of ``step`` (orbax's default step names: the plain number)."""
    return os.path.join(os.fspath(manager.directory), str(int(step)))


def _missing_fillable(stored_tree: Any, flat_like: list,
                      fill: Callable[[str], bool] | None) -> list[bool]:
    """Per (path, leaf) of the flattened template: True where the checkpoint lacks the leaf
    and ``fill`` accepts its dotted name (see :func:`restore_newest`)."""
    if fill is None:
        return [False] * len(flat_like)
    stored = {_path_str(p) for p, _ in jax.tree_util.tree_flatten_with_path(stored_tree)[0]}
    return [not _is_empty(x) and _path_str(p) not in stored and bool(fill(_path_str(p)))
            for p, x in flat_like]


def _without(tree: Any, drop: set, prefix: tuple = ()) -> Any:
    """``tree`` without the dict entries at the key paths ``drop`` (paths of leaves held in
    dicts, e.g. an env state's ``metrics['x']``)."""
    if not drop or not any(p[:len(prefix)] == prefix for p in drop):
        return tree
    if isinstance(tree, dict):
        return {k: _without(v, drop, prefix + (jax.tree_util.DictKey(k),))
                for k, v in tree.items() if prefix + (jax.tree_util.DictKey(k),) not in drop}
    kids, treedef = jax.tree_util.tree_flatten_with_path(tree, is_leaf=lambda x: x is not tree)
    if not kids or treedef.num_leaves == 1 and kids[0][1] is tree:
        return tree
    return jax.tree_util.tree_unflatten(
        treedef, [_without(x, drop, prefix + p) for p, x in kids])


def _read_step(manager: ocp.CheckpointManager, step: int, like: Any,
               check: Callable[[Any], None] | None,
               fill: Callable[[str], bool] | None = None) -> tuple[Any, dict, tuple[str, ...]]:
    full_like, filled = like, ()
    if like is None:
        state_args = ocp.args.StandardRestore()
    else:
        stored_tree = manager.item_metadata(step)[STATE].tree
        flat = jax.tree_util.tree_flatten_with_path(like)[0]
        gaps = _missing_fillable(stored_tree, flat, fill)
        paths = [p for p, _ in flat]
        filled = tuple(_path_str(p) for p, g in zip(paths, gaps) if g)
        # a gap's dict entry is left out of the restore item (the stored dict has no such
        # key) and refilled from the template below
        like = _strip_empty(_without(like, {p for p, g in zip(paths, gaps) if g}))
        _check_template(stored_tree, like)
        state_args = ocp.args.StandardRestore(like)
    out = manager.restore(
        step,
        args=ocp.args.Composite(**{STATE: state_args, METADATA: ocp.args.JsonRestore()}),
    )
    if like is None:
        state = out[STATE]
    else:
        state = _refill_empty(_conform(out[STATE], like), full_like, gaps)
    if check is not None:
        check(state)
    return state, dict(out[METADATA]), filled


def _newest_readable(manager: ocp.CheckpointManager, read: Callable[[int], Any],
                     what: str) -> tuple[Any, int, tuple[tuple[int, str, str], ...]]:
    """``read(step)`` of the newest step it succeeds on (see "Unreadable checkpoints")."""
    steps = all_steps(manager)
    if not steps:
        raise FileNotFoundError(f"no checkpoint in {manager.directory}")
    tried: list[tuple[int, str, str]] = []
    for step in reversed(steps):
        try:
            return read(step), step, tuple(tried)
        except TemplateMismatchError:
            raise
        except Exception as e:  # noqa: BLE001 - any failure to read is "unreadable"
            path = step_path(manager, step)
            err = f"{type(e).__name__}: {str(e)[:500]}"
            tried.append((step, path, err))
            older = [s for s in steps if s < step]
            _LOG.warning("checkpoint %s cannot be read (%s) %s: %s", path, what,
                         f"-- falling back to step {older[-1]}" if older else
                         "-- no older checkpoint left", err)
    listing = "\n".join(f"  {path}: {err}" for _, path, err in tried)
    raise UnreadableCheckpointError(
        f"none of the {len(tried)} checkpoints in {manager.directory} can be read ({what}); "
        f"tried, newest first:\n{listing}", tried)


def restore_newest(
    manager: ocp.CheckpointManager, like: Any = None, *,
    check: Callable[[Any], None] | None = None,
    fill: Callable[[str], bool] | None = None,
) -> Restored:
    """Restore the newest checkpoint that can be read (see "Unreadable checkpoints").

    Args:
      like: restore template, as for :func:`restore`.
      check: called with each restored state; an exception rejects the step like a read
        error (e.g. non-finite parameters, which a guarded training loop never saves).
      fill: called with the dotted name (``env_state.info.ep_sums.x``) of each template leaf
        the checkpoint lacks; where it returns True the leaf is taken from ``like`` instead of
        failing the template check (a resumed run whose code added a logging accumulator).
        Every other difference still raises :class:`TemplateMismatchError`.
    Returns:
      ``Restored(state, metadata, step, unreadable, filled)``; ``unreadable`` lists the newer
      steps skipped, each ``(step, path, error)``; ``filled`` the leaves taken from ``like``.
    Raises:
      FileNotFoundError: the directory holds no checkpoint.
      TemplateMismatchError: ``like`` does not match the stored tree (not a fallback case).
      UnreadableCheckpointError: no step can be read; the message lists every path tried.
    """
    (state, meta, filled), step, skipped = _newest_readable(
        manager, lambda s: _read_step(manager, s, like, check, fill), "restore")
    return Restored(state, meta, step, skipped, filled)


def restore(
    manager: ocp.CheckpointManager, like: Any = None, step: int | None = None, *,
    check: Callable[[Any], None] | None = None,
) -> tuple[Any, dict]:
    """Restore ``(state, metadata)`` of ``step`` (default: the newest that can be read).

    Args:
      like: template -- a concrete state or an abstract one (``jax.eval_shape``); the result
        has its exact pytree structure, shapes, dtypes, weak types and shardings. ``None``
        returns the stored tree as nested dicts/lists.
      step: the step to read; ``None``: the newest readable one, falling back past unreadable
        newer ones with a warning each (:func:`restore_newest`).
      check: see :func:`restore_newest`; with an explicit ``step`` its exception propagates.
    Raises:
      FileNotFoundError: the directory holds no checkpoint.
      ValueError: ``step`` has no checkpoint, or ``like`` does not match the stored tree
        (:class:`TemplateMismatchError`).
      UnreadableCheckpointError: ``step=None`` and no checkpoint can be read.
    """
    if step is None:
        got = restore_newest(manager, like, check=check)
        return got.state, got.metadata
    return _read_step(manager, _resolve_step(manager, step), like, check)[:2]


def restore_metadata(manager: ocp.CheckpointManager, step: int | None = None) -> dict:
    """Only the JSON metadata of ``step`` (default: the newest whose metadata can be read);
    reads no arrays."""

    def read(s: int) -> dict:
        out = manager.restore(s, args=ocp.args.Composite(**{METADATA: ocp.args.JsonRestore()}))
        return dict(out[METADATA])

    if step is None:
        return _newest_readable(manager, read, "metadata")[0]
    return read(_resolve_step(manager, step))


def quarantine(manager: ocp.CheckpointManager, step: int) -> str:
    """Move the (unreadable) ``step`` to ``<directory>/.unreadable/<step>[-<n>]``; returns it.

    A rename (atomic, nothing deleted: the files stay for inspection). Afterwards the step is
    no longer listed, so a resumed run that falls back past it saves that step again instead
    of skipping the save (saves never overwrite).
    """
    if getattr(getattr(manager, "_options", None), "read_only", False):
        raise ValueError(f"quarantine: the manager of {manager.directory} is read-only")
    step = _check_step(step)
    manager.wait_until_finished()
    src = step_path(manager, step)
    dest_dir = os.path.join(os.fspath(manager.directory), UNREADABLE)
    os.makedirs(dest_dir, exist_ok=True)
    dest, n = os.path.join(dest_dir, str(step)), 1
    while os.path.exists(dest):
        dest, n = os.path.join(dest_dir, f"{step}-{n}"), n + 1
    os.rename(src, dest)
    manager.reload()
    _LOG.warning("moved unreadable checkpoint %s to %s", src, dest)
    return dest


def restore_partial(
    manager: ocp.CheckpointManager, like: Mapping[str, Any], step: int | None = None
) -> tuple[dict, dict]:
    """Restore only some top-level entries of a checkpoint's state, and its metadata.

    ``like`` maps names of top-level state fields (e.g. ``{"params": ..., "normalizer": ...}``
    of a TrainState) to templates as in :func:`restore`; only those arrays are read (orbax's
    ``partial_restore``), so the rest of the stored state -- whose layout may have changed
    since the run was written -- is never needed (``mcarl.api.load_policy``). ``step``
    default: the newest that can be read (unreadable newer ones are skipped with a warning,
    see "Unreadable checkpoints"). Returns ``({name: restored}, metadata)``. A template that
    does not match the stored entries (or a name the checkpoint lacks) raises
    :class:`TemplateMismatchError` (a ``ValueError``).
    """
    if step is None:
        return _newest_readable(manager, lambda s: _restore_partial_step(manager, like, s),
                                "partial restore")[0]
    return _restore_partial_step(manager, like, _resolve_step(manager, step))


def _restore_partial_step(manager: ocp.CheckpointManager, like: Mapping[str, Any],
                          step: int) -> tuple[dict, dict]:
    like = dict(like)
    stored = manager.item_metadata(step)[STATE].tree
    missing = sorted(k for k in like if k not in stored)
    if missing:
        raise TemplateMismatchError(
            f"checkpoint state has no entries {missing}; it has {sorted(stored)}")
    stripped = _strip_empty(like)
    _check_template({k: stored[k] for k in like}, stripped)
    # arrays come back as NumPy and are put on the device as their templates say (_conform)
    restore_args = jax.tree.map(
        lambda x: ocp.RestoreArgs(restore_type=np.ndarray)
        if isinstance(x, (jax.Array, jax.ShapeDtypeStruct, np.ndarray)) else ocp.RestoreArgs(),
        stripped)
    path = os.path.join(os.fspath(manager.directory), str(step), STATE)
    ckptr = ocp.Checkpointer(ocp.PyTreeCheckpointHandler())
    try:
        out = ckptr.restore(path, args=ocp.args.PyTreeRestore(
            item=stripped, restore_args=restore_args, partial_restore=True))
    finally:
        ckptr.close()
    state = _refill_empty(_conform(out, stripped), like)
    return dict(state), restore_metadata(manager, step)
