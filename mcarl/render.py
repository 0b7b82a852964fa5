"""Headless MuJoCo rendering of qpos trajectories to frames, MP4/GIF videos and PNGs.

GL backend
----------
``mujoco.Renderer`` needs an OpenGL context. On a server without a display there are two
headless choices (``MUJOCO_GL``):

* ``egl``    -- GPU/Mesa EGL; Debian packages ``libegl1 libgles2 libegl-mesa0`` (Mesa's EGL
  renders on the CPU through llvmpipe when there is no GPU);
* ``osmesa`` -- pure-software Mesa; Debian package ``libosmesa6``.

mujoco reads ``MUJOCO_GL`` once, when it is first imported, and with it unset picks GLFW
(which needs an X display). :func:`ensure_gl_backend` therefore

1. keeps ``MUJOCO_GL`` if the user set it;
2. otherwise probes ``egl`` then ``osmesa`` in a short-lived subprocess (a failed attempt can
   leave PyOpenGL bound to the wrong platform, so the probe must not run in this process),
   takes the first that renders and exports ``MUJOCO_GL``/``PYOPENGL_PLATFORM`` (children
   inherit the choice and skip the probe);
3. if mujoco was already imported with another backend (every mcarl module imports
   mujoco), it points ``mujoco.rendering.classic.gl_context.GLContext`` -- the class
   ``mujoco.Renderer`` instantiates -- at the chosen backend's ``GLContext``
   (``mujoco.egl`` / ``mujoco.osmesa``), which is valid as long as PyOpenGL has not been
   imported yet for another platform.

``launch/setup_render.sh`` installs the Debian packages if they are missing.

Scene
-----
The MJCF from ``mcarl.systems`` is a simulation model (plain floor, one light). For videos,
:func:`decorate` edits an ``MjSpec`` copy of it: a checker floor material with grid lines (one
square = ``floor_square`` metres, so speed is readable), a gradient skybox, a slanted fill light (plus an
overhead shadow-casting one if the model has none), a softer headlight, the trunk in orange and
an offscreen buffer large enough for the requested frame size.
Physics fields are untouched, so ``qpos`` trajectories from the simulated model apply as is.
Geom group 3 (where ``mcarl.systems`` puts the trunk, thigh, calf and foot geoms) is made
visible by default.
"""
from __future__ import annotations

import copy
import os
import pathlib
import subprocess
import sys
from collections.abc import Iterable, Iterator, Sequence
from typing import Any

import numpy as np

HEADLESS_BACKENDS = ("egl", "osmesa")
_APT = {
    "egl": "libegl1 libgles2 libegl-mesa0",
    "osmesa": "libosmesa6",
}
_PROBE = """
import os, sys
os.environ["MUJOCO_GL"] = sys.argv[1]
os.environ["PYOPENGL_PLATFORM"] = sys.argv[1]
import mujoco
m = mujoco.MjModel.from_xml_string(
    "<mujoco><worldbody><light pos='0 0 1'/><geom type='sphere' size='.1'/></worldbody></mujoco>")
d = mujoco.MjData(m)
mujoco.mj_forward(m, d)
with mujoco.Renderer(m, 16, 16) as r:
    r.update_scene(d)
    assert r.render().max() > 0
print("ok")
"""


def _probe(backend: str, timeout: float = 60.0) -> tuple[bool, str]:
    """Render one tiny frame with ``backend`` in a subprocess; (works, error text)."""
    env = dict(os.environ)
    env.pop("PYOPENGL_PLATFORM", None)
    try:
        out = subprocess.run(
            [sys.executable, "-c", _PROBE, backend],
            env=env,
            capture_output=True,
            text=True,
            timeout=timeout,
        )
    except subprocess.TimeoutExpired:
        return False, f"probe timed out after {timeout} s"
    ok = out.returncode == 0 and out.stdout.strip().endswith("ok")
    return ok, "" if ok else (out.stderr.strip().splitlines() or ["(no output)"])[-1]


