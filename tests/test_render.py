"""Tests for mcarl.render: headless frames checked against a pinhole projection, the tracking
camera, the floor scale, resampling, and MP4/GIF/PNG files decoded back with imageio."""
import sys

import numpy as np
import pytest

from mcarl import render

# subprocess (fork + exec) with JAX loaded: JAX warns about os.fork; exec follows at once
pytestmark = pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")

W, H = 160, 120
FOVY = 60.0
CAM_Z = 3.0
HALF = 0.15  # box half size

BOX_XML = f"""
<mujoco model="box">
  <worldbody>
    <light name="top" pos="0 0 5" dir="0 0 -1" directional="true"/>
    <camera name="top" pos="0 0 {CAM_Z}" xyaxes="1 0 0 0 1 0" fovy="{FOVY}"/>
    <geom name="floor" type="plane" size="0 0 0.05"/>
    <body name="trunk" pos="0 0 {HALF}">
      <freejoint/>
      <geom name="box" type="box" size="{HALF} {HALF} {HALF}" rgba="1 0 0 1"/>
    </body>
  </worldbody>
</mujoco>
"""


@pytest.fixture(scope="module")
def backend():
    try:
        return render.ensure_gl_backend()
    except RuntimeError as err:
        pytest.skip(f"no headless GL backend works here: {err}")


@pytest.fixture(scope="module")
def box_model(backend):
    return render.scene_model(BOX_XML, width=W, height=H, shadows=False)


def box_traj(xy):
    """qpos rows [x, y, z, quat] of the box at the given (x, y), resting on the floor."""
    xy = np.asarray(xy, dtype=float)
    q = np.zeros((len(xy), 7))
    q[:, :2] = xy
    q[:, 2] = HALF
    q[:, 3] = 1.0
    return q


def red_centroid(frame):
    f = frame.astype(int)
    mask = (f[..., 0] > 120) & (f[..., 1] < 60) & (f[..., 2] < 60)
    assert mask.sum() > 4, "box not visible"
    v, u = np.nonzero(mask)
    return u.mean() + 0.5, v.mean() + 0.5  # pixel centres


def test_backend_is_headless(backend):
    assert backend in ("egl", "osmesa", "glfw", "glx")
    import os

    assert os.environ["MUJOCO_GL"] == backend


def test_fixed_camera_matches_pinhole_projection(box_model):
    xy = [(0.0, 0.0), (1.0, 0.0), (-0.8, 0.6), (0.5, -1.0)]
    frames = render.render_frames(box_model, box_traj(xy), width=W, height=H, camera="top")
    assert frames.shape == (4, H, W, 3) and frames.dtype == np.uint8
    assert frames.std() > 10  # not a constant image
    f = (H / 2) / np.tan(np.deg2rad(FOVY / 2))  # focal length in pixels (fovy is vertical)
    depth = CAM_Z - 2 * HALF  # to the box's top face
    for (x, y), frame in zip(xy, frames):
        u, v = red_centroid(frame)
        # camera x axis = world +x, camera y axis = world +y, image rows grow downwards
        assert u == pytest.approx(W / 2 + f * x / depth, abs=1.5)
        assert v == pytest.approx(H / 2 - f * y / depth, abs=1.5)


def test_tracking_camera_follows_the_trunk(box_model):
    xy = [(0.0, 0.0), (1.5, 0.0), (3.3, 0.8)]  # not a multiple of the floor's 1 m period
    frames = render.render_frames(box_model, box_traj(xy), width=W, height=H)  # camera=None
    centres = np.array([red_centroid(fr) for fr in frames])
    # the trunk stays at the same pixel while the floor moves under it
    np.testing.assert_allclose(centres, np.broadcast_to(centres[0], centres.shape), atol=1.0)
    assert np.abs(frames[0].astype(int) - frames[2].astype(int)).mean() > 2
    # from a fixed far camera the same motion moves the box across the image
    far = render.render_frames(box_model, box_traj(xy), width=W, height=H, camera="top")
    assert red_centroid(far[1])[0] - red_centroid(far[0])[0] > 20


