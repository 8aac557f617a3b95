"""One run (or one batch of runs) of a sweep, as a pure function of plain data (so any
backend can ship it).

A task gets the scenario as the dict read from YAML, the ``--set`` strings (the sweep's
base overrides, then the run's swept values) and the mode: exactly what
``coopsim run SCENARIO --mode M --set ...`` does, so a row is reproduced by that command.
It never raises for a bad run: a divergence is a row with status ``diverged``, an error
(a bad combination of values, a failed assumption, any exception) a row with status
``error`` and the message in ``cause``.

:func:`run_tasks` runs a chunk of a sweep's runs through ``coopsim.runner.run_batch``:
the runs that can share one vectorised loop do (coopsim.batch), and each row is what the
run gives alone (its arrays bit for bit).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from coopsim.config import apply_overrides, parse_scenario
from coopsim.errors import CoopsimError


@dataclass(frozen=True)
class Job:
    """What every task of a sweep shares (pickled once per worker or put in Ray's store)."""

    data: dict  # the scenario as read from YAML
    source: str  # its path, for error messages
    mode: str
    base_sets: tuple[str, ...] = ()
    keep_root: str | None = None  # runs/<index>/ folders under it, with --keep-runs


def integral_abs(t: np.ndarray, x: np.ndarray) -> float:
    """The time integral of |x| by the trapezoid rule (IAE), in metric units x seconds."""
    if len(t) < 2:
        return 0.0
    a = np.abs(x)
    return float(np.sum(0.5 * (a[1:] + a[:-1]) * np.diff(t)))


def result_row(summary: dict, series: dict, t: np.ndarray) -> dict:
    """The numbers of one finished run, flat (one table row without its index/values)."""
    th = summary.get("theory", {})
    row = {
        "status": summary["status"],
        "cause": summary.get("cause", ""),
        "t_end": summary["t_end"],
        "theorem": th.get("theorem") or "",
        "tau_star": th.get("tau_star"),
    }
    for name, m in summary["metrics"].items():
        row[f"{name}_final"] = m["final"]
        row[f"{name}_iae"] = integral_abs(t, series[name])
        row[f"{name}_t_tol"] = m["time_to_tolerance"]
    for name, per_robot in summary.get("saturation", {}).items():
        row[name] = float(np.mean(per_robot))  # mean over robots and wheels
    return row


def scenario_of(job: Job, sets: tuple[str, ...] | list[str]):
    return parse_scenario(apply_overrides(job.data, [*job.base_sets, *sets]), source=job.source)


def run_tasks(job: Job, items: tuple[tuple[int, tuple[str, ...]], ...]) -> list[dict]:
    """Run a chunk of the sweep, (index, sets) per run, as batches; one row per run, in
    order (``wall_s``: the chunk's wall time shared over its runs)."""
    from coopsim.results import write_outputs
    from coopsim.runner import run_batch

    t0 = time.perf_counter()
    rows: list[dict] = [{"index": i} for i, _ in items]
    scns, where = [], []
    for row, (_, sets) in zip(rows, items, strict=True):
        try:
            scns.append(scenario_of(job, sets))
            where.append(row)
        except CoopsimError as exc:
            row.update(status="error", cause=str(exc))
    try:
        results = run_batch(scns, job.mode)
    except Exception as exc:  # a failure of the batch is every one of its rows
        results = [exc] * len(scns)
    for row, res in zip(where, results, strict=True):
        if isinstance(res, CoopsimError):
            row.update(status="error", cause=str(res))
        elif isinstance(res, Exception):
            row.update(status="error", cause=f"{type(res).__name__}: {res}")
        else:
            row.update(result_row(res.summary, res.series, res.arrays["t"]))
            if job.keep_root:
                write_outputs(
                    Path(job.keep_root) / str(row["index"]),
                    res.built,
                    summary=res.summary,
                    arrays=res.arrays,
                    named=res.series,
                    with_plots=res.built.scenario.output.plots,
                )
    wall = (time.perf_counter() - t0) / max(len(items), 1)
    for row in rows:
        row["wall_s"] = wall
    return rows


def run_task(job: Job, index: int, sets: tuple[str, ...]) -> dict:
    """Run one point of the sweep; always returns a row (``index``, numbers, ``wall_s``)."""
    return run_tasks(job, ((index, tuple(sets)),))[0]
