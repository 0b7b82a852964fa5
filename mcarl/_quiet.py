"""Quiet third-party imports (issue 12: every run printed "Failed to import warp" twice).

``mujoco.mjx`` prints (to stdout, unconditionally) that the optional GPU backend ``warp`` is
missing. :func:`import_mjx` imports it once with stdout captured and hands the text to the
``mcarl`` logger at DEBUG level; ``MCARL_VERBOSE_IMPORTS=1`` lets it through unchanged.
"""
from __future__ import annotations

import contextlib
import io
import logging
import os
import sys


def import_mjx() -> None:
    """Import ``mujoco.mjx`` with its import-time prints captured (no-op once imported)."""
    if "mujoco.mjx" in sys.modules or os.environ.get("MCARL_VERBOSE_IMPORTS"):
        return
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        import mujoco.mjx  # noqa: F401
    if buf.getvalue().strip():
        logging.getLogger("mcarl").debug("mujoco.mjx import: %s", buf.getvalue().strip())


# INFO records of JAX / MJX that every launch script printed through absl's handler: MJX's
# "Using JAX default device" for every model or data it puts on the device, and JAX's probe of
# backends this machine does not have ("Unable to initialize backend 'tpu'" ...).
_NOISE = ("Using JAX default device", "Unable to initialize backend")


class _InfoNoiseToDebug(logging.Filter):
    def filter(self, record):
        if record.levelno == logging.INFO and record.getMessage().startswith(_NOISE):
            record.levelno, record.levelname = logging.DEBUG, "DEBUG"
            return logging.getLogger().isEnabledFor(logging.DEBUG)
        return True


def quiet_logs() -> None:
    """Demote the records in ``_NOISE`` to DEBUG on the root logger's handlers (absl's among
    them), once; ``MCARL_VERBOSE_IMPORTS=1`` keeps them."""
    if os.environ.get("MCARL_VERBOSE_IMPORTS"):
        return
    root = logging.getLogger()
    if not any(isinstance(f, _InfoNoiseToDebug) for f in root.filters):
        root.addFilter(_InfoNoiseToDebug())
    for h in root.handlers:
        if not any(isinstance(f, _InfoNoiseToDebug) for f in h.filters):
            h.addFilter(_InfoNoiseToDebug())
