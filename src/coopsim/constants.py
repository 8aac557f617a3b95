"""The constants the command line, the runner, sweeps, plots and the renderer share,
defined once: modes, exit codes, output folders, the robots' colours."""

from __future__ import annotations

import colorsys
import re
from pathlib import Path

MODES = ("kinematic", "dynamic")  # the plant: exact kinematics, or MuJoCo robots

# Exit codes of every command.
EXIT_OK = 0  # the run completed
EXIT_INPUT = 2  # bad input: one message naming the field, no traceback
EXIT_DIVERGED = 3  # the run (or one of a comparison's runs) diverged
EXIT_INTERRUPTED = 130  # Ctrl-C (SIGINT, 128 + 2); the outputs so far are written
EXIT_TERMINATED = 143  # SIGTERM (128 + 15), handled like Ctrl-C

RENDERS = Path("renders")  # where outputs go unless --out or output.dir says otherwise
OUTPUT_LEAVES = (*MODES, "compare", "sweep", "delay_margin")
# a scenario name: it names a folder, so a slug (letters, digits, _ . -, no leading dot)
NAME_RE = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.-]{0,99}")


def default_out(name: str, leaf: str, base: str | Path | None = None) -> Path:
    """The default output folder of a command (``leaf``: the mode for ``run``, or
    compare, sweep, delay_margin): ``renders/<scenario name>/<leaf>``; with the
    scenario's ``output.dir`` (``base``), ``base`` itself for a run and ``base/<leaf>``
    for the others. ``name`` must be a slug (the schema checks it; checked again here
    so that no name can place outputs outside ``renders/``)."""
    from coopsim.errors import ConfigError

    if leaf not in OUTPUT_LEAVES:
        raise ValueError(f"unknown output leaf {leaf!r}; one of {OUTPUT_LEAVES}")
    if base is not None:
        return Path(base) if leaf in MODES else Path(base) / leaf
    if not isinstance(name, str) or not NAME_RE.fullmatch(name):
        raise ConfigError(
            "name",
            "must be a slug of letters, digits, '_', '.' and '-', not starting with a dot",
            value=name,
        )
    return RENDERS / name / leaf


def exit_code(status: str) -> int:
    """The exit code of a run's status (completed, diverged, interrupted)."""
    return {"completed": EXIT_OK, "diverged": EXIT_DIVERGED}.get(status, EXIT_INTERRUPTED)


# The robots' colours, one per robot (robot j is ROBOT_COLORS[j - 1]), used by every
# plot and video so that a robot has the same colour everywhere: saturated enough to
# read on the video's dark floor and on a white plot.
ROBOT_COLORS = (
    (0.12, 0.47, 0.90),  # blue
    (0.90, 0.15, 0.15),  # red
    (0.95, 0.85, 0.10),  # yellow
    (0.60, 0.25, 0.85),  # purple
    (0.10, 0.85, 0.85),  # cyan
    (0.95, 0.40, 0.75),  # pink
    (0.55, 0.90, 0.10),  # lime
    (1.00, 0.55, 0.10),  # orange
    (0.60, 0.40, 0.20),  # brown
    (0.85, 0.85, 0.85),  # light grey
)


def robot_colors(m: int) -> list[tuple[float, float, float]]:
    """m RGB colours in [0, 1]: ROBOT_COLORS, then (beyond ten robots) hues spaced by
    the golden ratio, for every robot."""
    if m <= len(ROBOT_COLORS):
        return list(ROBOT_COLORS[:m])
    return [colorsys.hsv_to_rgb((j * 0.618033988749895) % 1.0, 0.85, 0.95) for j in range(m)]
