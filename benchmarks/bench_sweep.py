"""Sweep throughput: runs per second on the local backend with 1 and 2 (or more)
workers, and the per-run overhead of the Ray backend against the local one.

    .venv/bin/python benchmarks/bench_sweep.py [--runs 40] [--duration 10] [--workers 1 2]
    .venv/bin/python benchmarks/bench_sweep.py --monte-carlo 10000 [--duration 5]

``--monte-carlo N``: N runs of lossy_network.yaml (jitter and bursty loss, each run its
own seed: a random draw per link and tick from that run's generator) as batched sweeps,
on 1 and 2 workers: the two-core speed-up of a Monte-Carlo study over a lossy network.

Each case is a grid of ``--runs`` delays of fig05_delay (kinematic, ``--duration`` s
simulated), timed end to end through ``run_sweep`` (pool start, table writes included).
The overhead of a backend is measured with 1-tick runs (duration = one control step),
where the simulation costs nothing: (wall time) / runs. Ray's start-up (ray.init) is
reported apart. Timings on a shared machine are noisy: compare ratios from one run.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

from coopsim.sweep import LocalBackend, RayBackend, load_sweep, run_sweep

ROOT = Path(__file__).resolve().parents[1]
FIG05 = str(ROOT / "scenarios" / "paper" / "fig05_delay.yaml")


def sweep_of(runs: int, duration: float):
    """``runs`` runs of the same work (a grid over the seed, which this scenario does not
    use: no jitter, no loss), fig05's delay 0.1 s."""
    return load_sweep(FIG05, [], duration, "kinematic", [f"seed=0:{runs - 1}:1"], [], None, 0)


LOSSY = str(ROOT / "scenarios" / "lossy_network.yaml")


def monte_carlo(runs: int, duration: float, workers: list[int]) -> None:
    sweep = load_sweep(LOSSY, [], duration, "kinematic", [f"seed=0:{runs - 1}:1"], [], None, 0)
    print(f"\n{runs} runs of lossy_network, {duration:g} s each, one seed per run (batched)")
    print(f"{'workers':>7} {'wall s':>8} {'runs/s':>8} {'speed-up':>9}")
    base = None
    for w in workers:
        wall = timed(sweep, LocalBackend(w))
        base = base or wall
        print(f"{w:>7} {wall:>8.2f} {runs / wall:>8.1f} {base / wall:>8.2f}x")


def timed(sweep, backend) -> float:
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        res = run_sweep(sweep, Path(d) / "out", backend, echo=None)
        wall = time.perf_counter() - t0
    assert len(res.rows) == len(sweep.plan), "a run is missing"
    assert all(r["status"] == "completed" for r in res.rows), "a run failed"
    return wall


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=40)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--no-ray", action="store_true")
    ap.add_argument("--monte-carlo", type=int, metavar="N", help="N lossy-network runs instead")
    args = ap.parse_args()
    if args.monte_carlo:
        monte_carlo(args.monte_carlo, args.duration, args.workers)
        return
    print(
        f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
        f"python {platform.python_version()}"
    )
    sweep = sweep_of(args.runs, args.duration)
    tiny = sweep_of(args.runs, 0.01)
    timed(sweep_of(2, 0.01), LocalBackend(2))  # start the fork server (once per process)
    print(f"\n{args.runs} runs of {args.duration:g} s simulated (fig05_delay, kinematic)")
    print(f"{'backend':<10} {'workers':>7} {'wall s':>8} {'runs/s':>8} {'speed-up':>9}")
    base = None
    for w in args.workers:
        wall = timed(sweep, LocalBackend(w))
        base = base or wall
        print(f"{'local':<10} {w:>7} {wall:>8.2f} {args.runs / wall:>8.1f} {base / wall:>8.2f}x")
    print(f"\nper-run overhead ({args.runs} runs of one control step)")
    print(f"{'backend':<10} {'workers':>7} {'wall s':>8} {'ms/run':>8}")
    w = max(args.workers)
    for backend in (LocalBackend(1), LocalBackend(w)):
        local_tiny = timed(tiny, backend)
        n = backend.workers
        print(f"{'local':<10} {n:>7} {local_tiny:>8.2f} {1000 * local_tiny / args.runs:>8.1f}")
    if args.no_ray:
        return
    try:
        import ray
    except ImportError:
        print("ray: not installed (pip install coopsim[ray])")
        return
    t0 = time.perf_counter()
    ray.init(num_cpus=w, include_dashboard=False, log_to_driver=False)
    print(f"\nray.init(num_cpus={w}): {time.perf_counter() - t0:.2f} s")
    try:
        timed(sweep_of(2, 0.01), RayBackend(w))  # warm the Ray workers (imports)
        wall = timed(tiny, RayBackend(w))
        print(f"{'ray':<10} {w:>7} {wall:>8.2f} {1000 * wall / args.runs:>8.1f}  (1-step runs)")
        extra = 1000 * (wall - local_tiny) / args.runs
        print(f"ray overhead against local ({w} workers): {extra:+.2f} ms per run")
        rw = timed(sweep, RayBackend(w))
        print(
            f"{'ray':<10} {w:>7} {rw:>8.2f} {args.runs / rw:>8.1f} runs/s "
            f"({args.duration:g} s runs)"
        )
    finally:
        ray.shutdown()


if __name__ == "__main__":
    main()
