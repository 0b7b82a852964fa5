"""A small on-disk cache of derived facts of a model (JSON values keyed by a content digest).

Building a ``JoystickEnv`` traces ``mjx.step`` and the morphology edit once per model to find
which System leaves must be stored per env (``JoystickEnv._analyse_model``): 3-5 s per model on
2 cores, paid again by every process -- each launch script, each evaluation of the four robots,
each test worker and subprocess. The result depends only on the model and the code, so it is
kept on disk under a key that digests both:

* the caller's parts (e.g. the MuJoCo model's binary MJB dump, the env settings that enter);
* the installed jax and mujoco versions and a digest of every ``mcarl/**/*.py`` source file, so
  that any change of the code or of a dependency is a different key (a stale entry is never
  read; it is simply not found).

Directory: ``$MCARL_CACHE_DIR`` (default ``~/.cache/mcarl``), entries under
``<dir>/<kind>/<key>.json``; ``MCARL_CACHE_DIR=0`` turns the cache off. Writes are atomic
(a temporary file in the same directory, then ``os.replace``), so concurrent processes never
read a torn entry; an unreadable entry is treated as missing and written again. Nothing here
is read inside a traced function: the cache only saves start-up time and never changes a result
(tests/test_env.py checks a cached analysis against a fresh one).
"""
from __future__ import annotations

import functools
import hashlib
import json
import logging
import os
import tempfile
from importlib.metadata import version
from typing import Any, Optional

_LOG = logging.getLogger("mcarl")
_PACKAGE = os.path.dirname(os.path.abspath(__file__))


def cache_dir() -> Optional[str]:
    """The cache's root directory, or None when ``MCARL_CACHE_DIR=0``."""
    d = os.environ.get("MCARL_CACHE_DIR", "")
    if d == "0":
        return None
    return d or os.path.join(os.path.expanduser("~"), ".cache", "mcarl")


@functools.lru_cache(maxsize=1)
def code_digest() -> str:
    """sha1 of every mcarl source file (path and content) and the jax / mujoco versions."""
    h = hashlib.sha1()
    for pkg in ("jax", "jaxlib", "mujoco", "mujoco-mjx"):
        try:
            h.update(f"{pkg}={version(pkg)};".encode())
        except Exception:  # noqa: BLE001 - not installed: part of the key as such
            h.update(f"{pkg}=none;".encode())
    for root, dirs, files in os.walk(_PACKAGE):
        dirs[:] = sorted(d for d in dirs if d != "__pycache__")
        for f in sorted(files):
            if f.endswith(".py"):
                path = os.path.join(root, f)
                h.update(os.path.relpath(path, _PACKAGE).encode())
                with open(path, "rb") as fh:
                    h.update(hashlib.sha1(fh.read()).digest())
    return h.hexdigest()


def key(*parts: Any) -> str:
    """A cache key: the digest of ``parts`` (bytes as they are, anything else by ``repr``) and
    of :func:`code_digest`."""
    h = hashlib.sha1(code_digest().encode())
    for p in parts:
        b = p if isinstance(p, (bytes, bytearray)) else repr(p).encode()
        h.update(len(b).to_bytes(8, "little"))
        h.update(b)
    return h.hexdigest()


def _path(kind: str, k: str) -> Optional[str]:
    root = cache_dir()
    return None if root is None else os.path.join(root, kind, k + ".json")


def load(kind: str, k: str) -> Optional[Any]:
    """The value stored under (``kind``, ``k``), or None (no entry, cache off, unreadable)."""
    path = _path(kind, k)
    if path is None or not os.path.exists(path):
        return None
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, ValueError) as e:
        _LOG.warning("mcarl cache: unreadable entry %s (%s); computing it again", path, e)
        return None


def store(kind: str, k: str, value: Any) -> None:
    """Write ``value`` (JSON-able) under (``kind``, ``k``) atomically; a failure to write (a
    read-only home, a full disk) is logged and otherwise ignored."""
    path = _path(kind, k)
    if path is None:
        return
    try:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=os.path.dirname(path), suffix=".tmp")
        try:
            with os.fdopen(fd, "w") as f:
                json.dump(value, f)
            os.replace(tmp, path)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise
    except OSError as e:
        _LOG.warning("mcarl cache: could not write %s (%s)", path, e)
