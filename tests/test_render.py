"""Rendering: videos of finished runs, both GL backends, geometry in the image, errors.

MUJOCO_GL is read once, when mujoco is first imported, and other tests import mujoco
with whatever backend they get; so everything that renders runs in a subprocess with
MUJOCO_GL set (a worker script below, or ``python -m coopsim render``). The checks are
made here, from the decoded MP4 and the run's own trajectory.npz: robots are projected
through the camera the worker reports (a fixed top-down view), independently of the
renderer's own projection code.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from coopsim.errors import ConfigError, RenderError

from conftest import scenario

ROOT = Path(__file__).resolve().parents[1]
FPS = 15
W, H = 400, 300  # the geometry clip: big enough that a robot's plate is ~30 px wide
SCALE = 0.03  # m per unit: the paper's poses without overlapping robots


def _env(backend: str | None = "egl", **extra) -> dict:
    env = dict(os.environ)
    env.pop("MUJOCO_GL", None)
    env.pop("PYOPENGL_PLATFORM", None)
    if backend is not None:
        env["MUJOCO_GL"] = backend
    env.update(extra)
    return env


def _python(code: str, *args, env=None, timeout=240) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code), *map(str, args)],
        env=env if env is not None else _env(),
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
    )


def _cli(*args, env=None, timeout=240) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "coopsim", "render", *map(str, args)],
        env=env if env is not None else _env(),
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
    )


def _decode(path: Path) -> np.ndarray:
    """All frames of a video, (N, H, W, 3) uint8 (imageio's ffmpeg plugin)."""
    import imageio.v3 as iio

    return iio.imread(path, plugin="FFMPEG")


def _run(tmp: Path, rel: str, **sets) -> Path:
    from coopsim.runner import run_scenario

    out = tmp / Path(rel).stem
    run_scenario(scenario(rel, **sets), "kinematic", out, plots_on=False)
    return out


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("runs")
    return {
        "fig08": _run(tmp, "paper/fig08_switching.yaml", duration=2, physics__scale=SCALE),
        "fig04": _run(tmp, "paper/fig04_fixed_graph.yaml", duration=40),
        "chained": _run(tmp, "chained_n4_theorem1.yaml", duration=1),
    }


# --- the worker: renders in its own process, reports the camera -------------------------

WORKER = """
import json, sys
from pathlib import Path
import numpy as np
from coopsim.render import gl, iter_frames, render_video
from coopsim.render import scene as S
from coopsim.render.frames import camera_for, open_panels, times_of
from coopsim.render.options import options

run_dir, W, H, fps = Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
backend = gl.configure(None)
kw = dict(width=W, height=H, fps=fps, camera="top", quality="preview")
# the MP4 for the geometry checks: no arrows over the robots
render_video(run_dir, overlays=("trails", "formation", "text"), name="clip.mp4", **kw)
# raw frames (before encoding) with every overlay, for the arrows
raw = np.stack(list(iter_frames(run_dir, **kw)))
np.save(run_dir / "raw.npy", raw)
# the camera the frames were drawn with (the top camera is the same in every frame)
opts = options(**kw)
panels = open_panels([run_dir], [None], opts, None)
path = camera_for(panels, times_of(panels, opts), opts)
from coopsim.render.camera import mjv_camera
panels[0].draw(0.0, mjv_camera(path, 0))
import mujoco
cam = mujoco.mjv_averageCamera(*panels[0].scene.renderer.scene.camera[:2])
colors = panels[0].scene.colors
panels[0].close()
print(json.dumps({
    "backend": backend, "loaded": gl.loaded_backend(),
    "pos": [float(v) for v in cam.pos], "forward": [float(v) for v in cam.forward],
    "up": [float(v) for v in cam.up], "near": float(cam.frustum_near),
    "top": float(cam.frustum_top), "bottom": float(cam.frustum_bottom),
    "center": float(cam.frustum_center), "colors": colors.tolist(), "tint": S.TINT,
    "floor": S.PREVIEW_FLOOR[:3].tolist(), "edge_z": S.EDGE_Z, "trail_z": S.TRAIL_Z,
    "graph_colors": S.GRAPH_COLORS[:, :3].tolist(),
}))
"""


def project(cam: dict, pts: np.ndarray) -> np.ndarray:
    """Pinhole projection (col, row) of world points (n, 3), OpenGL frustum convention."""
    pos, fwd, up = (np.array(cam[k]) for k in ("pos", "forward", "up"))
    right = np.cross(fwd, up)
    v = np.atleast_2d(pts) - pos
    x, y, z = v @ right, v @ up, v @ fwd
    near, top, bottom = cam["near"], cam["top"], cam["bottom"]
    half_w = 0.5 * (W / H) * (top - bottom)
    col = (x * near / z - (cam["center"] - half_w)) / (2 * half_w) * W
    row = (top - y * near / z) / (top - bottom) * H
    return np.column_stack([col, row])


def poses_at(run_dir: Path, times: np.ndarray) -> np.ndarray:
    """Robot poses (len(times), m, 3) interpolated from trajectory.npz (own code)."""
    with np.load(run_dir / "trajectory.npz") as z:
        t, s = z["t"], z["state"]
    out = np.empty((len(times), *s.shape[1:]))
    for j in range(s.shape[1]):
        for c in range(3):
            out[:, j, c] = np.interp(times, t, s[:, j, c])
    return out


def _patch(img: np.ndarray, uv, r: int = 1) -> np.ndarray:
    u, v = np.round(uv).astype(int)
    return img[v - r : v + r + 1, u - r : u + r + 1].reshape(-1, 3).astype(float)


@pytest.fixture(scope="module", params=["egl", "osmesa"])
def clip(request, runs, tmp_path_factory):
    """fig08, 2 s, rendered by the worker with MUJOCO_GL = egl or osmesa."""
    import shutil

    run_dir = tmp_path_factory.mktemp(request.param) / "fig08"
    shutil.copytree(runs["fig08"], run_dir)
    res = _python(WORKER, run_dir, W, H, FPS, env=_env(request.param))
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout.strip().splitlines()[-1])
    return run_dir, info, _decode(run_dir / "clip.mp4"), np.load(run_dir / "raw.npy")