def test_floor_checker_square_size(backend):
    xml = BOX_XML.replace('rgba="1 0 0 1"', 'rgba="1 0 0 0"')  # invisible box
    size = 400
    for square in (0.5, 0.25):
        model = render.scene_model(xml, width=size, height=size, floor_square=square,
                                   shadows=False)
        (frame,) = render.render_frames(
            model, box_traj([(0.0, 0.0)]), width=size, height=size, camera="top"
        )
        row = frame[size // 2 + 7].astype(float).mean(-1)
        edges = np.nonzero(np.diff((row > np.median(row)).astype(int)))[0]
        period_px = np.median(np.diff(edges))
        f = (size / 2) / np.tan(np.deg2rad(FOVY / 2))
        assert period_px * CAM_Z / f == pytest.approx(square, rel=0.08)


def test_dt_resampling_picks_the_nearest_rows(box_model):
    xy = np.stack([np.linspace(-1, 1, 11), np.zeros(11)], 1)
    q = box_traj(xy)
    frames = render.render_frames(box_model, q, width=W, height=H, camera="top", dt=0.02, fps=25)
    assert len(frames) == 6  # 0.2 s at 25 fps: t = 0, 0.04, ..., 0.2 -> rows 0, 2, ..., 10
    direct = render.render_frames(box_model, q[::2], width=W, height=H, camera="top")
    np.testing.assert_array_equal(frames, direct)


def test_model_buffer_is_enlarged_without_touching_the_callers_model(backend):
    import mujoco

    model = mujoco.MjModel.from_xml_string(BOX_XML)  # offscreen buffer 640x480 by default
    frames = render.render_frames(model, box_traj([(0, 0)]), width=800, height=200)
    assert frames.shape == (1, 200, 800, 3)
    assert model.vis.global_.offwidth == 640


@pytest.fixture(scope="module")
def clip(box_model):
    xy = np.stack([np.linspace(0, 1, 12), np.linspace(0, 0.5, 12)], 1)
    return render.render_frames(box_model, box_traj(xy), width=W, height=H, camera="top")


def read_gif(path):
    from PIL import Image, ImageSequence

    with Image.open(path) as im:
        durations = []
        frames = []
        for f in ImageSequence.Iterator(im):
            durations.append(f.info["duration"])
            frames.append(np.asarray(f.convert("RGB")))
    return np.stack(frames), durations


def read_mp4(path):
    import imageio_ffmpeg

    gen = imageio_ffmpeg.read_frames(str(path))
    meta = gen.__next__()
    w, h = meta["size"]
    frames = [np.frombuffer(b, np.uint8).reshape(h, w, 3) for b in gen]
    return np.stack(frames), meta


def test_write_mp4(clip, tmp_path):
    pytest.importorskip("imageio_ffmpeg", reason="the 'render' extra (imageio-ffmpeg) is needed")
    mp4 = render.write_video(clip, tmp_path / "a.mp4", fps=30)
    assert mp4 == tmp_path / "a.mp4" and mp4.stat().st_size > 0
    back, meta = read_mp4(mp4)
    assert meta["fps"] == pytest.approx(30) and meta["codec"].startswith("h264")
    assert back.shape == clip.shape
    assert np.abs(back.astype(float) - clip).mean() < 4  # lossy, but the same pictures
    for a, b in zip(back[[0, -1]], clip[[0, -1]]):
        assert red_centroid(a) == pytest.approx(red_centroid(b), abs=1.0)
    odd = render.write_video(clip[:, :-1, :-1], tmp_path / "odd.mp4", fps=10)  # odd sizes
    assert read_mp4(odd)[0].shape == (12, H, W, 3)  # padded by one edge row and column


def test_write_gif_and_png(clip, tmp_path):
    gif = render.write_video(iter(clip), tmp_path / "a.gif", fps=20)  # an iterator works too
    back, durations = read_gif(gif)
    assert back.shape == clip.shape and set(durations) == {50}
    assert np.abs(back.astype(float) - clip).mean() < 4  # 256-colour palette
    png = render.save_frame(clip[3], tmp_path / "f.png")
    from PIL import Image

    np.testing.assert_array_equal(np.asarray(Image.open(png).convert("RGB")), clip[3])


def test_mp4_falls_back_to_gif(clip, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # import fails
    out = render.write_video(clip, tmp_path / "b.mp4", fps=25)
    assert out == tmp_path / "b.gif" and not (tmp_path / "b.mp4").exists()
    assert read_gif(out)[0].shape == clip.shape


def test_bad_input(box_model, tmp_path):
    with pytest.raises(ValueError, match=r"qpos_traj must have shape \[T, nq=7\]"):
        render.render_frames(box_model, np.zeros((3, 5)))
    with pytest.raises(ValueError, match="camera 'nope' is not in the model"):
        render.render_frames(box_model, box_traj([(0, 0)]), camera="nope")
    with pytest.raises(ValueError, match="non-finite"):
        render.render_frames(box_model, np.full((1, 7), np.nan))
    with pytest.raises(ValueError, match=r"\.mp4 or \.gif"):
        render.write_video(np.zeros((1, 4, 4, 3), np.uint8), tmp_path / "a.avi")
    with pytest.raises(ValueError, match="uint8"):
        render.write_video(np.zeros((1, 4, 4, 3)), tmp_path / "a.gif")
    with pytest.raises(ValueError, match="floor_square"):
        render.decorate(BOX_XML, floor_square=0)


def test_robot_home_pose_renders(backend, tmp_path):
    systems = pytest.importorskip("mcarl.systems", reason="mcarl.systems not available")
    model = render.robot_scene("go1", width=W, height=H)
    # the trunk is body "trunk": the default camera tracks it
    (frame,) = render.render_frames(model, model.key("home").qpos[None], width=W, height=H)
    f = frame.astype(int)
    orange = (f[..., 0] > 150) & (f[..., 1] > 60) & (f[..., 1] < 140) & (f[..., 2] < 80)
    v, u = np.nonzero(orange)
    assert orange.sum() > 100  # the trunk is in view, near the image centre
    assert abs(u.mean() - W / 2) < W / 6 and abs(v.mean() - H / 2) < H / 4
    assert systems.ROBOTS


def test_no_backend_error_names_the_packages(monkeypatch):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.setattr(render, "_probe", lambda backend: (False, f"{backend} missing"))
    with pytest.raises(RuntimeError, match="libegl1 libgles2 libegl-mesa0.*libosmesa6"):
        render.ensure_gl_backend()


def test_backend_switch_after_mujoco_was_imported(backend):
    """launch scripts import mujoco (through mcarl.systems) before rendering: still headless."""
    import os
    import subprocess

    code = (
        "import os, mujoco, numpy as np\n"
        "assert 'MUJOCO_GL' not in os.environ\n"
        "from mcarl import render\n"
        "m = mujoco.MjModel.from_xml_string(\"<mujoco><worldbody><light pos='0 0 2'/>"
        "<geom type='sphere' size='.2' rgba='0 1 0 1'/></worldbody></mujoco>\")\n"
        "f = render.render_frames(m, m.qpos0[None], width=32, height=24, camera=-1)\n"
        "assert f.shape == (1, 24, 32, 3) and f.max() > 0\n"
        "print(os.environ['MUJOCO_GL'])\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1] in render.HEADLESS_BACKENDS
