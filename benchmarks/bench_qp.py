"""QP solvers on the safety filter's own QPs, and the filter's per-tick cost.

    .venv/bin/python benchmarks/bench_qp.py [--ticks 40] [--quick]

Part 1 records the QPs :class:`coopsim.control.safety.SafetyFilter` builds along short
kinematic runs (exact unicycle arcs, dt = 0.01 s, the default robot at scale 0.025):

    swap-5      5 robots on a circle, neighbours 1.1 D apart, each driving at full speed to
                the antipodal point (every tick binds);
    clusters-m  m/5 far-apart copies of the 5-robot swap (many small components),
    crowd-m     m robots on a grid 1.3 D apart, each driving off in a random direction
                (one component; each robot has ~30 neighbours within the 4 D radius),

at m = 50 and 200; each QP is the stacked QP of every binding robot
(``SafetyFilter.qp``), which the filter itself splits into batches of whole components.
Part 1 hands each QP to DAQP, quadprog, OSQP, Clarabel and ProxQP (dense and sparse), called
directly (not through qpsolvers: its dispatch would add the same overhead to all), each
given the matrices in its own format (conversion not timed) and, where it supports one,
the solver's own solution of the previous tick as a warm start. Reported per solver:
median and worst solve time, failures, and the largest distance to DAQP's solution and
largest row violation (accuracy). Solvers that are not installed are skipped.

Part 2 times ``SafetyFilter.filter`` itself (the whole tick: constraint evaluation, fast
path or lazy rows + components + batches of QPs): median microseconds per tick and per
robot, at 5 and 200 robots, when nothing binds and when constraints bind.

Timings on a machine shared with other work are noisy (the medians less than the worst
cases): compare ratios measured in one run, not numbers across runs.
"""

from __future__ import annotations

import argparse
import platform
import time
import warnings

import numpy as np
import scipy.sparse as sp

from coopsim.control.safety import SafetyFilter, SafetyQP
from coopsim.model.chained import unicycle_arc_step
from coopsim.physics.footprint import robot_footprint
from coopsim.physics.robot import RobotParams

SCALE = 0.025
DT = 0.01
BIG = 1e29  # the filter's QPs write DAQP's 1e30 for "no bound"


def make_filter(m: int) -> SafetyFilter:
    fp, rp = robot_footprint(), RobotParams()
    return SafetyFilter(
        m,
        distance=fp.safety_distance(),
        projection=fp.centre,
        gain=2.0,
        wheel_radius=rp.wheel_radius,
        half_track=rp.track / 2.0,
        scale=SCALE,
        wheel_speed_limit=rp.wheel_speed_limit,
    )


def go_to_goal(poses: np.ndarray, goals: np.ndarray, filt: SafetyFilter) -> np.ndarray:
    """A saturated go-to-goal unicycle law (units/s, rad/s), scaled to 0.95 of the wheel
    limit (as the time governor would keep it)."""
    d = goals - poses[:, :2]
    err = np.angle(np.exp(1j * (np.arctan2(d[:, 1], d[:, 0]) - poses[:, 2])))
    cmd = np.column_stack((np.hypot(d[:, 0], d[:, 1]) * np.cos(err).clip(0.0), 3.0 * err))
    wheel = np.abs(cmd @ filt._wheels).max(axis=1) / (0.95 * filt._wheel_lim)
    return cmd / np.maximum(wheel, 1.0)[:, None]