def _switch_loaded_mujoco(backend: str) -> None:
    """Point an already-imported mujoco at ``backend``'s GL context class (see docstring)."""
    gl_context = sys.modules.get("mujoco.rendering.classic.gl_context")
    if gl_context is None:
        return  # mujoco not imported yet: it will read MUJOCO_GL itself
    current = getattr(gl_context, "GLContext", None)
    if current is not None and current.__module__ == f"mujoco.{backend}":
        return
    platform = sys.modules.get("OpenGL.platform")
    if platform is not None and os.environ.get("PYOPENGL_PLATFORM", "").lower() != backend:
        raise RuntimeError(
            f"PyOpenGL was already imported for platform "
            f"{os.environ.get('PYOPENGL_PLATFORM')!r}, so MuJoCo cannot switch to "
            f"MUJOCO_GL={backend!r} in this process; set MUJOCO_GL={backend} before starting "
            "Python"
        )
    if backend == "egl":
        from mujoco.egl import GLContext
    elif backend == "osmesa":
        from mujoco.osmesa import GLContext
    else:  # glfw / glx: whatever mujoco picked at import is what the user asked for
        return
    gl_context.GLContext = GLContext


def ensure_gl_backend() -> str:
    """Choose a headless GL backend for ``mujoco.Renderer`` and return its name.

    Keeps a user-set ``MUJOCO_GL``; otherwise the first of ``egl``, ``osmesa`` that renders.
    Raises RuntimeError naming the Debian packages to install if neither works.
    """
    chosen = os.environ.get("MUJOCO_GL", "").strip().lower()
    if not chosen:
        errors = {}
        for backend in HEADLESS_BACKENDS:
            ok, err = _probe(backend)
            if ok:
                chosen = backend
                break
            errors[backend] = err
        else:
            detail = "; ".join(f"{b}: {e}" for b, e in errors.items())
            raise RuntimeError(
                "no headless OpenGL backend works for MuJoCo rendering "
                f"({detail}). Install EGL (apt-get install {_APT['egl']}) or OSMesa "
                f"(apt-get install {_APT['osmesa']}), e.g. with launch/setup_render.sh, or set "
                "MUJOCO_GL to a backend that works here"
            )
        os.environ["MUJOCO_GL"] = chosen
        if chosen in HEADLESS_BACKENDS:
            os.environ.setdefault("PYOPENGL_PLATFORM", chosen)
    if chosen in HEADLESS_BACKENDS:
        os.environ.setdefault("PYOPENGL_PLATFORM", chosen)
    _switch_loaded_mujoco(chosen)
    return chosen


# --------------------------------------------------------------------------------------------
# Scene


