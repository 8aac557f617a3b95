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
from coopsim.faults import plot_events
from coopsim.sim.loop import Outcome
from coopsim.sim.record import small_pages


def metric_series(built: Built, arrays: dict, c: np.ndarray | None) -> dict[str, np.ndarray]:
    """Every metric that applies to the run, {name: (K+1,) array on arrays["t"]};
    ``c`` is the theorem's predicted limit (None when it predicts none)."""
    ref = built.reference_at(arrays["s"])
    return metrics.series(
        arrays,
        offsets=built.formation if built.scenario.agents.model == "unicycle" else None,
        c=c,
        qd=ref.get("qd"),
        desired_pose=ref.get("pose"),
        working=arrays.get("working"),  # faults: the robots still working
    )


def metric_series_batch(builts: list[Built], record, cs: list) -> list[dict[str, np.ndarray]]:
    """:func:`metric_series` of B runs of one batch at once, from their shared record
    (coopsim.sim.record.Record, (K+1, B, ...)): one dict per run, cut at the run's end.
    ``cs`` holds each run's predicted limit (or None)."""
    named = _batch_series(builts, record, cs)
    if named is None:
        return [
            metric_series(b, record.arrays(i), None if c is None else np.asarray(c))
            for i, (b, c) in enumerate(zip(builts, cs, strict=True))
        ]
    return [{k: v[: e + 1, b] for k, v in named.items()} for b, e in enumerate(record.end)]


def batch_metrics(builts: list[Built], record, cs: list) -> tuple[list[dict], list[dict]]:
    """Each run's metric series (:func:`metric_series_batch`) and their summary (the
    ``metrics`` of summary.json, coopsim.analysis.metrics.summarize), the summaries made
    for the whole batch at once: the same values as run by run.

    The batch's series and temporaries are large arrays (8 MB a series at B = 1024), made
    on small pages as the record is (coopsim.sim.record: a huge page's first touch
    compacts memory here; the metrics took 0.3-0.5 s instead of 0.2 at B = 1024)."""
    with small_pages():
        named = _batch_series(builts, record, cs)
        tols = [b.scenario.output.tolerance for b in builts]
        ends = record.end
        t = np.arange(int(ends.max()) + 1) * record.dt  # each run's t is the start of this
        if named is None:
            series = metric_series_batch(builts, record, cs)
            return series, [
                metrics.summarize(t[: e + 1], one, tol)
                for one, e, tol in zip(series, ends, tols, strict=True)
            ]
        series = [{k: v[: e + 1, b] for k, v in named.items()} for b, e in enumerate(ends)]
        return series, metrics.summarize_batch(t, named, ends, tols)


def _batch_series(builts: list[Built], record, cs: list) -> dict[str, np.ndarray] | None:
    """The metric series of the batch, {name: (rows, B)} (rows past a run's end: anything),
    or None when some runs have a predicted limit and others not (then run by run)."""
    if any(c is None for c in cs) and not all(c is None for c in cs):
        return None
    ends = record.end
    rows = int(ends.max()) + 1
    first = builts[0]
    robots = first.scenario.agents.model == "unicycle"
    ref = {}  # no reference (Problem 1): no clocks to read it at
    if any(b.reference_table is not None for b in builts):
        s = record.s[:rows].copy()
        for b, e in enumerate(ends):  # past a run's end its clock stays where it stopped
            s[e + 1 :, b] = s[e, b]
        refs = [b.reference_at(s[:, i]) for i, b in enumerate(builts)]
        ref = {k: np.stack([r[k] for r in refs], axis=1) for k in refs[0]}  # (rows, B, ...)
    with np.errstate(all="ignore"):  # an ended run's rows past its end may be anything
        return metrics.series(
            {"q": record.q[:rows], "state": record.state[:rows]},
            offsets=np.stack([b.formation for b in builts]) if robots else None,
            c=None if cs[0] is None else np.stack([np.asarray(c) for c in cs])[:, None, :],
            qd=ref.get("qd"),
            desired_pose=ref.get("pose"),
            working=None if record.working is None else record.working[:rows],  # all True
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
    metrics_summary: dict | None = None,
) -> dict:
    """summary.json as plain data. ``wall`` is the loop's wall time in s, ``arrays`` the
    record's arrays, ``named`` the metric series; ``metrics_summary`` their summary where
    it is made already (:func:`batch_metrics`)."""
    scn = built.scenario
    if metrics_summary is None:
        metrics_summary = metrics.summarize(arrays["t"], named, scn.output.tolerance)
    out = {
        "scenario": scn.name,
        "mode": mode,
        "status": outcome.status,
        "t_end": float(outcome.t_end),
        "final_chained": arrays["q"][-1].tolist(),
        "metrics": metrics_summary,
        "theory": theory,
        "wall_time_s": wall,
        "real_time_factor": float(outcome.t_end / wall) if wall > 0 else None,
    }
    if outcome.status != "completed":
        out["cause"] = outcome.cause + horizon_note(theory, outcome)
        if outcome.robot is not None:
            out["robot"] = outcome.robot
    out.update(convergence(built, out["metrics"]))
    if built.faults is not None:  # what failed when (docs/FAULTS.md)
        out["faults"] = built.faults.summary()
        if "working" in arrays:
            out["working_at_end"] = [int(j) + 1 for j in np.flatnonzero(arrays["working"][-1])]
    clock = outcome.stats.get("clock")
    if clock is not None:
        out["clock"] = {
            **clock,
            "physical_time_s": float(outcome.t_end),
            "controller_time_s": float(outcome.s_end),
            "slow_down": float(outcome.t_end / outcome.s_end) if outcome.s_end else None,
        }
    if "safety" in outcome.stats:
        out["safety"] = outcome.stats["safety"]
    if scn.agents.model == "unicycle":
        out["final_poses"] = arrays["state"][-1].tolist()
    if outcome.plant:
        out["plant"] = outcome.plant
    extras = {k[6:]: v for k, v in arrays.items() if k.startswith("extra_")}
    if extras:
        out["saturation"] = saturation(extras)
    out["warnings"] = warnings(out)
    out["resolved_scenario"] = scenario_dict(scn)
    return out


