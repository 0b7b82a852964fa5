#!/usr/bin/env bash
# Install what headless MuJoCo rendering (mcarl/render.py) needs; idempotent.
#   * Debian/Ubuntu packages for a headless OpenGL context: EGL (libegl1 libgles2 libegl-mesa0)
#     and, as a fallback, OSMesa (libosmesa6). Only missing ones are installed (apt-get, as root
#     or through sudo).
#   * The Python 'render' extra of setup.py (imageio-ffmpeg ships its own ffmpeg binary) into
#     the active environment, if missing.
# Then checks that a frame renders and prints the backend mcarl.render picks.
set -euo pipefail
cd "$(dirname "$0")/.."

PKGS=(libegl1 libgles2 libegl-mesa0 libosmesa6)
missing=()
if command -v dpkg-query >/dev/null 2>&1; then
  for p in "${PKGS[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
  done
  if ((${#missing[@]})); then
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    echo "installing: ${missing[*]}"
    $SUDO apt-get update -q
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q --no-install-recommends "${missing[@]}"
  else
    echo "GL packages present: ${PKGS[*]}"
  fi
else
  echo "not a Debian system: install EGL (libEGL + Mesa) or OSMesa with your package manager" >&2
fi

PY=${PYTHON:-python}
if ! "$PY" -c "import imageio_ffmpeg, PIL" 2>/dev/null; then
  echo "installing the 'render' extra"
  "$PY" -m pip install -q -e ".[render]"
fi

"$PY" - <<'PYEOF'
from mcarl import render
backend = render.ensure_gl_backend()
import mujoco
m = mujoco.MjModel.from_xml_string(
    "<mujoco><worldbody><light pos='0 0 2'/><geom type='sphere' size='.2'/></worldbody></mujoco>")
frame = render.render_frames(m, m.qpos0[None], width=64, height=48, camera=-1)[0]
assert frame.max() > 0
print(f"headless rendering works: MUJOCO_GL={backend}")
PYEOF