@pytest.mark.render
def test_clip_frames_size_and_change(clip):
    run_dir, info, frames, raw = clip
    assert info["loaded"] == info["backend"] == run_dir.parent.name.rstrip("0123456789")
    # 2 s at 15 fps: N = round(duration * fps) = 30 frames, at t = 0, 1/15, ..., 29/15
    assert frames.shape == (30, H, W, 3) and raw.shape == (30, H, W, 3)
    diffs = np.abs(np.diff(frames.astype(int), axis=0)).mean(axis=(1, 2, 3))
    assert (diffs > 0.05).mean() > 0.9  # the robots move in almost every frame
    assert np.abs(frames[-1].astype(int) - frames[0]).mean() > 1.0


@pytest.mark.render
def test_clip_robots_trails_ghosts_floor_where_projected(clip):
    run_dir, info, frames, raw = clip
    n = len(frames)
    times = np.arange(n) / FPS
    poses = poses_at(run_dir, times)
    m = poses.shape[1]
    colors = np.array(info["colors"])
    floor = np.array(info["floor"])
    all_xy = poses[..., :2].reshape(-1, 2) * SCALE
    # a pixel far from everything: outside the robots' hull, far from every visited point
    cand = np.array([[c, r] for c in range(20, W - 20, 10) for r in range(30, H - 10, 10)])
    visited = project(info, np.column_stack([all_xy, np.zeros(len(all_xy))]))
    far = cand[np.argmax(np.min(np.linalg.norm(cand[:, None] - visited[None], axis=2), axis=1))]
    for k in (0, n // 2, n - 1):
        img = frames[k]
        px_floor = np.median(_patch(img, far, 2), axis=0)
        gain = np.linalg.norm(px_floor) / np.linalg.norm(floor * 255)
        cos = px_floor @ floor / (np.linalg.norm(px_floor) * np.linalg.norm(floor))
        assert cos > 0.995 and 1.0 < gain < 2.0, (k, far, px_floor)
        xy = poses[k, :, :2] * SCALE
        th = poses[k, :, 2]
        # the rear of the top plate, between the lidar and the plate's edge
        back = xy - 0.0845 * np.column_stack([np.cos(th), np.sin(th)])
        uv = project(info, np.column_stack([back, np.full(m, 0.125)]))
        refs = np.vstack([info["tint"] * colors, floor]) * 255 * gain
        checked = 0
        for j in range(m):
            others = np.delete(xy, j, axis=0)
            if np.min(np.linalg.norm(others - back[j], axis=1)) < 0.16:
                continue  # another robot may cover this point
            px = np.median(_patch(img, uv[j]), axis=0)
            nearest = int(np.argmin(np.linalg.norm(refs - px, axis=1)))
            assert nearest == j, (k, j, px, refs[j])
            assert np.abs(px - refs[j]).max() < 45, (k, j, px, refs[j])
            checked += 1
        assert checked >= 3
    # trails (unlit lines, exact colour in the raw frames): the start of each robot's
    # path, once the robot has left it
    k = n - 1
    start = poses[0, :, :2] * SCALE
    uv = project(info, np.column_stack([start, np.full(m, info["trail_z"])]))
    now = poses[k, :, :2] * SCALE
    for j in range(m):
        if np.min(np.linalg.norm(now - start[j], axis=1)) < 0.16:
            continue
        patch = _patch(raw[k], uv[j])
        assert (np.abs(patch - colors[j] * 255).max(axis=1) < 3).any(), (j, patch)


@pytest.mark.render
def test_clip_ghosts_and_switching_edges(clip, runs):
    from coopsim.build import build
    from coopsim.config import parse_scenario

    run_dir, info, frames, raw = clip
    summary = json.loads((run_dir / "summary.json").read_text())
    scn = parse_scenario(summary["resolved_scenario"])
    with np.load(run_dir / "trajectory.npz") as z:
        formation = z["formation"]
    graphs = [g.edge_arrays()[:2] for g in build(scn).graphs]
    gcolors = np.array(info["graph_colors"]) * 255
    # eq. (64): G1 on [0, 0.5), G2 on [0.5, 1): frames at t = 0.2 and t = 0.67
    for k, gi in ((3, 0), (10, 1)):
        t = k / FPS
        xy = poses_at(run_dir, np.array([t]))[0, :, :2] * SCALE
        img = raw[k]
        src, dst = graphs[gi]
        for a, b in zip(src, dst, strict=True):
            for frac in (0.5, 0.7):  # 0.7: the arrow reaches past the middle
                p = xy[a] + frac * (xy[b] - xy[a])
                uv = project(info, np.array([[*p, info["edge_z"]]]))[0]
                patch = _patch(img, uv, 3)
                dist = np.linalg.norm(patch[:, None] - gcolors[None, :2], axis=2)
                hit = (dist.argmin(axis=1) == gi) & (dist.min(axis=1) < 90)
                assert hit.any(), (k, gi, a, b, frac)
        # ghosts: formation offsets minus their mean, around the current centroid
        ghosts = xy.mean(axis=0) + (formation - formation.mean(axis=0)) * SCALE
        uv = project(info, np.column_stack([ghosts, np.full(len(ghosts), 0.004)]))
        seen = 0
        for j, g in enumerate(ghosts):
            if np.min(np.linalg.norm(xy - g, axis=1)) < 0.16:
                continue
            px = np.median(_patch(frames[k], uv[j], 2), axis=0)
            assert px[1] > px[2] + 20 and px[1] > px[0] + 40, (j, px)  # translucent green
            seen += 1
        assert seen >= 1


# --- re-rendering, interruption -------------------------------------------------------


@pytest.mark.render
def test_render_command_reproduces_the_video(runs, tmp_path):
    import shutil

    run_dir = tmp_path / "fig08"
    shutil.copytree(runs["fig08"], run_dir)
    code = """
        import sys
        from coopsim.render import render_video
        render_video(sys.argv[1], width=160, height=120, fps=15, name="api.mp4")
    """
    res = _python(code, run_dir)
    assert res.returncode == 0, res.stderr
    res = _cli(run_dir, "--width", 160, "--height", 120, "--fps", 15, "--out", tmp_path / "c.mp4")
    assert res.returncode == 0, res.stderr
    a, b = _decode(run_dir / "api.mp4"), _decode(tmp_path / "c.mp4")
    assert a.shape == (30, 120, 160, 3)
    np.testing.assert_array_equal(a, b)


@pytest.mark.render
def test_still_is_the_video_frame_at_that_time(runs, tmp_path):
    code = """
        import sys
        import numpy as np
        from PIL import Image
        from coopsim.render import iter_frames, save_frame
        kw = dict(width=96, height=64, fps=30, quality="preview")
        frames = list(iter_frames(sys.argv[1], **kw))
        save_frame(sys.argv[1], 10 / 30, sys.argv[2], **kw)
        still = np.asarray(Image.open(sys.argv[2]).convert("RGB"))
        print(len(frames), still.shape, bool((still == frames[10]).all()))
    """
    res = _python(code, runs["fig08"], tmp_path / "still.png")
    assert res.returncode == 0, res.stderr
    assert res.stdout.split("\n")[0] == "60 (64, 96, 3) True"
    res = _cli(
        runs["fig08"], "--still", 1.5, "--width", 64, "--height", 48, "--out", tmp_path / "s.png"
    )
    assert res.returncode == 0, res.stderr
    from PIL import Image

    assert Image.open(tmp_path / "s.png").size == (64, 48)


def test_video_options_for_run_and_compare():
    import argparse
    import inspect

    from coopsim.render import render_side_by_side, render_video
    from coopsim.render.cli import add_video_options, video_kwargs

    ap = argparse.ArgumentParser()
    add_video_options(ap)
    args = ap.parse_args(
        "--video --video-quality final --video-width 320 --video-no-edges --gl osmesa".split()
    )
    kw = video_kwargs(args)
    assert args.video and kw["quality"] == "final" and kw["width"] == 320 and kw["gl"] == "osmesa"
    assert "edges" not in kw["overlays"] and "trails" in kw["overlays"]
    inspect.signature(render_video).bind("dir", **kw)
    inspect.signature(render_side_by_side).bind("a", "b", "out.mp4", **kw)
    assert not video_kwargs(ap.parse_args([]))["gl"] and not ap.parse_args([]).video


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.render
def test_interrupt_leaves_no_video_and_keeps_the_run(runs):
    run_dir = runs["fig04"]  # 40 s at 30 fps: 1200 frames, seconds of rendering
    before = {p.name: _digest(p) for p in run_dir.iterdir()}
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "coopsim",
            "render",
            str(run_dir),
            "--width",
            "160",
            "--height",
            "120",
        ],
        env=_env(),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    partial = run_dir / ".video.mp4.partial"
    deadline = time.monotonic() + 60
    while not partial.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert partial.exists(), "the encoder never started"
    time.sleep(0.5)  # some frames are encoded
    assert proc.poll() is None, "finished before it could be interrupted"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    after = {p.name: _digest(p) for p in run_dir.iterdir()}
    assert after == before  # no video.mp4, no temporary file, the run's files untouched