def horizon_note(theory: dict, outcome: Outcome) -> str:
    """For a divergence past the sigma-process' numerical horizon (theory.sigma_horizon_s,
    or the shorter one of the pose noise), the likely cause, said with the cause."""
    if outcome.status != "diverged" or outcome.s_end is None:
        return ""
    horizons = [theory.get("sigma_horizon_s"), theory.get("sigma_horizon_noise_s")]
    horizon = min((h for h in horizons if h is not None), default=None)
    if horizon is None or outcome.s_end <= horizon:
        return ""
    return (
        f"; past the sigma-process' numerical horizon ~{horizon:.0f} s of controller time "
        "(x_k = q_k e^((k-2) gamma t) amplifies the rounding or noise of the measured pose): "
        "that is the likely cause, not an unstable law"
    )


def goal_metrics(built: Built) -> list[str]:
    """The errors the scenario's theorem promises to drive to zero: the formation (4)/(57)
    or agreement for Problem 1 (and the predicted limit where it gives one), tracking (5)
    with the virtual agent for Problem 2, agreement (rendezvous) without it."""
    scn = built.scenario
    robots = scn.agents.model == "unicycle"
    names = ["formation_error" if robots else "disagreement"]
    if scn.problem == "stationary":
        names.append("limit_error")
    elif built.virtual is not None:
        names.append("centroid_error" if robots else "tracking_error")
    return names


def convergence(built: Built, summary_metrics: dict) -> dict:
    """``converged``: every goal metric ends below output.tolerance (and stays there);
    ``not_converged``: the metrics that do not, with their final values."""
    tol = built.scenario.output.tolerance
    missing = {
        name: summary_metrics[name]["final"]
        for name in goal_metrics(built)
        if name in summary_metrics and summary_metrics[name]["time_to_tolerance"] is None
    }
    out: dict = {"converged": not missing}
    if missing:
        out["not_converged"] = {"tolerance": tol, "final": missing}
    return out


SATURATION_WARN = 0.01  # fraction of ticks


def warnings(summary: dict) -> list[str]:
    """One line per problem the user should know about: wheel saturation above 1% of the
    ticks (naming the keys to change), a run that did not converge."""
    out = []
    for key, what in (("speed_saturated", "wheel speed"), ("torque_saturated", "wheel torque")):
        frac = summary.get("saturation", {}).get(key)
        if frac is None:
            continue
        per_robot = np.asarray(frac).max(axis=1)  # the worse wheel of each robot
        if per_robot.max() > SATURATION_WARN:
            j = int(np.argmax(per_robot))
            lam = (summary.get("clock") or {}).get("lambda_min")
            governed = lam is not None and summary["clock"].get("fraction_slowed", 0) > 0
            fix = (
                (
                    f"the time governor was on (lambda down to {lam:.3g}): lower "
                    "governor.min_lambda, or raise robot.wheel_speed_limit"
                    if governed
                    else "turn the time governor on (--set governor.enabled=true), slow "
                    "the controller with --set physics.time_scale=K (coopsim check gives "
                    "the smallest K), or raise robot.wheel_speed_limit"
                )
                if key == "speed_saturated"
                else "raise robot.torque_limit, slow down (governor.accel, physics.time_scale) "
                "or use robot.drive=torque"
            )
            out.append(
                f"{what} at its limit on {per_robot.max():.1%} of the ticks (robot {j + 1}, "
                f"worst wheel): {fix}"
            )
    nc = summary.get("not_converged")
    if nc and summary.get("status") == "completed":
        finals = ", ".join(f"{k} = {v:.4g}" for k, v in nc["final"].items())
        out.append(
            f"not converged: {finals} at the end, above output.tolerance = {nc['tolerance']:g}"
        )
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
    ref = built.reference_at(arrays["s"])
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
    faults = plot_events(built.faults, float(arrays["t"][-1]))  # (t, label, robots)
    if built.scenario.agents.model == "unicycle":
        plots.plot_paths(
            out / "paths.png", arrays["state"], built.formation, name + status, ref.get("pose"),
            faults=faults, dt=built.dt,
        )  # fmt: skip
    else:
        plots.plot_chained(
            out / "states.png", arrays["t"], arrays["q"], name + status, ref.get("qd"),
            faults=faults,
        )  # fmt: skip
    plots.plot_errors(
        out / "errors.png", arrays["t"], named, name + status, built.scenario.output.tolerance,
        faults=faults,
    )  # fmt: skip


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
    clock = summary.get("clock")
    if clock is not None:
        lines.append(
            f"  clock: controller time {clock['controller_time_s']:.4g} s in physical "
            f"{clock['physical_time_s']:.4g} s (slow-down {clock['slow_down']:.3g}x; lambda "
            f"min {clock['lambda_min']:.3g}, mean {clock['lambda_mean']:.3g}, slowed on "
            f"{clock['fraction_slowed']:.1%} of the ticks)"
        )
    if summary.get("real_time_factor"):
        lines.append(
            f"  wall time {summary['wall_time_s']:.3g} s "
            f"({summary['real_time_factor']:.0f}x real time)"
        )
    for w in summary.get("warnings", []):
        lines.append(f"  warning: {w}")
    return "\n".join(lines)
