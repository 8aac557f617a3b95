"""Rendering speed: frames per second, and a 10 s video end to end.

    .venv/bin/python benchmarks/bench_render.py [--gl egl|osmesa] [--repeat 3] [--final-video]

1. Frames per second at 640x480 (rendering with overlays and text, no encoding) for 5
   robots (the paper's Fig. 8 run, 10 s, physics.scale 0.05) and 50 robots (a
   synthetic trajectory on a bidirectional cycle), in both quality profiles; best of
   ``--repeat`` passes over the same frames.
2. A 10 s, 30 fps, 640x480, 5-robot preview video end to end, in a fresh Python process
   (``coopsim render``'s work: imports, world, renderer, every frame, the encoder),
   split into setup, rendering and the time spent waiting on the encoder (ffmpeg runs
   in its own process, in parallel with the rendering). ``--final-video`` adds the same
   video in the final profile.

Timings on a shared machine are noisy: compare numbers measured in one run.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FIG08 = ROOT / "scenarios/paper/fig08_switching.yaml"


def five_robot_run(out: Path) -> Path:
    from coopsim.config import load_scenario
    from coopsim.runner import run_scenario

    scn = load_scenario(FIG08, ["duration=10", "physics.scale=0.05"])
    run_scenario(scn, "kinematic", out, plots_on=False)
    return out


def fifty_robot_run(out: Path, m: int = 50, duration: float = 10.0) -> Path:
    """A synthetic run: m robots on a 10 x 5 grid drifting and weaving, cycle graph."""
    from coopsim.analysis import metrics
    from coopsim.config import parse_scenario, scenario_dict

    dt = 0.01
    gx, gy = np.meshgrid(np.arange(10) * 12.0, np.arange(m // 10) * 12.0)
    p0 = np.column_stack([gx.ravel(), gy.ravel()])[:m]
    formation = p0 * 0.6
    scn = parse_scenario(
        {
            "name": "synthetic_50",
            "duration": duration,
            "agents": {
                "initial_poses": [[float(x), float(y), 0.0] for x, y in p0],
                "formation": formation.tolist(),
            },
            "graph": {"family": "cycle"},
            "controller": {"mu": [-0.325]},
            "checks": {"enforce": False},
            "physics": {"scale": 0.03},
        }
    )
    t = np.arange(round(duration / dt) + 1) * dt
    phase = np.arange(m) * 0.7
    th = 0.4 * np.sin(0.8 * t[:, None] + phase)
    x = p0[:, 0] + 3.0 * t[:, None] - 2.0 * np.cos(0.8 * t[:, None] + phase)
    y = p0[:, 1] + 0.3 * np.sin(0.5 * t[:, None] + phase) * t[:, None]
    state = np.stack([x, y, th], axis=-1)
    k = len(t) - 1
    arrays = {
        "t": t,
        "state": state,
        "q": state,
        "u": np.zeros((k, m, 2)),
        "cmd": np.zeros((k, m, 2)),
        "graph": np.zeros(k, dtype=np.int16),
        "age": np.zeros((k, m), dtype=np.int32),
        "formation": formation,
        "metric_formation_error": metrics.formation_error(state, formation),
    }
    out.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out / "trajectory.npz", **arrays)
    summary = {"mode": "synthetic", "status": "completed", "t_end": duration}
    summary["resolved_scenario"] = scenario_dict(scn)
    (out / "summary.json").write_text(json.dumps(summary))
    return out


def frames_per_second(run_dir: Path, quality: str, n: int, repeat: int, gl: str) -> float:
    from coopsim.render import iter_frames

    best = float("inf")
    for _ in range(repeat):
        frames = iter_frames(run_dir, quality=quality, width=640, height=480, gl=gl)
        next(frames)  # setup (world, renderer) and the first frame are not counted
        t0 = time.perf_counter()
        for _, _frame in zip(range(n), frames, strict=False):
            pass
        best = min(best, (time.perf_counter() - t0) / n)
        frames.close()
    return 1.0 / best


_E2E = """
import json, sys, time
t0 = time.perf_counter()
from coopsim.render import render_video
tm = {}
render_video(sys.argv[1], quality=sys.argv[2], gl=sys.argv[3], name="bench.mp4", timings=tm)
tm["in_process_s"] = time.perf_counter() - t0
print(json.dumps(tm))
"""


def end_to_end(run_dir: Path, quality: str, gl: str) -> dict:
    env = dict(os.environ)
    env.pop("MUJOCO_GL", None)
    t0 = time.perf_counter()
    res = subprocess.run(
        [sys.executable, "-c", _E2E, str(run_dir), quality, gl],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    wall = time.perf_counter() - t0
    tm = json.loads(res.stdout.strip().splitlines()[-1])
    tm["wall_s"] = wall
    tm["size_kb"] = (run_dir / "bench.mp4").stat().st_size / 1024
    return tm


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--gl", choices=["egl", "osmesa"], default="egl")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--final-video", action="store_true", help="also time a final-quality video")
    args = ap.parse_args()
    os.environ["MUJOCO_GL"] = args.gl
    py = platform.python_version()
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, python {py}")
    with tempfile.TemporaryDirectory() as tmp:
        five = five_robot_run(Path(tmp) / "five")
        fifty = fifty_robot_run(Path(tmp) / "fifty")
        from coopsim.render import gl as glmod

        glmod.configure(args.gl)
        import mujoco

        print(f"mujoco {mujoco.__version__}, backend {args.gl}")
        print(f"{'robots':>6} {'profile':>8} {'frames/s':>9} {'ms/frame':>9}")
        for label, run_dir in (("5", five), ("50", fifty)):
            for quality, n in (("preview", 120), ("final", 30)):
                fps = frames_per_second(run_dir, quality, n, args.repeat, args.gl)
                print(f"{label:>6} {quality:>8} {fps:>9.1f} {1e3 / fps:>9.1f}")
        profiles = ["preview", "final"] if args.final_video else ["preview"]
        for quality in profiles:
            tm = end_to_end(five, quality, args.gl)
            print(
                f"10 s video, 30 fps, 640x480, 5 robots, {quality}: wall {tm['wall_s']:.2f} s "
                f"(fresh process) = setup {tm['setup_s']:.2f} s (imports, world, renderer) + "
                f"rendering {tm['render_s']:.2f} s + waiting on the encoder "
                f"{tm['encode_s']:.2f} s + interpreter start and the rest; "
                f"{tm['frames']} frames, {tm['size_kb']:.0f} KB"
            )


if __name__ == "__main__":
    main()
