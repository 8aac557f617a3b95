"""``coopsim sweep`` and ``coopsim delay-margin`` (sub-commands added by coopsim.cli).

    coopsim sweep SCENARIO [--param KEY=SPEC ...] [--random KEY[=DIST] ... --samples N
                  [--seed S]] [--mode kinematic|dynamic] [--workers N]
                  [--backend local|ray] [--address ADDR] [--out DIR] [--resume]
                  [--keep-runs] [--metric NAME] [--no-plots] [--quiet]
                  [--set KEY=VALUE ...] [--duration S]
    coopsim delay-margin SCENARIO [--mode kinematic [dynamic]] [--lo S] [--hi S]
                  [--tol X] [--metric NAME] [--scan N] [--no-prediction] [--workers N]
                  [--backend local|ray] [--address ADDR] [--out DIR] [--no-plots]
                  [--set KEY=VALUE ...] [--duration S]

Exit codes: 0 done (a sweep whose runs diverge is still done: see its table), 2 bad
input, 130 interrupted (Ctrl-C) or 143 terminated (SIGTERM): the table keeps the finished
runs (continue with --resume), delay-margin writes the modes that finished.
Nothing here imports Ray, pyarrow or matplotlib until a command needs it.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from coopsim.constants import EXIT_INPUT, EXIT_OK, default_out
from coopsim.errors import ConfigError


def _exec_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workers", type=int, help="parallel runs (default: os.cpu_count())")
    p.add_argument(
        "--batch",
        type=int,
        help="runs per vectorised loop (default 256 kinematic, 16 dynamic; 1: one run per "
        "loop); delay-margin: delays per worker and round (default 16 kinematic, 1 dynamic)",
    )
    p.add_argument("--backend", choices=["local", "ray"], default="local")
    p.add_argument("--address", help="Ray cluster to join (auto: this machine's)")
    p.add_argument("--metric", help="error metric to plot / judge (default: by problem)")
    p.add_argument("--no-plots", action="store_true", help="skip the PNG plots")


def add_to(sub) -> None:
    from coopsim.cli import scenario_args

    sw = sub.add_parser(
        "sweep",
        help="run a scenario over a grid and/or random draws of its parameters",
        description="Run a scenario over a grid (--param) and/or random draws (--random); "
        "one table row per run, with the coopsim run command that reproduces it.",
    )
    scenario_args(sw)
    sw.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="KEY=SPEC",
        help="grid axis: KEY=start:stop:step or KEY=v1,v2,... (repeatable; cartesian product)",
    )
    sw.add_argument(
        "--random",
        action="append",
        default=[],
        metavar="KEY[=DIST]",
        help="random draw: a key declared under the scenario's sweep.random, or "
        "KEY=uniform(lo,hi) | normal(mean,std) | choice(a,b,..) (repeatable)",
    )
    sw.add_argument("--samples", type=int, help="random draws per grid point")
    sw.add_argument("--seed", type=int, default=0, help="seed of the random draws")
    sw.add_argument("--mode", choices=["kinematic", "dynamic"], default="kinematic")
    sw.add_argument("--out", type=Path, help="output folder (default renders/<name>/sweep)")
    sw.add_argument("--resume", action="store_true", help="skip runs already in the table")
    sw.add_argument("--keep-runs", action="store_true", help="keep runs/<index>/ folders")
    sw.add_argument("--quiet", action="store_true", help="no line per finished run")
    _exec_args(sw)

    dm = sub.add_parser(
        "delay-margin",
        help="find the empirical stability boundary in delay, beside tau*",
        description="Bisection on whole control steps between a stable and an unstable "
        "delay (runs with checks.enforce=false), beside the theoretical tau*.",
    )
    scenario_args(dm)
    dm.add_argument("--mode", nargs="+", choices=["kinematic", "dynamic"], default=["kinematic"])
    dm.add_argument("--lo", type=float, default=0.0, help="a stable delay (s), default 0")
    dm.add_argument("--hi", type=float, help="an unstable delay (s), default 2 tau*")
    dm.add_argument("--tol", type=float, help="converged below this (default output.tolerance)")
    dm.add_argument("--scan", type=int, default=10, help="evenly spaced delays run first")
    dm.add_argument(
        "--no-prediction",
        action="store_true",
        help="do not also run the delays either side of the predicted margin first",
    )
    dm.add_argument("--out", type=Path, help="output folder (default renders/<name>/delay_margin)")
    _exec_args(dm)


def handlers() -> dict:
    return {"sweep": cmd_sweep, "delay-margin": cmd_delay_margin}


def cmd_sweep(args) -> int:
    from coopsim.config import parse_scenario
    from coopsim.sweep.backends import make_backend
    from coopsim.sweep.driver import load_sweep, run_sweep
    from coopsim.sweep.plots import metric_names, sweep_plots

    sweep = load_sweep(
        args.scenario,
        args.sets,
        args.duration,
        args.mode,
        args.param,
        args.random,
        args.samples,
        args.seed,
    )
    scn = parse_scenario(sweep.base_data(), source=sweep.scenario)
    _check_metric_name(args.metric)
    backend = make_backend(args.backend, args.workers, args.address)
    out = args.out or default_out(scn.name, "sweep", scn.output.dir)
    print(
        f"sweep {sweep.scenario}: {len(sweep.plan)} runs ({sweep.mode}) on {backend.name} "
        f"with {backend.workers} workers into {out}"
    )
    res = run_sweep(
        sweep,
        out,
        backend,
        resume=args.resume,
        keep_runs=args.keep_runs,
        echo=None if args.quiet else print,
        batch=args.batch,
    )
    counts: dict[str, int] = {}
    for r in res.rows:
        counts[r["status"]] = counts.get(r["status"], 0) + 1
    files = list(res.files)
    if not args.no_plots:
        names = metric_names(res.rows)
        if args.metric is not None and res.rows and args.metric not in names:
            raise ConfigError(
                "--metric",
                f"the table {res.files[0]} has no metric {args.metric!r} (no plots written)",
                hint=f"its metrics: {', '.join(names) or 'none'}",
            )
        grid_keys = [a.key for a in sweep.plan.axes]
        files += sweep_plots(out, res.rows, grid_keys, args.metric)
    print(
        f"{len(res.rows)} runs in the table ({len(res.ran)} run now, {res.skipped} resumed): "
        + ", ".join(f"{n} {s}" for s, n in sorted(counts.items()))
    )
    for f in files:
        print(f"  {f}")
    return EXIT_OK


def _check_metric_name(metric: str | None) -> None:
    """A metric name is a word (it becomes part of the plots' file names)."""
    if metric is not None and not re.fullmatch(r"[A-Za-z0-9_]+", metric):
        raise ConfigError(
            "--metric",
            "must be a metric name such as formation_error or disagreement",
            value=metric,
        )


def cmd_delay_margin(args) -> int:
    from coopsim.config import apply_overrides, parse_scenario, read_yaml
    from coopsim.sweep.backends import make_backend
    from coopsim.sweep.margin import Criterion, find_margin, write_margin
    from coopsim.sweep.spec import yaml_text
    from coopsim.sweep.task import Job

    data = read_yaml(args.scenario)
    base = [*args.sets, "checks.enforce=false"]
    if args.duration is not None:
        base.append(f"duration={yaml_text(float(args.duration))}")
    scn = parse_scenario(apply_overrides(data, base), source=args.scenario)
    _check_metric_name(args.metric)
    crit = Criterion(args.metric, args.tol)
    backend = make_backend(args.backend, args.workers, args.address)
    out = args.out or default_out(scn.name, "delay_margin", scn.output.dir)
    results = []
    try:
        with backend:
            for mode in args.mode:
                job = Job(data, args.scenario, mode, tuple(base))
                print(f"delay margin of {args.scenario} ({mode}):")
                per_round = None if args.batch is None else args.batch * max(1, backend.workers)
                r = find_margin(
                    job,
                    backend,
                    lo=args.lo,
                    hi=args.hi,
                    scan=args.scan,
                    crit=crit,
                    per_round=per_round,
                    predicted=not args.no_prediction,
                )
                results.append(r)
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM: keep the modes that finished
        if results:
            write_margin(out, args.scenario, results, crit, plot=not args.no_plots)
            done = ", ".join(r["mode"] for r in results)
            print(f"coopsim delay-margin: interrupted; {done} written to {out}", file=sys.stderr)
        else:
            print("coopsim delay-margin: interrupted before a mode finished", file=sys.stderr)
        raise
    paths = write_margin(out, args.scenario, results, crit, plot=not args.no_plots)
    print(
        f"{'mode':<10} {'theorem':<11} {'tau*':>8} {'stable':>8} {'unstable':>9} "
        f"{'boundary':>9} {'/tau*':>7}"
    )
    for r in results:
        if r["error"]:
            print(f"{r['mode']:<10} no boundary: {r['error']}")
            continue
        ts = r["tau_star"]
        print(
            f"{r['mode']:<10} {r['theorem'] or '-':<11} "
            f"{'-' if ts is None else format(ts, '.4f'):>8} {r['last_stable']:>8.4g} "
            f"{r['first_unstable']:>9.4g} {r['boundary']:>9.4g} "
            f"{r.get('boundary_over_tau_star', float('nan')):>7.3f}"
        )
    for p in paths:
        print(f"  {p}")
    failed = [r for r in results if r["error"]]
    for r in failed:
        print(f"coopsim: error: delay margin ({r['mode']}): {r['error']}", file=sys.stderr)
    if failed:
        return EXIT_INPUT
    return EXIT_OK
