"""A run's outputs: the summary, the arrays, the plots, and the console table.

The output folder holds ``summary.json`` (status, final states, metrics, theory, the
resolved scenario; strict JSON: a non-finite number is written as null),
``trajectory.npz`` (time, states, inputs, extras, the reference, the metric series) and
the plots (``paths.png`` or ``states.png``, ``errors.png``). A diverged or interrupted
run writes them too, marked by ``status``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from coopsim.analysis import metrics, plots
from coopsim.build import Built
from coopsim.config import scenario_dict
from coopsim.sim.loop import Outcome


def metric_series(built: Built, arrays: dict, c: np.ndarray | None) -> dict[str, np.ndarray]:
    """Every metric that applies to the run, {name: (K+1,) array on arrays["t"]};
    ``c`` is the theorem's predicted limit (None when it predicts none)."""
    ref = built.reference_arrays(len(arrays["t"]) - 1)
    return metrics.series(
        arrays,
        offsets=built.formation if built.scenario.agents.model == "unicycle" else None,
        c=c,
        qd=ref.get("qd"),
        desired_pose=ref.get("pose"),
    )


def summarize(
    built: Built,
    outcome: Outcome,
    *,
    theory: dict,
    mode: str,
    wall: float,
    arrays: dict,
    named: dict,
) -> dict:
    """summary.json as plain data. ``wall`` is the loop's wall time in s, ``arrays`` the
    record's arrays, ``named`` the metric series."""
    scn = built.scenario
    out = {
        "scenario": scn.name,
        "mode": mode,
        "status": outcome.status,
        "t_end": float(outcome.t_end),
        "final_chained": arrays["q"][-1].tolist(),
        "metrics": metrics.summarize(arrays["t"], named, scn.output.tolerance),
        "theory": theory,
        "wall_time_s": wall,
        "real_time_factor": float(outcome.t_end / wall) if wall > 0 else None,
    }
    if outcome.status != "completed":
        out["cause"] = outcome.cause
        if outcome.robot is not None:
            out["robot"] = outcome.robot
    if scn.agents.model == "unicycle":
        out["final_poses"] = arrays["state"][-1].tolist()
    if outcome.plant:
        out["plant"] = outcome.plant
    extras = {k[6:]: v for k, v in arrays.items() if k.startswith("extra_")}
    if extras:
        out["saturation"] = saturation(extras)
    out["resolved_scenario"] = scenario_dict(scn)
    return out


def saturation(extras: dict) -> dict:
    """Per robot, the fraction of steps each wheel's torque or speed was at its limit."""
    out = {}
    for key in ("torque_saturated", "speed_saturated"):
        if key in extras and len(extras[key]):
            out[key] = extras[key].mean(axis=0).tolist()
    return out


def write_outputs(
    out: Path, built: Built, *, summary: dict, arrays: dict, named: dict, with_plots: bool
) -> None:
    """Write summary.json, trajectory.npz and (``with_plots``) the PNGs into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    ref = built.reference_arrays(len(arrays["t"]) - 1)
    np.savez_compressed(
        out / "trajectory.npz",
        **arrays,
        **{f"ref_{k}": v for k, v in ref.items()},
        **{f"metric_{k}": v for k, v in named.items()},
        **({"formation": built.formation} if built.formation is not None else {}),
    )
    write_json(out / "summary.json", summary)
    if not with_plots:
        return
    name = built.scenario.name
    status = "" if summary["status"] == "completed" else f" [{summary['status']}]"
    if built.scenario.agents.model == "unicycle":
        plots.plot_paths(
            out / "paths.png", arrays["state"], built.formation, name + status, ref.get("pose")
        )
    else:
        plots.plot_chained(
            out / "states.png", arrays["t"], arrays["q"], name + status, ref.get("qd")
        )
    plots.plot_errors(
        out / "errors.png", arrays["t"], named, name + status, built.scenario.output.tolerance
    )


def write_json(path: Path, data: dict) -> None:
    """Strict JSON (non-finite numbers as null), indented."""
    path.write_text(json.dumps(finite_json(data), indent=2, allow_nan=False))


def finite_json(x):
    """``x`` with every non-finite float replaced by None (strict JSON has no NaN)."""
    if isinstance(x, dict):
        return {k: finite_json(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [finite_json(v) for v in x]
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x


def result_table(summary: dict) -> str:
    """A short human-readable table of a run's numbers."""
    lines = [
        f"scenario {summary['scenario']} ({summary['mode']}): {summary['status']} "
        f"at t = {summary['t_end']:.4g} s",
    ]
    if summary.get("cause"):
        lines.append(f"  cause: {summary['cause']}")
    th = summary["theory"]
    lines.append(
        f"  theory: {th.get('theorem') or 'none'}"
        + (f", tau* = {th['tau_star']:.4g} s" if "tau_star" in th else "")
    )
    lines.append(f"  {'metric':<18} {'final':>12} {'max':>12} {'t to tol':>10}")
    for name, v in summary["metrics"].items():
        tt = v["time_to_tolerance"]
        lines.append(
            f"  {name:<18} {v['final']:>12.4g} {v['max']:>12.4g} "
            f"{'never' if tt is None else f'{tt:.2f}':>10}"
        )
    if summary.get("real_time_factor"):
        lines.append(
            f"  wall time {summary['wall_time_s']:.3g} s "
            f"({summary['real_time_factor']:.0f}x real time)"
        )
    return "\n".join(lines)
