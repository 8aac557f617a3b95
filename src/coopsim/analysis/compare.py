"""The kinematic-vs-dynamic comparison of two runs of the same scenario (same controller,
comms and seed): its numbers, its plot and its console table. The ``coopsim compare``
command (coopsim.cli) runs both modes and writes them.

The numbers, all at the same times: the runs are aligned on the controller's clock s
(equal to physical time t unless the dynamic run is time-governed, when it drives the
same paths more slowly) and compared up to the earlier end, ``compared_at`` (s, and
each run's t there): a run that diverged or was interrupted stops there, and the other
run's errors at that time stand beside its last ones. ``errors`` holds both modes'
errors at that time, ``final_errors`` each mode's own last value (at its own ``t_end``);
``stopped`` says, for a run that did not complete, when (t and s), why and on which
robot. Also each robot's position deviation between the modes (RMS, max, final over
the common controller times), the dynamic run's wheel saturation (the fraction of
control steps at a limit, per robot and wheel, named in ``saturation.meaning``) and
lateral wheel slip (the chassis' sideways speed at the axle, which the kinematic model
(56) assumes is zero).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from coopsim.analysis import plots

ERRORS = ("formation_error", "centroid_error", "tracking_error", "heading_error")
MODES = ("kinematic", "dynamic")
SATURATION_MEANING = {
    "torque_saturated": "fraction of control steps with the wheel torque at its limit "
    "(robot.torque_limit), per robot [left, right]",
    "speed_saturated": "fraction of control steps with the wheel-rate target clamped to "
    "the wheel speed limit (robot.wheel_speed_limit), per robot [left, right]",
}


def stop_of(summary: dict, s_end: float | None = None) -> dict | None:
    """When (physical ``time``, and controller time ``s`` if given), why and where a run
    that did not complete stopped; None if it completed."""
    if summary["status"] == "completed":
        return None
    out = {"status": summary["status"], "time": summary["t_end"]}
    if s_end is not None:
        out["s"] = s_end
    out["cause"] = summary.get("cause", "")
    if summary.get("robot") is not None:
        out["robot"] = summary["robot"]
    return out


def clock(arrays: dict) -> np.ndarray:
    """The controller's clock s at each tick (physical time t where none was recorded),
    cut at the first non-finite value."""
    s = np.asarray(arrays.get("s", arrays["t"]), dtype=float)
    bad = np.flatnonzero(~np.isfinite(s))
    return s[: bad[0]] if bad.size else s


def at_clock(s_src: np.ndarray, x_src: np.ndarray, s_query) -> np.ndarray:
    """``x_src`` (N, ...) recorded on the nondecreasing clock ``s_src`` (N,), linearly
    interpolated at ``s_query`` (Q,) (held at the ends)."""
    s_query = np.atleast_1d(np.asarray(s_query, dtype=float))
    n = min(len(s_src), len(x_src))
    if n == 1:
        return np.repeat(x_src[:1], len(s_query), axis=0)
    s_src = s_src[:n]
    i = np.clip(np.searchsorted(s_src, s_query, side="right") - 1, 0, n - 2)
    span = s_src[i + 1] - s_src[i]
    w = np.clip(np.where(span > 0, (s_query - s_src[i]) / np.where(span > 0, span, 1), 0), 0, 1)
    w = w.reshape(w.shape + (1,) * (x_src.ndim - 1))
    return x_src[i] * (1 - w) + x_src[i + 1] * w


def compare_results(kin, dyn) -> dict:
    """The comparison numbers from two runner Results of the same scenario, aligned on
    the controller's clock s (a time-governed dynamic run drives the same paths as the
    kinematic one, more slowly in physical time; without a governor s = t)."""
    runs = dict(zip(MODES, (kin, dyn), strict=True))
    clocks = {m: clock(r.arrays) for m, r in runs.items()}
    s_c = float(min(c[-1] for c in clocks.values()))  # the earlier end, in controller time
    s_k = clocks["kinematic"]
    grid = np.append(s_k[s_k < s_c], s_c)  # the kinematic ticks up to s_c
    k_xy = at_clock(s_k, kin.arrays["state"][..., :2], grid)
    d_xy = at_clock(clocks["dynamic"], dyn.arrays["state"][..., :2], grid)
    dev = np.hypot(*(k_xy - d_xy).transpose(2, 0, 1))  # (n, m)
    names = [name for name in kin.series if name in dyn.series]
    out = {
        "scenario": kin.summary["scenario"],
        "status": {m: r.summary["status"] for m, r in runs.items()},
        "t_end": {m: r.summary["t_end"] for m, r in runs.items()},
        "s_end": {m: float(c[-1]) for m, c in clocks.items()},
        "stopped": {
            m: stop
            for m, r in runs.items()
            if (stop := stop_of(r.summary, float(clocks[m][-1]))) is not None
        },
        "compared_at": {
            "s": s_c,
            "t": {m: float(at_clock(clocks[m], r.arrays["t"], s_c)[0]) for m, r in runs.items()},
        },
        "errors": {
            name: {m: float(at_clock(clocks[m], r.series[name], s_c)[0]) for m, r in runs.items()}
            for name in names
        },
        "position_deviation": {
            "units": "scenario units (times physics.scale for metres), over the controller "
            "times both runs reached",
            "rms": np.sqrt((dev**2).mean(axis=0)).tolist(),
            "max": dev.max(axis=0).tolist(),
            "final": dev[-1].tolist(),
        },
        "final_errors": {
            name: {m: r.summary["metrics"][name]["final"] for m, r in runs.items()}
            for name in kin.summary["metrics"]
            if name in dyn.summary["metrics"]
        },
        "saturation": {},
    }
    sat = dyn.summary.get("saturation", {})
    if sat:
        out["saturation"] = {"meaning": {k: SATURATION_MEANING.get(k, k) for k in sat}, **sat}
    slip = dyn.arrays.get("extra_lateral_slip")
    if slip is not None and len(slip):
        out["lateral_slip_m_per_s"] = {
            "rms": np.sqrt((slip**2).mean(axis=0)).tolist(),
            "max": np.abs(slip).max(axis=0).tolist(),
        }
    return out


def _stop_text(mode: str, stop: dict) -> str:
    where = f" (robot {stop['robot']})" if "robot" in stop else ""
    return f"{mode} {stop['status']} at t = {stop['time']:.4g} s{where}: {stop['cause']}"


def plot_comparison(path: Path, kin, dyn, title: str) -> None:
    """Both runs' errors against the controller's clock s (kinematic solid, dynamic
    dashed; s = t without a time governor); where a run stopped early, a vertical line
    and an x at its last values say when, why and which robot."""
    named = {k: v for k, v in kin.series.items() if k in ERRORS}
    s_k, s_d = clock(kin.arrays), clock(dyn.arrays)
    other = {k: (s_d, v[: len(s_d)]) for k, v in dyn.series.items() if k in ERRORS}
    events = []
    for mode, run, s in (("kinematic", kin, s_k), ("dynamic", dyn, s_d)):
        stop = stop_of(run.summary)
        if stop is not None:
            where = f", robot {stop['robot']}" if "robot" in stop else ""
            text = f"{mode} {stop['status']} at t = {stop['time']:.4g} s{where}"
            events.append((float(s[-1]), text))
    governed = len(s_d) != len(dyn.arrays["t"]) or not np.allclose(s_d, dyn.arrays["t"][: len(s_d)])
    plots.plot_errors(
        path,
        s_k,
        {k: v[: len(s_k)] for k, v in named.items()},
        title,
        other=other,
        labels=(" (kinematic)", " (dynamic)"),
        events=events,
        xlabel="controller time s (s)" if governed else "t (s)",
    )


def table(cmp: dict) -> str:
    """The comparison for the console: how each run ended, both runs' errors at the same
    (controller) time, the position deviation and the saturation, each labelled with
    what it counts."""
    lines = [
        f"scenario {cmp['scenario']}: "
        + ", ".join(f"{m} {cmp['status'][m]} at t = {cmp['t_end'][m]:.4g} s" for m in MODES)
    ]
    for mode, stop in cmp.get("stopped", {}).items():
        lines.append(f"  {_stop_text(mode, stop)}")
    at = cmp["compared_at"]
    s_c, t_at = at["s"], at["t"]
    early = [m for m in MODES if cmp["s_end"][m] > s_c + 1e-9]  # ran on past s_c
    when = f"at s = {s_c:.4g} s"
    if any(abs(t_at[m] - s_c) > 1e-9 for m in MODES):
        when += " (t = " + ", ".join(f"{t_at[m]:.4g} s {m}" for m in MODES) + ")"
    if early:
        when += ", where the other run ended"
    lines.append(f"  {'metric':<18} {'kinematic':>12} {'dynamic':>12}   {when}")
    for name, v in cmp["errors"].items():
        lines.append(f"  {name:<18} {v['kinematic']:>12.4g} {v['dynamic']:>12.4g}")
    for m in early:
        finals = ", ".join(f"{k} {v[m]:.4g}" for k, v in cmp["final_errors"].items())
        lines.append(f"  {m} at its own end (t = {cmp['t_end'][m]:.4g} s): {finals}")
    dev = cmp["position_deviation"]
    lines.append(
        f"  position deviation per robot (RMS / max / final over s = 0..{s_c:.4g} s, "
        "scenario units):"
    )
    for j, (a, b, c) in enumerate(zip(dev["rms"], dev["max"], dev["final"], strict=True), 1):
        lines.append(f"    robot {j}: {a:.4g} / {b:.4g} / {c:.4g}")
    sat = cmp.get("saturation", {})
    for key, frac in sat.items():
        if key == "meaning":
            continue
        what = sat.get("meaning", {}).get(key, key).replace(", per robot [left, right]", "")
        lines.append(f"  {key}: {what}, per robot (mean of both wheels):")
        lines.append("    " + ", ".join(f"{np.mean(f):.3f}" for f in frac))
    return "\n".join(lines)
