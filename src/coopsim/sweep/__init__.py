"""Parameter sweeps and the delay-margin experiment (see docs/SWEEPS.md).

    from coopsim.sweep import load_sweep, make_backend, run_sweep

    if __name__ == "__main__":  # worker processes re-import the main module
        sweep = load_sweep("scenarios/paper/fig05_delay.yaml", [], 20.0, "kinematic",
                           ["comms.delay=0:0.35:0.05"], [], None, 0)
        outcome = run_sweep(sweep, Path("out"), make_backend("local", 2))
        outcome.rows  # the table, sorted by run index

Modules: :mod:`spec` (--param / --random parsing, the run plan, exact YAML values),
:mod:`task` (one run as a pure function of plain data), :mod:`backends` (local
processes, Ray), :mod:`table` (results.csv / .parquet), :mod:`driver` (run, resume),
:mod:`margin` (delay margin), :mod:`plots`, :mod:`cli`. Ray, pyarrow and matplotlib are
imported only when used.
"""

from coopsim.sweep.backends import LocalBackend, RayBackend, make_backend
from coopsim.sweep.driver import Sweep, load_sweep, run_sweep
from coopsim.sweep.margin import Criterion, find_margin, judge, write_margin
from coopsim.sweep.spec import (
    Axis,
    Plan,
    RandomKey,
    Run,
    make_plan,
    parse_param,
    parse_random,
    plan_runs,
    yaml_text,
)
from coopsim.sweep.table import ResultsTable
from coopsim.sweep.task import Job, run_task, run_tasks

__all__ = [
    "Axis",
    "Criterion",
    "Job",
    "LocalBackend",
    "Plan",
    "RandomKey",
    "RayBackend",
    "ResultsTable",
    "Run",
    "Sweep",
    "find_margin",
    "judge",
    "load_sweep",
    "make_backend",
    "make_plan",
    "parse_param",
    "parse_random",
    "plan_runs",
    "run_sweep",
    "run_task",
    "run_tasks",
    "write_margin",
    "yaml_text",
]