def circle(m: int, radius: float, centre=(0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    ang = 2.0 * np.pi * np.arange(m) / m
    xy = radius * np.column_stack((np.cos(ang), np.sin(ang)))
    poses = np.column_stack((xy + centre, ang + np.pi))
    return poses, np.asarray(centre) - xy


def scenario(kind: str, m: int, filt: SafetyFilter) -> tuple[np.ndarray, np.ndarray]:
    D = filt.distance
    if kind == "swap":
        return circle(m, 1.1 * D / (2.0 * np.sin(np.pi / m)))
    if kind == "crowd":  # a grid 1.3 D apart, each robot driving off in a random direction
        rng = np.random.default_rng(7)
        side = int(np.ceil(np.sqrt(m)))
        k = np.arange(m)
        xy = 1.3 * D * np.column_stack((k % side, k // side))
        th = rng.uniform(-np.pi, np.pi, m)
        goals = xy + 1e4 * np.column_stack((np.cos(th), np.sin(th)))
        return np.column_stack((xy, th)), goals
    if kind == "far":  # a grid 6 D apart, every robot driving +x
        side = int(np.ceil(np.sqrt(m)))
        k = np.arange(m)
        poses = np.column_stack((6 * D * (k % side), 6 * D * (k // side), np.zeros(m)))
        return poses, poses[:, :2] + [1e4, 0.0]
    k = m // 5  # clusters of the 5-robot swap, on a grid 12 D apart
    side = int(np.ceil(np.sqrt(k)))
    parts = [
        circle(5, 1.1 * D / (2.0 * np.sin(np.pi / 5)), (12 * D * (c % side), 12 * D * (c // side)))
        for c in range(k)
    ]
    return np.concatenate([p for p, _ in parts]), np.concatenate([g for _, g in parts])


def record(kind: str, m: int, ticks: int) -> list[SafetyQP]:
    filt = make_filter(m)
    poses, goals = scenario(kind, m, filt)
    qps = []
    for _ in range(ticks):
        cmd = go_to_goal(poses, goals, filt)
        qp = filt.qp(poses, cmd)
        if qp is not None:
            qps.append(qp)
        poses = unicycle_arc_step(poses, filt.filter(poses, cmd), DT)
    return qps


# --- the solvers, each on one SafetyQP; return the solution or None --------------------


def _rows(qp: SafetyQP):
    """Finite one-sided rows G x <= h (for solvers without two-sided rows)."""
    A, lo, up = qp.A, qp.lower, qp.upper
    n = qp.target.size
    eye = np.eye(n)
    G = [-A[lo > -BIG], A[up < BIG], -eye[qp.lb > -BIG], eye[qp.ub < BIG]]
    h = [-lo[lo > -BIG], up[up < BIG], -qp.lb[qp.lb > -BIG], qp.ub[qp.ub < BIG]]
    return np.vstack(G), np.concatenate(h)


def prep_daqp(qp):
    import daqp

    n = qp.target.size
    sense = np.zeros(n + qp.lower.size, dtype=np.int32)
    bu, bl = np.concatenate((qp.ub, qp.upper)), np.concatenate((qp.lb, qp.lower))
    H, f = np.eye(n), -qp.target

    def run(start):
        x, _, flag, _ = daqp.solve(H, f, qp.A, bu, bl, sense, primal_start=start)
        return np.asarray(x) if flag >= 1 else None

    return run


def prep_quadprog(qp):
    import quadprog

    G, h = _rows(qp)
    H, Ct, b = np.eye(qp.target.size), np.ascontiguousarray(-G.T), -h

    def run(start):
        try:
            return quadprog.solve_qp(H, qp.target, Ct, b, 0)[0]
        except ValueError:
            return None

    return run


def _sparse_stack(qp):
    n = qp.target.size
    A = sp.vstack((sp.csc_matrix(qp.A), sp.identity(n, format="csc"))).tocsc()
    lo = np.concatenate((qp.lower, qp.lb))
    up = np.concatenate((qp.upper, qp.ub))
    return A, np.where(lo <= -BIG, -np.inf, lo), np.where(up >= BIG, np.inf, up)


def prep_osqp(qp):
    import osqp

    A, lo, up = _sparse_stack(qp)
    P = sp.identity(qp.target.size, format="csc")
    q = -qp.target

    def run(start):
        s = osqp.OSQP()
        s.setup(P, q, A, lo, up, verbose=False, eps_abs=1e-7, eps_rel=1e-7, polishing=True)
        if start is not None:
            s.warm_start(x=start)
        r = s.solve()
        ok = r.info.status_val in (1, 2)  # solved, solved inaccurate
        return np.asarray(r.x) if ok else None

    return run


def prep_clarabel(qp):
    import clarabel

    G, h = _rows(qp)
    P = sp.identity(qp.target.size, format="csc")
    Gs = sp.csc_matrix(G)
    cones = [clarabel.NonnegativeConeT(G.shape[0])]
    settings = clarabel.DefaultSettings()
    settings.verbose = False

    def run(start):
        sol = clarabel.DefaultSolver(P, -qp.target, Gs, h, cones, settings).solve()
        ok = str(sol.status) in ("Solved", "AlmostSolved")
        return np.asarray(sol.x) if ok else None

    return run


def prep_proxsuite_dense(qp):
    import proxsuite

    n = qp.target.size
    H = np.eye(n)
    lo = np.where(qp.lower <= -BIG, -1e20, qp.lower)
    up = np.where(qp.upper >= BIG, 1e20, qp.upper)
    lb = np.where(qp.lb <= -BIG, -1e20, qp.lb)
    ub = np.where(qp.ub >= BIG, 1e20, qp.ub)
    warm = proxsuite.proxqp.InitialGuess.WARM_START
    y0, z0 = np.zeros(0), np.zeros(qp.lower.size)

    def run(start):  # ProxQP warm-starts x with the duals; those of a new row set are 0
        kw = {} if start is None else dict(x=start, y=y0, z=z0, initial_guess=warm)
        r = proxsuite.proxqp.dense.solve(
            H,
            -qp.target,
            None,
            None,
            qp.A,
            lo,
            up,
            l_box=lb,
            u_box=ub,
            eps_abs=1e-9,
            eps_rel=0.0,
            max_iter=1000,
            **kw,
        )
        ok = r.info.status == proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
        return np.asarray(r.x) if ok else None

    return run


def prep_proxsuite_sparse(qp):
    import proxsuite

    A, lo, up = _sparse_stack(qp)
    lo, up = np.where(np.isinf(lo), -1e20, lo), np.where(np.isinf(up), 1e20, up)
    H = sp.identity(qp.target.size, format="csc")
    warm = proxsuite.proxqp.InitialGuess.WARM_START

    y0, z0 = np.zeros(0), np.zeros(A.shape[0])

    def run(start):
        kw = {} if start is None else dict(x=start, y=y0, z=z0, initial_guess=warm)
        r = proxsuite.proxqp.sparse.solve(
            H, -qp.target, None, None, A, lo, up, eps_abs=1e-9, eps_rel=0.0, max_iter=1000, **kw
        )
        ok = r.info.status == proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED
        return np.asarray(r.x) if ok else None

    return run


SOLVERS = {  # name: (prepare, warm-started); the same solver may appear cold and warm
    "daqp": (prep_daqp, False),
    "daqp-warm": (prep_daqp, True),
    "quadprog": (prep_quadprog, False),
    "osqp": (prep_osqp, False),
    "osqp-warm": (prep_osqp, True),
    "clarabel": (prep_clarabel, False),
    "proxqp-dense": (prep_proxsuite_dense, False),
    # "proxqp-dense-warm": left out: warm-started with x (and zero duals, the rows being
    # new each tick) it stalled for over a minute on a 10-variable QP, max_iter ignored
    "proxqp-sparse": (prep_proxsuite_sparse, False),
    "proxqp-sparse-warm": (prep_proxsuite_sparse, True),
}


def violation(qp: SafetyQP, x: np.ndarray) -> float:
    ax = qp.A @ x
    rows = np.maximum(qp.lower - ax, ax - qp.upper).max(initial=0.0)
    box = np.maximum(qp.lb - x, x - qp.ub).max(initial=0.0)
    return float(max(rows, box, 0.0))


def bench_solvers(cases: dict[str, list[SafetyQP]]) -> None:
    ref = {name: [prep_daqp(qp)(None) for qp in qps] for name, qps in cases.items()}
    print(
        f"{'case':<13} {'QPs':>4} {'vars':>5} {'rows':>5}  {'solver':<18} {'median us':>10}"
        f" {'max us':>9} {'fail':>5} {'|x-x_daqp|':>11} {'violation':>10}"
    )
    for name, qps in cases.items():
        nvar = int(np.median([qp.target.size for qp in qps]))
        nrow = int(np.median([qp.lower.size for qp in qps]))
        for solver, (prep, warm) in SOLVERS.items():
            try:
                runs = [prep(qp) for qp in qps]
            except ImportError:
                continue
            times, fails, dx, viol = [], 0, 0.0, 0.0
            m = 1 + max(int(qp.robots.max()) for qp in qps)
            last = np.full((m, 2), np.nan)  # this solver's previous solution, per robot
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                for qp, run, x_ref in zip(qps, runs, ref[name], strict=True):
                    start = None
                    if warm:
                        prev = last[qp.robots].ravel()
                        start = np.where(np.isnan(prev), qp.target, prev)
                    t0 = time.perf_counter()
                    x = run(start)
                    times.append(time.perf_counter() - t0)
                    if x is None or not np.isfinite(x).all():
                        fails += 1
                        continue
                    last[qp.robots] = x.reshape(-1, 2)
                    viol = max(viol, violation(qp, x))
                    if x_ref is not None:
                        dx = max(dx, float(np.abs(x - x_ref).max()))
            t = 1e6 * np.array(times)
            print(
                f"{name:<13} {len(qps):>4} {nvar:>5} {nrow:>5}  {solver:<18} "
                f"{np.median(t):>10.1f} {t.max():>9.0f} {fails:>5} {dx:>11.1e} {viol:>10.1e}"
            )
        print()


def bench_filter(ticks: int) -> None:
    print(
        f"{'filter.filter per tick':<28} {'robots':>6} {'QP solves':>9} {'median us':>10} "
        f"{'us/robot':>9}"
    )
    rows = {}
    for label, m, kind in (
        ("nothing binds", 5, "far"),
        ("nothing binds", 200, "far"),
        ("binding (swap)", 5, "swap"),
        ("binding (clusters)", 200, "clusters"),
        ("binding (one crowd)", 50, "crowd"),
        ("binding (one crowd)", 200, "crowd"),
    ):
        filt = make_filter(m)
        poses, goals = scenario(kind, m, filt)
        times = []
        for _ in range(ticks):
            cmd = go_to_goal(poses, goals, filt)
            t0 = time.perf_counter()
            out = filt.filter(poses, cmd)
            times.append(time.perf_counter() - t0)
            poses = unicycle_arc_step(poses, out, DT)
        med = 1e6 * float(np.median(times))
        rows[(label, m)] = med
        print(f"{label:<28} {m:>6} {filt.stats()['qp_solves']:>9} {med:>10.1f} {med / m:>9.2f}")
    for label in ("nothing binds",):
        r = (rows[(label, 200)] / 200) / (rows[(label, 5)] / 5)
        print(f"per-robot cost, 200 vs 5 robots, {label}: {r:.2f}x")
    base = rows[("binding (swap)", 5)] / 5
    for label in ("binding (clusters)", "binding (one crowd)"):
        r = (rows[(label, 200)] / 200) / base
        print(f"per-robot cost, 200 robots {label} vs 5 robots binding (swap): {r:.2f}x")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--ticks", type=int, default=40, help="ticks recorded per case")
    ap.add_argument("--quick", action="store_true", help="5 and 50 robots only")
    args = ap.parse_args()
    print(
        f"machine: {platform.processor() or platform.machine()}, "
        f"python {platform.python_version()}; shared machine: timings are noisy"
    )
    sizes = (5, 50) if args.quick else (5, 50, 200)
    cases = {"swap-5": record("swap", 5, args.ticks)}
    for kind in ("clusters", "crowd"):
        cases.update({f"{kind}-{m}": record(kind, m, args.ticks) for m in sizes if m > 5})
    print("\nPart 1: the filter's QPs, each solver called directly\n")
    bench_solvers(cases)
    print("Part 2: the whole filter (DAQP)\n")
    bench_filter(args.ticks * 5)
    print(
        "\nChoice: DAQP, solved cold. On QPs of the size the filter solves (one binding "
        "component or a batch of about 16 robots: tens of variables) it is the fastest by "
        "far (swap-5: DAQP ~8 us; quadprog ~1.5x, Clarabel ~10x, ProxQP ~15x, OSQP ~45x, "
        "their setup dominating), exact to machine precision (|x-x_daqp| of the others up "
        "to 1e-3 at their tolerances) and it reports infeasibility reliably. Its primal "
        "warm start did not pay. On the big stacked QPs (clusters-200, crowd-200) the "
        "sparse OSQP and Clarabel win several times over; the filter never hands DAQP such "
        "a QP: it adds rows lazily and solves components in batches (Part 2)."
    )


if __name__ == "__main__":
    main()
