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
