"""A random policy in the centralised environment: one episode, its return and costs.

    .venv/bin/python examples/random_rollout.py [--scenario PATH] [--mode kinematic|dynamic]
        [--duration S] [--seed N] [--set KEY=VALUE ...]

Needs the ``rl`` extra (pip install -e ".[rl]").
"""

from __future__ import annotations

import argparse

import numpy as np

from coopsim.envs import CoopEnv

DEFAULT = "scenarios/paper/fig04_fixed_graph.yaml"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=DEFAULT)
    ap.add_argument("--mode", default="kinematic", choices=("kinematic", "dynamic"))
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    env = CoopEnv(args.scenario, mode=args.mode, sets=[f"duration={args.duration}", *args.sets])
    env.action_space.seed(args.seed)
    env.reset(seed=args.seed)
    total, costs, done = 0.0, {}, False
    while not done:
        _, reward, terminated, truncated, info = env.step(env.action_space.sample())
        total += reward
        for k, v in info["costs"].items():
            costs[k] = costs.get(k, 0.0) + v * env.core.dt
        done = terminated or truncated
    print(f"{env.sim.scenario.name} ({args.mode}), random policy, seed {args.seed}")
    print(f"  ended: {info['status']} at t = {info['time']:.2f} s {info['cause']}".rstrip())
    print(
        f"  return {total:.3f}; integrated cost rates: "
        + ", ".join(f"{k} {v:.3f}" for k, v in costs.items())
    )
    print(f"  final formation error {info['costs'].get('formation', np.nan):.3f} units")


if __name__ == "__main__":
    main()
