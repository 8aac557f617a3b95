"""The kinematic-vs-dynamic comparison of two runs of the same scenario (same controller,
comms and seed): its numbers, its plot and its console table. The ``coopsim compare``
command (coopsim.cli) runs both modes and writes them.

The numbers: both modes' final errors side by side, each robot's position deviation
between the modes (RMS, max, final), wheel saturation fractions and lateral wheel slip
(the chassis' sideways speed at the axle, which the kinematic model (56) assumes is zero).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from coopsim.analysis import plots

ERRORS = ("formation_error", "centroid_error", "tracking_error", "heading_error")


def compare_results(kin, dyn) -> dict:
    """The comparison numbers from two runner Results of the same scenario."""
    k_state, d_state = kin.arrays["state"], dyn.arrays["state"]
    n = min(len(k_state), len(d_state))
    dev = np.hypot(*(k_state[:n, :, :2] - d_state[:n, :, :2]).transpose(2, 0, 1))  # (n, m)
    out = {
        "scenario": kin.summary["scenario"],
        "status": {"kinematic": kin.summary["status"], "dynamic": dyn.summary["status"]},
        "t_end": {"kinematic": kin.summary["t_end"], "dynamic": dyn.summary["t_end"]},
        "position_deviation": {
            "units": "scenario units (times physics.scale for metres)",
            "rms": np.sqrt((dev**2).mean(axis=0)).tolist(),
            "max": dev.max(axis=0).tolist(),
            "final": dev[-1].tolist(),
        },
        "final_errors": {
            name: {
                "kinematic": kin.summary["metrics"][name]["final"],
                "dynamic": dyn.summary["metrics"][name]["final"],
            }
            for name in kin.summary["metrics"]
            if name in dyn.summary["metrics"]
        },
        "saturation": dyn.summary.get("saturation", {}),
    }
    slip = dyn.arrays.get("extra_lateral_slip")
    if slip is not None and len(slip):
        out["lateral_slip_m_per_s"] = {
            "rms": np.sqrt((slip**2).mean(axis=0)).tolist(),
            "max": np.abs(slip).max(axis=0).tolist(),
        }
    return out


def plot_comparison(path: Path, kin, dyn, title: str) -> None:
    named = {k: v for k, v in kin.series.items() if k in ERRORS}
    other = {k: (dyn.arrays["t"], v) for k, v in dyn.series.items() if k in ERRORS}
    plots.plot_errors(
        path, kin.arrays["t"], named, title, other=other, labels=(" (kinematic)", " (dynamic)")
    )


def table(cmp: dict) -> str:
    lines = [
        f"scenario {cmp['scenario']}: kinematic {cmp['status']['kinematic']}, "
        f"dynamic {cmp['status']['dynamic']}"
    ]
    lines.append(f"  {'metric':<18} {'kinematic':>12} {'dynamic':>12}")
    for name, v in cmp["final_errors"].items():
        lines.append(f"  {name:<18} {v['kinematic']:>12.4g} {v['dynamic']:>12.4g}")
    dev = cmp["position_deviation"]
    lines.append("  position deviation per robot (RMS / max / final, scenario units):")
    for j, (a, b, c) in enumerate(zip(dev["rms"], dev["max"], dev["final"], strict=True), 1):
        lines.append(f"    robot {j}: {a:.4g} / {b:.4g} / {c:.4g}")
    sat = cmp.get("saturation", {})
    for key, frac in sat.items():
        lines.append(f"  {key}: " + ", ".join(f"{np.mean(f):.3f}" for f in frac))
    return "\n".join(lines)
