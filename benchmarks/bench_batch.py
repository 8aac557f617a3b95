"""The batched engine against one run per loop, and against a plain numpy batch loop of
the same law (issue: a sweep is one vectorised run).

fig05 (Theorem 5: five robots on the path graph, sigma-process, delay) for 10 s at
dt = 0.01 s, the delay varied over the runs. Three ways, one core, one process:

1. ``one-by-one``: ``coopsim.runner.run_scenario`` per run (what a sweep worker did);
2. ``batched``: ``coopsim.runner.run_batch`` at B runs per loop (build, theory report,
   loop, metrics and summary of every run: all a sweep row needs);
3. ``reference``: a plain numpy loop of the same closed loop on (B, m) arrays, written
   here from the paper's equations: unicycle (56) by its exact arc, transform (58),
   sigma-process (11), the delayed relative sums (29)-(30) through the Laplacian, the
   inverse input map; nothing else (no comms model, record, checks or outputs).

Run: ``python benchmarks/bench_batch.py [--quick]``. Ratios are measured in one run on
the same machine (timings here are noisy: compare ratios).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FIG05 = ROOT / "scenarios" / "paper" / "fig05_delay.yaml"


def scenarios(n: int, duration: float = 10.0):
    from coopsim.config import apply_overrides, parse_scenario, read_yaml

    data = read_yaml(FIG05)
    delays = [round(0.01 * (i % 35), 2) for i in range(n)]
    return [
        parse_scenario(
            apply_overrides(
                data, [f"duration={duration}", f"comms.delay={d}", "checks.enforce=false"]
            )
        )
        for d in delays
    ], delays


def reference(B: int, delays, duration: float = 10.0, dt: float = 0.01) -> float:
    """The plain numpy batch loop; returns its wall time (s)."""
    from coopsim.config import read_yaml

    scn = read_yaml(FIG05)
    pose = np.tile(np.array(scn["agents"]["initial_poses"], dtype=float), (B, 1, 1))  # (B, m, 3)
    off = np.array(scn["agents"]["formation"], dtype=float)
    m = pose.shape[1]
    gamma, beta, mu = 0.3, 1.0, -0.325
    lap = np.diag([1.0] + [2.0] * (m - 2) + [1.0]) - (np.eye(m, k=1) + np.eye(m, k=-1))
    N = np.array([round(d / dt) for d in delays[:B]])  # per-run delay, ticks
    H = int(N.max()) + 1
    hist = np.zeros((H, B, m, 2))
    rows = np.arange(B)
    avg = -np.expm1(-gamma * dt) / (gamma * dt)
    steps = round(duration / dt)
    t0 = time.perf_counter()
    for k in range(steps):
        t = k * dt
        th = pose[..., 2]
        c, s = np.cos(th), np.sin(th)
        dx, dy = pose[..., 0] - off[:, 0], pose[..., 1] - off[:, 1]
        q1, q2, q3 = -th, dx * c + dy * s, dy * c - dx * s  # (58)
        x3 = q3 * np.exp(gamma * t)  # (11), n = 3
        x2 = q2 - mu * x3
        y = np.stack([q1, x2], axis=-1)
        if k == 0:
            hist[:] = y
        hist[k % H] = y
        yd = hist[np.maximum(k - N, 0) % H, rows]  # (B, m, 2) delayed
        r = np.einsum("ij,bjc->bic", lap, yd)
        eta = beta * np.exp(-gamma * t)
        u1 = -r[..., 0] + eta * avg
        ratio = beta * u1 / eta
        u2 = gamma * mu * x3 + mu * (x2 + mu * x3) * ratio - r[..., 1]
        v1, v2 = u2 + q3 * u1, -u1  # inverse of (58)'s input map
        half = 0.5 * dt * v2
        sinc = np.divide(np.sin(half), half, out=np.ones_like(half), where=half != 0)
        chord = dt * v1 * sinc
        mid = th + half
        pose = np.stack(
            [pose[..., 0] + chord * np.cos(mid), pose[..., 1] + chord * np.sin(mid), th + 2 * half],
            axis=-1,
        )
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer runs (a smoke test)")
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from coopsim.runner import run_batch, run_scenario

    n_one = 5 if args.quick else 20
    sizes = (16, 64) if args.quick else (16, 64, 256, 1024)
    scns, delays = scenarios(n_one)
    t0 = time.perf_counter()
    for s in scns:
        run_scenario(s)
    one = n_one / (time.perf_counter() - t0)
    print(
        f"machine: {os.cpu_count()} cores, python {sys.version.split()[0]}, numpy {np.__version__}"
    )
    print(f"one-by-one (run_scenario): {one:8.1f} runs/s")
    head = ("B", "batched runs/s", "x one-by-one", "reference runs/s", "ref/batched")
    print(" ".join(f"{h:>{w}}" for h, w in zip(head, (6, 15, 13, 17, 12), strict=True)))
    for B in sizes:
        scns, delays = scenarios(B)
        t0 = time.perf_counter()
        res = run_batch(scns)
        batched = B / (time.perf_counter() - t0)
        assert all(r.summary["status"] == "completed" for r in res)
        ref = B / reference(B, delays)
        print(f"{B:>6} {batched:>15.1f} {batched / one:>13.1f} {ref:>17.1f} {ref / batched:>12.2f}")


if __name__ == "__main__":
    main()