def decorate(
    model: Any,
    *,
    width: int = 640,
    height: int = 480,
    floor_square: float = 0.5,
    shadows: bool = True,
    shadow_size: int = 2048,
    multisample: int = 2,
    trunk_rgba: Sequence[float] = (0.85, 0.45, 0.15, 1.0),
):
    """MJCF string / ``MjSpec`` -> ``MjSpec`` copy with a video-friendly scene (see docstring).

    Plane geoms of the world body that have no material get the checker material; the floor's
    physics (size, friction, contact flags) is not changed. ``shadow_size`` (shadow map
    texels) and ``multisample`` (anti-aliasing samples) set speed vs looks. Measured with Mesa's
    CPU renderer (EGL on llvmpipe, 2 shared cores), 640x480 go1 frames per second:
    4096/4 -> 2.6, 2048/2 (default) -> 3-4, 1024/0 -> 9, no shadows -> 16. A GPU EGL driver
    is far faster.
    """
    import mujoco

    if isinstance(model, str):
        spec = mujoco.MjSpec.from_string(model)
    elif isinstance(model, mujoco.MjSpec):
        spec = model.copy()
    else:
        raise ValueError(
            f"model must be an MJCF string or a mujoco.MjSpec; got {type(model).__name__}"
        )
    if not floor_square > 0:
        raise ValueError(f"floor_square must be > 0 (metres); got {floor_square!r}")

    g = spec.visual.global_
    g.offwidth = max(int(g.offwidth), int(width))
    g.offheight = max(int(g.offheight), int(height))
    for name, v in (("shadow_size", shadow_size), ("multisample", multisample)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
            raise ValueError(f"{name} must be a non-negative int; got {v!r}")
    spec.visual.quality.shadowsize = int(shadow_size) if shadows else 0
    spec.visual.quality.offsamples = int(multisample)
    spec.visual.headlight.ambient = [0.25, 0.25, 0.25]
    spec.visual.headlight.diffuse = [0.45, 0.45, 0.45]
    spec.visual.headlight.specular = [0.1, 0.1, 0.1]

    names = {t.name for t in spec.textures} | {m.name for m in spec.materials}
    tex_floor, tex_sky, mat_floor = "mcarl_floor", "mcarl_sky", "mcarl_floor"
    if tex_floor not in names:
        spec.add_texture(
            name=tex_floor,
            type=mujoco.mjtTexture.mjTEXTURE_2D,
            builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
            mark=mujoco.mjtMark.mjMARK_EDGE,
            rgb1=[0.32, 0.36, 0.42],
            rgb2=[0.22, 0.25, 0.30],
            markrgb=[0.75, 0.78, 0.82],
            width=300,
            height=300,
        )
        spec.add_texture(
            name=tex_sky,
            type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
            builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
            rgb1=[0.55, 0.68, 0.82],
            rgb2=[0.05, 0.07, 0.10],
            width=512,
            height=3072,
        )
        mat = spec.add_material(name=mat_floor, reflectance=0.05)
        # texuniform: the texture repeats with the world length, one checker square per
        # 1 / texrepeat metres (measured top-down in tests/test_render.py)
        mat.texuniform = True
        mat.texrepeat = [1.0 / floor_square] * 2
        mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex_floor
    for geom in spec.worldbody.geoms:
        if geom.type == mujoco.mjtGeom.mjGEOM_PLANE and not geom.material:
            geom.material = mat_floor
            geom.rgba = [1.0, 1.0, 1.0, 1.0]
    # the trunk in a distinct colour when it has none (mcarl.systems leaves MuJoCo's grey)
    for body in spec.bodies:
        if body.name == "trunk":
            for geom in body.geoms:
                if not geom.material and np.allclose(geom.rgba, [0.5, 0.5, 0.5, 1.0]):
                    geom.rgba = trunk_rgba
    names = {light.name for light in spec.lights}
    if shadows and not any(light.castshadow for light in spec.lights) and "mcarl_sun" not in names:
        spec.worldbody.add_light(  # overhead: a shadow straight down, no acne at grazing angles
            name="mcarl_sun",
            type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
            pos=[0.0, 0.0, 4.0],
            dir=[0.0, 0.0, -1.0],
            diffuse=[0.5, 0.5, 0.5],
            castshadow=True,
        )
    if "mcarl_key" not in names:
        spec.worldbody.add_light(  # slanted fill light for shading; its shadow would speckle
            name="mcarl_key",
            type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
            pos=[0.0, 0.0, 4.0],
            dir=[0.3, 0.4, -1.0],
            diffuse=[0.5, 0.5, 0.5],
            specular=[0.2, 0.2, 0.2],
            castshadow=False,
        )
    if not shadows:
        for light in spec.lights:
            light.castshadow = False
    return spec


def scene_model(model: Any, **kwargs):
    """MJCF string / ``MjSpec`` -> compiled ``MjModel`` of :func:`decorate`'s scene."""
    return decorate(model, **kwargs).compile()


def robot_scene(robot: str, morph=None, ctrl=None, **kwargs):
    """Decorated ``MjModel`` of ``mcarl.systems.to_mjcf(robot, morph, ctrl)`` (all collisions
    settings render the same geoms)."""
    from mcarl import systems

    return scene_model(systems.to_mjcf(robot, morph, ctrl), **kwargs)


# --------------------------------------------------------------------------------------------
# Frames


def _tracking_camera(mj_model, body: str | int | None = None, *, distance=None, azimuth=135.0,
                     elevation=-20.0):
    """A camera that follows ``body`` (default: "trunk", else body 1) from a fixed direction."""
    import mujoco

    cam = mujoco.MjvCamera()
    if body is None:
        body = "trunk" if mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_BODY, "trunk") >= 0 else 1
    body_id = (
        mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_BODY, body) if isinstance(body, str)
        else int(body)
    )
    if not 0 <= body_id < mj_model.nbody:
        raise ValueError(f"camera body {body!r} is not a body of the model")
    cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    cam.trackbodyid = body_id
    cam.distance = float(distance) if distance is not None else 2.5 * float(mj_model.stat.extent)
    cam.azimuth = float(azimuth)
    cam.elevation = float(elevation)
    return cam


def _camera(mj_model, camera):
    import mujoco

    if camera is None:
        return _tracking_camera(mj_model)
    if isinstance(camera, mujoco.MjvCamera):
        return camera
    if isinstance(camera, dict):
        return _tracking_camera(mj_model, **camera)
    if isinstance(camera, str):
        if mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_CAMERA, camera) < 0:
            names = [mj_model.camera(i).name for i in range(mj_model.ncam)]
            raise ValueError(f"camera {camera!r} is not in the model; its cameras: {names}")
        return camera
    if isinstance(camera, (int, np.integer)) and -1 <= camera < mj_model.ncam:
        return int(camera)
    raise ValueError(
        "camera must be None (tracking the trunk), a dict of tracking-camera settings "
        "(body, distance, azimuth, elevation), a model camera name or id, or a mujoco.MjvCamera;"
        f" got {camera!r}"
    )


