"""Run a sweep: plan the runs, skip those already in the table (``--resume``), execute
the rest on a backend, append each row as it arrives, print how to reproduce it.

The out folder holds ``sweep.json`` (the sweep's definition), ``results.csv`` (and
``results.parquet``), the plots, and ``runs/<index>/`` with ``--keep-runs``.
"""

from __future__ import annotations

import hashlib
import json
import re
import shlex
import sys
from collections.abc import Callable
from contextlib import ExitStack, closing
from dataclasses import dataclass, field
from pathlib import Path

from coopsim.config import apply_overrides, parse_scenario
from coopsim.errors import ConfigError
from coopsim.progress import progress_bar
from coopsim.sweep.spec import Plan, Run, plan_runs, yaml_text
from coopsim.sweep.table import ResultsTable
from coopsim.sweep.task import Job, run_tasks

BATCH = {"kinematic": 256, "dynamic": 16}  # runs per vectorised loop (--batch)


@dataclass(frozen=True)
class Sweep:
    """A sweep's definition: the scenario (as data, and the path it came from), the base
    overrides that apply to every run, the mode and the plan."""

    scenario: str
    data: dict
    base_sets: tuple[str, ...]
    mode: str
    plan: Plan

    def base_data(self) -> dict:
        return apply_overrides(self.data, list(self.base_sets))

    def runs(self) -> list[Run]:
        return plan_runs(self.plan, self.base_data())

    def command(self, run: Run) -> str:
        """The ``coopsim run`` command line that reproduces one run."""
        args = ["coopsim", "run", self.scenario]
        if self.mode != "kinematic":
            args += ["--mode", self.mode]
        for s in (*self.base_sets, *run.sets):
            args += ["--set", s]
        return shlex.join(args)

    def definition(self) -> dict:
        text = json.dumps(self.data, sort_keys=True, default=str)
        return {
            "scenario": self.scenario,
            "scenario_sha256": hashlib.sha256(text.encode()).hexdigest(),
            "mode": self.mode,
            "base_sets": list(self.base_sets),
            **self.plan.definition(),
        }


@dataclass
class SweepOutcome:
    rows: list[dict]  # the whole table, sorted by index
    ran: list[int] = field(default_factory=list)  # indices run by this call
    skipped: int = 0  # runs already in the table (--resume)
    files: list[Path] = field(default_factory=list)


def _flat(text: str) -> str:
    return re.sub(r"\s*\n\s*", " | ", text.strip())


def check_resume(sweep: Sweep, out: Path, rows: list[dict], runs: list[Run]) -> None:
    """Refuse to resume when the table was made by a different sweep."""
    meta = out / "sweep.json"
    if meta.is_file():
        old = json.loads(meta.read_text())
        new = sweep.definition()
        diffs = [
            f"{k}: {old.get(k)!r} then, {new[k]!r} now"
            for k in new
            if k != "scenario" and old.get(k) != new[k]
        ]
        if diffs:
            raise ConfigError(
                "--resume",
                f"the sweep definition changed since {meta} was written: " + "; ".join(diffs),
                hint="rerun with the original options, or start a new --out",
            )
    by_index = {r.index: r for r in runs}
    for row in rows:
        run = by_index.get(row["index"])
        if run is None:
            raise ConfigError(
                "--resume",
                f"{out / 'results.csv'} has run {row['index']}, which this sweep of "
                f"{len(runs)} runs does not define",
                hint="the sweep definition changed; start a new --out",
            )
        stored = {k: row.get(k) for k in run.values}
        planned = {k: yaml_text(v) for k, v in run.values.items()}
        if stored != planned:
            raise ConfigError(
                "--resume",
                f"run {run.index} in the table has {stored}, this sweep defines {planned}",
                hint="the sweep definition changed; start a new --out",
            )