def test_writer_removes_partial_file_on_error(tmp_path):
    from coopsim.render.video import Mp4Writer, partial_path

    target = tmp_path / "v.mp4"
    with pytest.raises(RuntimeError, match="boom"), Mp4Writer(target, 32, 16, 10) as w:
        for _ in range(3):
            w.write(np.zeros((16, 32, 3), np.uint8))
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []  # neither v.mp4 nor its partial_path
    assert partial_path(target).name == ".v.mp4.partial"
    with Mp4Writer(target, 32, 16, 10) as w:
        for i in range(3):
            w.write(np.full((16, 32, 3), 80 * i, np.uint8))
        w.commit()
    assert [p.name for p in tmp_path.iterdir()] == ["v.mp4"]
    assert _decode(target).shape == (3, 16, 32, 3)


# --- errors ---------------------------------------------------------------------------


def _clean_error(res: subprocess.CompletedProcess, *words: str) -> None:
    assert res.returncode == 2, (res.returncode, res.stderr)
    assert "Traceback" not in res.stderr, res.stderr
    assert res.stderr.startswith("coopsim: error:"), res.stderr
    for w in words:
        assert w in res.stderr, res.stderr


@pytest.mark.render
def test_chained_run_is_a_clear_error(runs):
    _clean_error(_cli(runs["chained"]), "chained", "no poses")
    assert not (runs["chained"] / "video.mp4").exists()