def _check_traj(mj_model, qpos_traj, dt, fps) -> np.ndarray:
    q = np.asarray(qpos_traj, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != mj_model.nq or q.shape[0] < 1:
        raise ValueError(
            f"qpos_traj must have shape [T, nq={mj_model.nq}] with T >= 1; got {q.shape}"
        )
    if not np.all(np.isfinite(q)):
        raise ValueError("qpos_traj contains non-finite values")
    if not (isinstance(fps, (int, float)) and fps > 0):
        raise ValueError(f"fps must be > 0; got {fps!r}")
    if dt is not None:
        if not (isinstance(dt, (int, float)) and dt > 0):
            raise ValueError(f"dt must be None or > 0 (seconds between qpos rows); got {dt!r}")
        # resample: frame k shows the row nearest to time k / fps
        n = max(1, int(np.floor((q.shape[0] - 1) * dt * fps + 1e-9)) + 1)
        rows = np.minimum(np.rint(np.arange(n) / fps / dt).astype(int), q.shape[0] - 1)
        q = q[rows]
    return q


def iter_frames(
    mj_model,
    qpos_traj,
    *,
    width: int = 640,
    height: int = 480,
    camera=None,
    fps: float = 50,
    dt: float | None = None,
    geomgroups: Sequence[int] = (0, 1, 2, 3),
) -> Iterator[np.ndarray]:
    """Yield the frames of :func:`render_frames` one at a time (for long videos)."""
    import mujoco

    if isinstance(mj_model, (str, mujoco.MjSpec)):
        mj_model = scene_model(mj_model, width=width, height=height)
    if not isinstance(mj_model, mujoco.MjModel):
        raise ValueError(
            "mj_model must be a mujoco.MjModel, an MJCF string or a mujoco.MjSpec; "
            f"got {type(mj_model).__name__}"
        )
    for name, v in (("width", width), ("height", height)):
        if not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"{name} must be a positive int (pixels); got {v!r}")
    q = _check_traj(mj_model, qpos_traj, dt, fps)
    if (
        mj_model.vis.global_.offwidth < width or mj_model.vis.global_.offheight < height
    ):  # enlarge the offscreen buffer on a copy; the caller's model is left as it is
        mj_model = copy.copy(mj_model)
        mj_model.vis.global_.offwidth = max(mj_model.vis.global_.offwidth, width)
        mj_model.vis.global_.offheight = max(mj_model.vis.global_.offheight, height)
    cam = _camera(mj_model, camera)
    opt = mujoco.MjvOption()
    opt.sitegroup[:] = 0  # sites (IMU, ...) are not part of the robot's looks
    opt.geomgroup[:] = 0
    for group in geomgroups:
        if not 0 <= int(group) < len(opt.geomgroup):
            raise ValueError(f"geomgroups must lie in 0..{len(opt.geomgroup) - 1}; got {group}")
        opt.geomgroup[int(group)] = 1

    ensure_gl_backend()
    data = mujoco.MjData(mj_model)
    with mujoco.Renderer(mj_model, height=height, width=width) as renderer:
        for qt in q:
            data.qpos[:] = qt
            mujoco.mj_forward(mj_model, data)  # positions, subtree CoMs for the tracking camera
            renderer.update_scene(data, camera=cam, scene_option=opt)
            yield renderer.render().copy()


def render_frames(
    mj_model,
    qpos_traj,
    *,
    width: int = 640,
    height: int = 480,
    camera=None,
    fps: float = 50,
    dt: float | None = None,
    geomgroups: Sequence[int] = (0, 1, 2, 3),
) -> np.ndarray:
    """Render a qpos trajectory headless; returns ``uint8[T', height, width, 3]``.

    Args:
      mj_model: a ``mujoco.MjModel`` (rendered as is), or an MJCF string / ``MjSpec``
        (rendered through :func:`decorate`'s scene).
      qpos_traj: ``[T, nq]`` (NumPy or JAX array).
      camera: None -- a tracking camera following the trunk (body "trunk", else body 1) at
        2.5 x the model extent, azimuth 135 deg, elevation -20 deg; a dict of those settings
        (``body``, ``distance``, ``azimuth``, ``elevation``); a model camera name or id; or a
        ``mujoco.MjvCamera``.
      fps, dt: with ``dt`` (seconds between qpos rows) the trajectory is resampled to ``fps``
        frames per second (nearest row); with ``dt=None`` every row is one frame.
      geomgroups: geom groups drawn (mcarl.systems puts the body geoms in group 3).
    """
    frames = list(
        iter_frames(
            mj_model, qpos_traj, width=width, height=height, camera=camera, fps=fps, dt=dt,
            geomgroups=geomgroups,
        )
    )
    return np.stack(frames).astype(np.uint8, copy=False)


