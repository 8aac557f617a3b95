"""The constants the command line, the runner, sweeps and the renderer share, defined once."""

from __future__ import annotations

from pathlib import Path

MODES = ("kinematic", "dynamic")  # the plant: exact kinematics, or MuJoCo robots

# Exit codes of every command.
EXIT_OK = 0  # the run completed
EXIT_INPUT = 2  # bad input: one message naming the field, no traceback
EXIT_DIVERGED = 3  # the run (or one of a comparison's runs) diverged
EXIT_INTERRUPTED = 130  # Ctrl-C (SIGINT); the outputs so far are written

RENDERS = Path("renders")  # where outputs go unless --out says otherwise


def default_out(name: str, leaf: str) -> Path:
    """The default output folder of a command: ``renders/<scenario name>/<leaf>``
    (leaf: the mode for ``run``, or compare, sweep, delay_margin)."""
    return RENDERS / name / leaf


def exit_code(status: str) -> int:
    """The exit code of a run's status (completed, diverged, interrupted)."""
    return {"completed": EXIT_OK, "diverged": EXIT_DIVERGED}.get(status, EXIT_INTERRUPTED)
