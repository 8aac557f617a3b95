"""Shared helpers: scenario loading with overrides, small runs."""

from __future__ import annotations

from pathlib import Path

from coopsim.config import apply_overrides, parse_scenario, read_yaml

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"


def scenario(rel: str, **sets):
    """Load scenarios/<rel> with dotted-key overrides given as keyword arguments
    (``comms__delay=0.2`` sets comms.delay; values are parsed as YAML)."""
    data = read_yaml(SCENARIOS / rel)
    items = [f"{k.replace('__', '.')}={v}" for k, v in sets.items()]
    return parse_scenario(apply_overrides(data, items), source=rel)


def scenario_files(model: str | None = None) -> list[str]:
    """Every scenario file (relative to scenarios/), or those whose agents.model is ``model``."""
    from coopsim.config import load_scenario

    files = sorted(p.relative_to(SCENARIOS).as_posix() for p in SCENARIOS.rglob("*.yaml"))
    if model is None:
        return files
    return [f for f in files if load_scenario(SCENARIOS / f).agents.model == model]


def assert_cli_error(capsys, args: list[str], sets: list[str], expected: str) -> None:
    """``coopsim ARGS --set S ...`` exits 2 with ``expected`` in one clear message."""
    from coopsim.cli import main

    for item in sets:
        args = [*args, "--set", item]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert expected in err, err
    assert "Traceback" not in err