# --------------------------------------------------------------------------------------------
# Files


def _frames_iter(frames) -> Iterator[np.ndarray]:
    for i, f in enumerate(frames):
        f = np.asarray(f)
        if f.ndim != 3 or f.shape[2] != 3 or f.dtype != np.uint8:
            raise ValueError(f"frame {i} must be uint8[H, W, 3]; got {f.dtype}{list(f.shape)}")
        yield f


def _write_mp4(frames: Iterable[np.ndarray], path: pathlib.Path, fps: float) -> int:
    import imageio_ffmpeg

    it = _frames_iter(frames)
    first = next(it, None)
    if first is None:
        raise ValueError("frames is empty")
    h, w = first.shape[:2]
    # H.264 with yuv420p needs even sizes: pad by one edge row/column if odd
    pad = ((0, h % 2), (0, w % 2), (0, 0))
    writer = imageio_ffmpeg.write_frames(
        str(path),
        (w + w % 2, h + h % 2),
        fps=float(fps),
        codec="libx264",
        pix_fmt_out="yuv420p",
        quality=8,
        macro_block_size=2,
        ffmpeg_log_level="error",
    )
    writer.send(None)
    n = 0
    try:
        for f in _chain(first, it):
            if f.shape[:2] != (h, w):
                raise ValueError(f"all frames must be {h}x{w}; frame {n} is {f.shape[:2]}")
            writer.send(np.ascontiguousarray(np.pad(f, pad, mode="edge")))
            n += 1
    finally:
        writer.close()
    return n


def _chain(first, rest):
    yield first
    yield from rest


def _write_gif(frames: Iterable[np.ndarray], path: pathlib.Path, fps: float) -> int:
    from PIL import Image

    images = [Image.fromarray(f) for f in _frames_iter(frames)]
    if not images:
        raise ValueError("frames is empty")
    # GIF frame delays are in centiseconds: fps above 50 cannot be shown exactly
    duration_ms = max(20, int(round(100.0 / fps)) * 10)
    images[0].save(
        path, save_all=True, append_images=images[1:], duration=duration_ms, loop=0,
        optimize=False,
    )
    return len(images)


def write_video(frames, path, fps: float = 50) -> pathlib.Path:
    """Write ``frames`` (``uint8[T, H, W, 3]`` or an iterable of ``uint8[H, W, 3]``) to ``path``.

    ``.mp4``: H.264 through the ffmpeg binary shipped in the ``imageio-ffmpeg`` wheel; if that
    is not installed or ffmpeg fails, a GIF is written next to it (``path`` with suffix
    ``.gif``) instead. ``.gif``: Pillow. Returns the path actually written.
    """
    path = pathlib.Path(path)
    if not (isinstance(fps, (int, float)) and fps > 0):
        raise ValueError(f"fps must be > 0; got {fps!r}")
    suffix = path.suffix.lower()
    if suffix not in (".mp4", ".gif"):
        raise ValueError(f"path must end in .mp4 or .gif; got {path.name!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".gif":
        _write_gif(frames, path, fps)
        return path
    frames = frames if isinstance(frames, np.ndarray) else list(frames)  # reusable for fallback
    try:
        _write_mp4(frames, path, fps)
        return path
    except (ImportError, OSError, RuntimeError, BrokenPipeError) as err:
        gif = path.with_suffix(".gif")
        print(f"mcarl.render: MP4 writing failed ({err!r}); writing {gif} instead",
              file=sys.stderr)
        path.unlink(missing_ok=True)
        _write_gif(frames, gif, fps)
        return gif


def save_frame(frame, png_path) -> pathlib.Path:
    """Write one ``uint8[H, W, 3]`` frame as a PNG; returns the path."""
    from PIL import Image

    (frame,) = list(_frames_iter([frame]))
    path = pathlib.Path(png_path)
    if path.suffix.lower() != ".png":
        raise ValueError(f"png_path must end in .png; got {path.name!r}")
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(frame).save(path)
    return path