def run_sweep(
    sweep: Sweep,
    out: Path,
    backend,
    *,
    resume: bool = False,
    keep_runs: bool = False,
    echo: Callable[[str], None] | None = print,
    on_row: Callable[[dict], None] | None = None,
    batch: int | None = None,
) -> SweepOutcome:
    """Execute ``sweep`` into ``out``; rows are written as they arrive. ``echo`` gets a
    line per finished row (with its reproducing command); ``on_row`` gets the row.
    ``batch``: runs per vectorised loop (default by mode: BATCH); the runs left are cut
    into chunks of at most that many, enough chunks to keep every worker busy, and each
    chunk is one task of the backend. A KeyboardInterrupt stops the sweep with the
    finished rows kept, and propagates."""
    out = Path(out)
    size = BATCH[sweep.mode] if batch is None else batch
    chunked([], size, 1)  # a bad --batch is an error before anything is written
    runs = sweep.runs()
    keys = sweep.plan.keys
    table = ResultsTable(out / "results.csv", keys)
    done: list[dict] = []
    if table.exists():
        if not resume:
            raise ConfigError(
                "--out",
                f"{out} already holds a sweep's results.csv",
                hint="pass --resume to continue it, or choose another --out",
            )
        done = table.read()
        check_resume(sweep, out, done, runs)
    finished = {r["index"] for r in done}
    todo = [r for r in runs if r.index not in finished]
    by_index = {r.index: r for r in todo}
    job = Job(
        sweep.data,
        sweep.scenario,
        sweep.mode,
        sweep.base_sets,
        str(out / "runs") if keep_runs else None,
    )
    outcome = SweepOutcome(rows=[], skipped=len(finished))
    failures = sum(r["status"] != "completed" for r in done)
    with ExitStack() as stack:
        stack.enter_context(backend)  # joins (or starts) the cluster before anything is written
        out.mkdir(parents=True, exist_ok=True)
        (out / "sweep.json").write_text(json.dumps(sweep.definition(), indent=2) + "\n")
        table.open(done)
        stack.callback(table.close)
        bar = progress_bar(len(runs), unit="run", initial=len(finished))
        if bar is not None:
            stack.callback(bar.close)
        write = bar.write if bar is not None else (echo or (lambda s: None))
        chunks = chunked(todo, size, backend.workers)
        it = stack.enter_context(closing(backend.imap(run_tasks, job, chunks)))
        try:
            for res in (row for rows in it for row in rows):
                if res["status"] == "interrupted":  # Ctrl-C reached an in-process run
                    raise KeyboardInterrupt
                run = by_index[res["index"]]
                row = {"index": run.index}
                row.update({k: yaml_text(v) for k, v in run.values.items()})
                row.update(res)
                row["cause"] = _flat(row.get("cause") or "")
                row["sets"] = [*sweep.base_sets, *run.sets]
                table.append(row)
                outcome.ran.append(run.index)
                failures += row["status"] != "completed"
                if bar is not None:
                    bar.set_postfix_str(f"failed {failures}", refresh=False)
                    bar.update()
                if echo is not None:
                    write(_row_line(row, sweep.command(run)))
                if on_row is not None:
                    on_row(row)
        except KeyboardInterrupt:
            if bar is not None:
                bar.close()
            rows = table.finish()
            print(
                f"coopsim sweep: interrupted with {len(rows)} of {len(runs)} runs in "
                f"{table.path}; continue with --resume",
                file=sys.stderr,
            )
            raise
    outcome.rows = table.finish()
    outcome.files = [table.path]
    if table.path.with_suffix(".parquet").exists():
        outcome.files.append(table.path.with_suffix(".parquet"))
    return outcome


def chunked(todo: list[Run], batch: int, workers: int) -> list[tuple]:
    """The backend's tasks: ((index, sets), ...) chunks of at most ``batch`` runs, and at
    least ``workers`` chunks when there are that many runs (no idle worker)."""
    if isinstance(batch, bool) or not isinstance(batch, int) or batch < 1:
        raise ConfigError(
            "--batch", "must be an integer >= 1 (runs per vectorised loop)", value=batch
        )
    if not todo:
        return []
    size = min(batch, -(-len(todo) // max(1, workers)))
    items = [(r.index, tuple(r.sets)) for r in todo]
    return [(tuple(items[i : i + size]),) for i in range(0, len(items), size)]


def _row_line(row: dict, command: str) -> str:
    finals = [(k[: -len("_final")], v) for k, v in row.items() if k.endswith("_final")]
    shown = " ".join(f"{k}={v:.3g}" for k, v in finals[:2] if v is not None)
    if row["status"] != "completed" and row.get("cause"):
        cause = row["cause"]
        shown += (" " if shown else "") + (cause if len(cause) < 100 else cause[:97] + "...")
    return f"[{row['index']}] {row['status']} {shown}\n    {command}"


def load_sweep(
    scenario: str,
    sets: list[str],
    duration: float | None,
    mode: str,
    params: list[str],
    randoms: list[str],
    samples: int | None,
    seed: int,
) -> Sweep:
    """Read the scenario and parse the sweep options (ConfigError on any mistake)."""
    from coopsim.config import read_yaml
    from coopsim.sweep.spec import make_plan, yaml_text

    data = read_yaml(scenario)
    base = list(sets)
    if duration is not None:
        base.append(f"duration={yaml_text(float(duration))}")
    scn = parse_scenario(apply_overrides(data, base), source=scenario)
    plan = make_plan(params, randoms, samples, seed, dict(scn.sweep.random))
    return Sweep(scenario, data, tuple(base), mode, plan)