@pytest.mark.render
def test_unknown_backend_is_a_clear_error(runs):
    _clean_error(_cli(runs["fig08"], env=_env("bogus")), "MUJOCO_GL='bogus'", "egl", "osmesa")
    _clean_error(
        _cli(runs["fig08"], "--gl", "osmesa", env=_env(None, PYOPENGL_PLATFORM="egl")),
        "PYOPENGL_PLATFORM",
    )


@pytest.mark.render
def test_missing_egl_names_the_packages_and_osmesa_still_works(runs, tmp_path):
    broken = _env(None, __EGL_VENDOR_LIBRARY_DIRS=str(tmp_path))  # glvnd finds no EGL vendor
    small = ("--width", 32, "--height", 24)
    res = _cli(runs["fig08"], *small, "--out", tmp_path / "a.mp4", env=broken)
    if res.returncode == 0:
        pytest.skip("EGL works here even without a glvnd vendor file; cannot simulate its absence")
    _clean_error(res, "libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1 libopengl0", "--gl osmesa")
    ok = _cli(runs["fig08"], "--gl", "osmesa", *small, "--out", tmp_path / "b.mp4", env=broken)
    assert ok.returncode == 0, ok.stderr
    assert (tmp_path / "b.mp4").stat().st_size > 0


@pytest.mark.render
def test_mujoco_imported_with_another_backend_is_a_clear_error(runs):
    code = """
        import sys
        import mujoco  # MUJOCO_GL unset: mujoco takes GLFW
        from coopsim.errors import RenderError
        from coopsim.render import render_video
        try:
            render_video(sys.argv[1], gl="egl")
        except RenderError as exc:
            print(exc)
    """
    res = _python(code, runs["fig08"], env=_env(None))
    assert res.returncode == 0, res.stderr
    assert "already imported" in res.stdout and "MUJOCO_GL=egl" in res.stdout, res.stdout


