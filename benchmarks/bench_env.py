"""Environment benchmark: what CoopEnv.step costs over the plain loop (Simulation.step).

For each case it drives the same scenario with the same precomputed commands (a smooth
pattern inside the action box) for ``--steps`` control ticks, two ways, one run each:

  plain   ``Simulation.step(command)``: the loop alone
  env     ``CoopEnv.step(action)``: the loop plus the action check, the observation
          (measurement, chained transform, inbox slots), the reward terms (default
          weights) and the end-of-episode test

and prints the time per tick of each and their ratio, against the targets (<= 1.2 at 5
robots, <= 1.05 at 50); ``min`` is the env with the formation term alone (no effort, no
collision: the observation and the step's bookkeeping, nearly the floor of its work).
Cases: fig04 (5 robots) and a 50-robot scenario built here (a 10 x 5 grid 10 units
apart, the fig04 law on a path graph), kinematic and dynamic. Every time is the process's
CPU time (``time.process_time``: another guest's load on this shared machine moved wall
times by up to 2x between runs), the best of ``--repeats``, plain and env interleaved.
Run:

    .venv/bin/python benchmarks/bench_env.py [--steps 400] [--repeats 5]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from coopsim import Simulation
from coopsim.config import load_scenario, parse_scenario, scenario_dict
from coopsim.envs import CoopEnv
from coopsim.envs.core import action_bound

ROOT = Path(__file__).resolve().parents[1]
FIG04 = ROOT / "scenarios" / "paper" / "fig04_fixed_graph.yaml"
TARGETS = {5: 1.2, 50: 1.05}
LEAN = {"effort": 0.0, "collision": 0.0}  # the ``min`` column: formation alone


def grid_scenario(m: int = 50, spacing: float = 10.0, seconds: float = 10.0):
    """m robots on a grid ``spacing`` units apart (4 m at fig04's physics.scale, 0.4 m
    per unit: far apart), the formation the grid itself, fig04's law on a path graph."""
    data = scenario_dict(load_scenario(FIG04))
    cols = 10
    k = np.arange(m)
    xy = np.column_stack([(k % cols) * spacing, (k // cols) * spacing])
    data.update(name=f"grid{m}", duration=seconds)
    data["agents"] = {
        "model": "unicycle",
        "initial_poses": [[float(x), float(y), 0.1 * (i % 3)] for i, (x, y) in enumerate(xy)],
        "formation": [[float(x), float(y)] for x, y in xy],
    }
    return parse_scenario(data, source=f"grid{m}")


def commands(scn, steps: int) -> np.ndarray:
    """(steps, m, 2) a smooth pattern at a quarter of the action bound."""
    bound = action_bound(scn)
    t = np.arange(steps)[:, None] * scn.control_step
    phase = np.arange(scn.m)[None, :]
    out = np.empty((steps, scn.m, 2))
    out[..., 0] = 0.25 * bound[0] * (1.0 + 0.2 * np.sin(0.5 * t + phase))
    out[..., 1] = 0.25 * bound[1] * np.sin(0.3 * t + phase)
    return out


def time_plain(sim: Simulation, cmds: np.ndarray) -> float:
    sim.reset(0)
    step = sim.step
    t0 = time.process_time()
    for c in cmds:
        step(c)
    return time.process_time() - t0


def time_env(env: CoopEnv, cmds: np.ndarray) -> float:
    env.reset(seed=0)
    step = env.step
    t0 = time.process_time()
    for c in cmds:
        step(c)
    return time.process_time() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    seconds = (args.steps + 1) * 0.01
    cases = [("fig04", load_scenario(FIG04, [f"duration={seconds:g}"])), ("grid50", None)]
    print(f"{args.steps} ticks, best of {args.repeats}")
    print(
        f"{'case':8} {'mode':9} {'m':>3} {'plain us':>9} {'env us':>9} {'ratio':>6} "
        f"{'min':>6}  target"
    )
    ok = True
    for name, scn in cases:
        if scn is None:
            scn = grid_scenario(seconds=seconds)
        for mode in ("kinematic", "dynamic"):
            sim = Simulation(scn, mode=mode, check=False)
            env = CoopEnv(scn, mode=mode, check=False)
            lean = CoopEnv(scn, mode=mode, check=False, reward=LEAN)
            cmds = commands(scn, args.steps)
            plain = env_t = lean_t = np.inf
            for _ in range(args.repeats):
                plain = min(plain, time_plain(sim, cmds))
                env_t = min(env_t, time_env(env, cmds))
                lean_t = min(lean_t, time_env(lean, cmds))
            ratio = env_t / plain
            target = TARGETS[scn.m]
            ok &= ratio <= target
            per = 1e6 / args.steps
            print(
                f"{name:8} {mode:9} {scn.m:3d} {plain * per:9.1f} {env_t * per:9.1f} "
                f"{ratio:6.3f} {lean_t / plain:6.3f}  <= {target}"
                + ("" if ratio <= target else "  MISSED")
            )
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
