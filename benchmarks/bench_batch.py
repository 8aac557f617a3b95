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

Each B runs ``--batches`` batches in a row, as a sweep worker runs its chunks: the first
pays the process's one-time costs (the first touch of the record's memory, which the later
batches reuse), so the table gives the first batch and the later ones apart.
``--baseline SRC`` also runs the one-by-one loop on another coopsim source tree, in a
subprocess with ``PYTHONPATH=SRC`` (the code before batching: ``git worktree add
/tmp/old 8477542``, then ``--baseline /tmp/old/src``), and gives the ratios against it.

Run: ``python benchmarks/bench_batch.py [--quick] [--batches 3] [--baseline SRC]``.
Ratios are measured in one run on the same machine (timings here are noisy: compare
ratios).
"""

from __future__ import annotations

import argparse
import os
import subprocess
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


def one_by_one(n: int) -> float:
    """runs/s of ``run_scenario`` per run, over n runs (what a sweep worker did)."""
    from coopsim.runner import run_scenario

    scns, _ = scenarios(n)
    t0 = time.perf_counter()
    for s in scns:
        run_scenario(s)
    return n / (time.perf_counter() - t0)


def baseline(src: Path, n: int) -> float:
    """:func:`one_by_one` on the coopsim source at ``src``, in a subprocess."""
    if not (src / "coopsim" / "__init__.py").is_file():
        raise SystemExit(f"--baseline {src}: no coopsim package there (give the tree's src)")
    env = {**os.environ, "PYTHONPATH": str(src)}
    cmd = [sys.executable, __file__, "--one-by-one", str(n)]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if out.returncode != 0:
        raise SystemExit(f"--baseline {src}: the one-by-one run failed:\n{out.stderr}")
    where, rate = out.stdout.split()[-2:]
    if not Path(where).resolve().is_relative_to(src.resolve()):
        raise SystemExit(f"--baseline {src}: the subprocess imported coopsim from {where}")
    return float(rate)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="fewer runs (a smoke test)")
    ap.add_argument("--batches", type=int, default=3, help="batches in a row for each B")
    ap.add_argument("--baseline", type=Path, metavar="SRC", help="another coopsim source tree")
    ap.add_argument("--one-by-one", type=int, metavar="N", help=argparse.SUPPRESS)
    args = ap.parse_args()
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    if args.one_by_one:  # the subprocess of --baseline
        import coopsim

        print(coopsim.__file__, one_by_one(args.one_by_one))
        return
    from coopsim.runner import run_batch

    n_one = 5 if args.quick else 20
    sizes = (16, 64) if args.quick else (16, 64, 256, 1024)
    one = one_by_one(n_one)
    print(
        f"machine: {os.cpu_count()} cores, python {sys.version.split()[0]}, numpy {np.__version__}"
    )
    print(f"one-by-one (run_scenario): {one:8.1f} runs/s")
    base = None
    if args.baseline is not None:
        base = baseline(args.baseline, n_one)
        print(f"one-by-one on {args.baseline}: {base:8.1f} runs/s")
    head = ["B", "first runs/s", "later runs/s", "x one-by-one", "reference runs/s"]
    head += ["ref/later"] + (["x baseline"] if base else [])
    widths = (6, 13, 13, 13, 17, 10, 11)
    print(" ".join(f"{h:>{w}}" for h, w in zip(head, widths, strict=False)))
    for B in sizes:
        scns, delays = scenarios(B)
        rates = []
        for _ in range(max(1, args.batches)):
            t0 = time.perf_counter()
            res = run_batch(scns)
            rates.append(B / (time.perf_counter() - t0))
            assert all(r.summary["status"] == "completed" for r in res)
            del res
        first = rates[0]
        later = len(rates[1:]) / sum(1 / r for r in rates[1:]) if len(rates) > 1 else first
        ref = B / reference(B, delays)
        row = [f"{B:>6}", f"{first:>13.1f}", f"{later:>13.1f}", f"{later / one:>13.1f}"]
        row += [f"{ref:>17.1f}", f"{ref / later:>10.2f}"]
        if base:
            row.append(f"{later / base:>11.1f}")
        print(" ".join(row))


if __name__ == "__main__":
    main()