# --- pure parts (no OpenGL) ----------------------------------------------------------


def test_frame_times_round_to_the_nearest_frame():
    from coopsim.render.data import frame_count, frame_times

    assert frame_count(2.0, 15) == 30
    assert frame_count(1.99, 30) == 60  # round(59.7)
    assert frame_count(80.0, 30, speed=4) == 600
    assert frame_count(0.0, 30) == 1
    np.testing.assert_allclose(frame_times(1.0, 4), [0, 0.25, 0.5, 0.75])
    np.testing.assert_allclose(frame_times(1.0, 4, speed=2), [0, 0.5])


def test_options_are_checked():
    from coopsim.render.options import options

    o = options(width=641, height=481)
    assert (o.width, o.height) == (640, 480)  # yuv420p needs even sizes
    for bad in (
        {"quality": "ultra"},
        {"camera": "side"},
        {"overlays": ("trails", "captions")},
        {"width": 8},
        {"fps": 0},
        {"speed": -1.0},
        {"scale": 0},
    ):
        with pytest.raises(ConfigError):
            options(**bad)


def test_gl_backend_names_are_checked(monkeypatch):
    from coopsim.render import gl

    monkeypatch.setenv("MUJOCO_GL", "glx")
    with pytest.raises(RenderError, match="MUJOCO_GL='glx'"):
        gl.requested(None)
    assert gl.requested("OSMesa") == "osmesa"
    monkeypatch.delenv("MUJOCO_GL")
    assert gl.requested(None) == "egl"


