"""What real robots do to the paper's laws: the README's headline table.

Each paper scenario (Figs. 4, 5, 8, 10, 11, 12) at its defaults in four set-ups:

  kinematic, paper          the law straight into the kinematic plant (collisions allowed)
  kinematic, filter+gov.    the same with the safety filter and the time governor on
  dynamic, servo            MuJoCo robots, wheel velocity servos (the dynamic defaults:
                            filter and governor on)
  dynamic, torque           MuJoCo robots, the model-based torque drive (robot.drive)

and per set-up the final formation and centroid errors, the smallest distance between
two robots' safety points over the run (m; the filter's D is 0.2256 m), the slow-down
(physical over controller time), the fraction of ticks the filter changed the command,
the largest fraction of ticks a wheel sat at its speed limit, and the run's status.

Usage (from the repository root; ~25 minutes on 2 cores):

    .venv/bin/python experiments/real_robots.py [--only fig10] [--json out.json]

It prints a Markdown table (the README's) and, with --json, every number it read.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

from coopsim.config import load_scenario
from coopsim.physics.footprint import robot_footprint
from coopsim.runner import run_scenario

PAPER = {
    "fig04": "scenarios/paper/fig04_fixed_graph.yaml",
    "fig05": "scenarios/paper/fig05_delay.yaml",
    "fig08": "scenarios/paper/fig08_switching.yaml",
    "fig10": "scenarios/paper/fig10_virtual_tracking.yaml",
    "fig11": "scenarios/paper/fig11_tracking_delay.yaml",
    "fig12": "scenarios/paper/fig12_tracking_switching.yaml",
}
SETUPS = {
    "kinematic, paper": ("kinematic", []),
    "kinematic, filter+gov.": ("kinematic", ["safety.enabled=true", "governor.enabled=true"]),
    "dynamic, servo": ("dynamic", []),
    "dynamic, torque": ("dynamic", ["robot.drive=torque"]),
}


def closest_m(state: np.ndarray, scale: float) -> float:
    """The smallest distance (m) between two robots' safety points over a trajectory
    (K, m, 3), the points placed as the filter places them (coopsim.physics.footprint)."""
    off = robot_footprint().centre / scale
    p = state[..., :2] + off * np.stack((np.cos(state[..., 2]), np.sin(state[..., 2])), -1)
    i, j = np.triu_indices(state.shape[1], 1)
    d = np.linalg.norm(p[:, i] - p[:, j], axis=-1)
    return float(np.nanmin(d)) * scale


def one(path: str, mode: str, sets: list[str]) -> dict:
    scn = load_scenario(path, sets)
    t0 = time.perf_counter()
    res = run_scenario(scn, mode=mode)
    s, metrics = res.summary, res.summary["metrics"]
    safety = s.get("safety") or {}
    sat = (s.get("saturation") or {}).get("speed_saturated")
    return {
        "status": s["status"],
        "cause": s.get("cause"),
        "converged": s.get("converged"),
        "formation_error": metrics.get("formation_error", {}).get("final"),
        "centroid_error": metrics.get("centroid_error", {}).get("final"),
        "min_distance_m": closest_m(res.arrays["state"], scn.physics.scale),
        "slow_down": (s.get("clock") or {}).get("slow_down", 1.0),
        "filter_changed": safety.get("changed_fraction"),
        "qp_failures": safety.get("qp_failures"),
        "speed_saturated_max": None if sat is None else float(np.max(sat)),
        "wall_s": time.perf_counter() - t0,
    }


def fmt(x, spec: str = ".3g") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return format(x, spec)


def table(rows: dict) -> str:
    head = (
        "| scenario | set-up | formation error | centroid error | min distance (m) | "
        "slow-down | filter active | wheel at limit | status |"
    )
    lines = [head, "|" + "---|" * 9]
    for name, setups in rows.items():
        for setup, r in setups.items():
            status = (
                r["status"]
                if r["status"] != "completed"
                else ("converged" if r["converged"] else "completed, not converged")
            )
            lines.append(
                f"| {name} | {setup} | {fmt(r['formation_error'])} | {fmt(r['centroid_error'])} "
                f"| {fmt(r['min_distance_m'], '.3f')} | {fmt(r['slow_down'], '.2f')}x "
                f"| {fmt(r['filter_changed'], '.1%')} | {fmt(r['speed_saturated_max'], '.1%')} "
                f"| {status} |"
            )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="*", choices=sorted(PAPER), help="scenarios to run")
    ap.add_argument("--json", help="write every number to this file")
    args = ap.parse_args(argv)
    rows: dict = {}
    for name in args.only or PAPER:
        rows[name] = {}
        for setup, (mode, sets) in SETUPS.items():
            r = one(PAPER[name], mode, sets)
            rows[name][setup] = r
            print(f"{name} / {setup}: {r}", file=sys.stderr, flush=True)
    print(table(rows))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
