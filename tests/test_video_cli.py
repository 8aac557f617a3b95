"""``run --video`` and ``compare --video`` end to end (subprocesses: MUJOCO_GL is read
once per process, when mujoco is first imported)."""

from __future__ import annotations

import json
import subprocess
import sys

import imageio.v3 as iio
import pytest

from conftest import SCENARIOS

pytestmark = pytest.mark.render
SMALL = ["--video-width", "160", "--video-height", "120", "--video-fps", "10"]


def coopsim(*args):
    return subprocess.run(
        [sys.executable, "-m", "coopsim", *args], capture_output=True, text=True, timeout=300
    )


def test_run_video_writes_an_mp4_beside_the_run(tmp_path):
    f = str(SCENARIOS / "paper" / "fig08_switching.yaml")
    p = coopsim("run", f, "--duration", "1", "--out", str(tmp_path), "--video", *SMALL)
    assert p.returncode == 0, p.stderr
    frames = iio.imread(tmp_path / "video.mp4")
    assert frames.shape == (10, 120, 160, 3)  # 1 s at 10 fps
    assert (tmp_path / "summary.json").is_file()
    assert not list(tmp_path.glob(".*partial*"))


def test_dynamic_run_video_and_compare_video(tmp_path):
    f = str(SCENARIOS / "paper" / "fig10_virtual_tracking.yaml")
    p = coopsim(
        "compare",
        f,
        "--duration",
        "1",
        "--out",
        str(tmp_path),
        "--set",
        "physics.collide_robots=false",
        "--video",
        *SMALL,
    )
    assert p.returncode == 0, p.stderr
    frames = iio.imread(tmp_path / "compare.mp4")
    # two panels side by side, as long as the longer run: the time-governed dynamic one
    # takes longer in physical time to cover the same 1 s of the controller's clock
    t_dyn = json.loads((tmp_path / "dynamic" / "summary.json").read_text())["t_end"]
    assert t_dyn > 1.0
    assert frames.shape == (round(t_dyn * 10), 120, 320, 3)
    p = coopsim(
        "run",
        f,
        "--mode",
        "dynamic",
        "--duration",
        "1",
        "--out",
        str(tmp_path / "dyn"),
        "--set",
        "physics.collide_robots=false",
        "--video",
        *SMALL,
    )
    assert p.returncode == 0, p.stderr
    t_end = json.loads((tmp_path / "dyn" / "summary.json").read_text())["t_end"]
    assert iio.imread(tmp_path / "dyn" / "video.mp4").shape[0] == round(t_end * 10)


def test_bad_gl_backend_is_one_clear_error(tmp_path):
    f = str(SCENARIOS / "paper" / "fig04_fixed_graph.yaml")
    p = coopsim("run", f, "--duration", "0.1", "--out", str(tmp_path), "--video", "--gl", "glx")
    assert p.returncode == 2
    assert "Traceback" not in p.stderr