def test_wheels_roll_without_slip():
    from coopsim.render.data import wheel_angles

    t = np.linspace(0, 1, 11)
    straight = np.zeros((11, 1, 3))
    straight[:, 0, 0] = 2.0 * t  # 2 units/s along x
    a = wheel_angles(straight, scale=0.1, r=0.05, half_track=0.08)
    np.testing.assert_allclose(a[-1, 0], [2.0 * 0.1 / 0.05] * 2)
    spin = np.zeros((11, 1, 3))
    spin[:, 0, 2] = np.pi * t
    a = wheel_angles(spin, scale=0.1, r=0.05, half_track=0.08)
    np.testing.assert_allclose(a[-1, 0], [-np.pi * 0.08 / 0.05, np.pi * 0.08 / 0.05])


def test_sampler_interpolates_poses_and_holds_the_graph(runs):
    from coopsim.render.data import Sampler, load_run

    run = load_run(runs["fig08"])
    s = Sampler(run, 0.033, 0.08)
    k = 37
    mid = s.poses_at((k + 0.5) * run.dt)
    np.testing.assert_allclose(mid, (run.poses[k] + run.poses[k + 1]) / 2)
    fs = s.at(0.55)  # eq. (64): G2 from t = 0.5
    assert fs.graph == 1 == run.graph[55]
    np.testing.assert_array_equal(fs.edges[0], run.edge_sets[1][0])
    assert np.allclose(fs.ghosts[:, :2].mean(axis=0), fs.poses[:, :2].mean(axis=0))
    assert all(np.allclose(tr[-1], fs.poses[j, :2]) for j, tr in enumerate(fs.trail))
    with pytest.raises(RenderError, match="chained"):
        load_run(runs["chained"])


def test_the_floor_reaches_a_group_span_beyond_every_pose(runs):
    """Fig. 4 drives its group ~30 m from the start at 0.4 m/unit; the follow camera frames
    the group, so the floor runs on beyond the farthest pose by the group's widest span
    (with a margin of 1 m the last frames showed the floor's edge)."""
    from coopsim.render.data import load_run
    from coopsim.render.scene import FLOOR_MARGIN, floor_half

    run = load_run(runs["fig04"])
    xy = run.poses[..., :2] * run.scale
    span = float((xy.max(axis=1) - xy.min(axis=1)).max())
    assert span > 5.0 * FLOOR_MARGIN
    p0 = xy[0]
    centre = (p0.min(axis=0) + p0.max(axis=0)) / 2
    reach = np.abs(xy.reshape(-1, 2) - centre).max(axis=0)
    np.testing.assert_allclose(floor_half(run, run.scale), reach + span)


def test_follow_camera_keeps_the_group_in_view():
    from coopsim.render.camera import camera_path

    rng = np.random.default_rng(0)
    n = 90
    centre = np.column_stack([np.linspace(0, 3, n), np.zeros(n)])  # travels 3 m
    spread = np.linspace(0.2, 1.0, n)[:, None, None]  # and spreads out
    xy = centre[:, None, :] + spread * rng.uniform(-1, 1, (1, 6, 2))
    path = camera_path("follow", xy, fovy=45, aspect=4 / 3, fps=30, footprint=0.12)
    radius = np.linalg.norm(xy - path.lookat[:, None, :2], axis=2).max(axis=1) + 0.12
    # the robots' bounding circle about the lookat lies inside the view cone, every frame
    assert (path.distance * np.sin(np.radians(22.5)) >= radius - 1e-9).all()
    still = camera_path("follow", np.repeat(xy[:1], 200, axis=0), fovy=45, aspect=4 / 3,
                        fps=30, footprint=0.12)  # fmt: skip
    np.testing.assert_allclose(still.lookat[-1], still.lookat[0])
