"""The paper's law as a policy, beside a random one, in both environments.

    .venv/bin/python examples/baseline.py [--scenario PATH] [--mode kinematic|dynamic]
        [--duration S] [--set KEY=VALUE ...]

The baseline (coopsim.envs.BaselinePolicy) acts on each robot's own observation; its
episode is the scenario's own run with one more control step of message delay (the
observation is taken between ticks), which the script checks against the loop. The
robots have fast wheels and pass through each other, as in
scenarios/fig05_fast_wheels.yaml (robot.wheel_speed_limit = 60 rad/s, so the action box
does not clip the law; physics.collide_robots = false: with contacts, fig04's robots tip
over in dynamic mode, the law's own run included).
"""

from __future__ import annotations

import argparse

import numpy as np

from coopsim import Simulation
from coopsim.envs import BaselinePolicy, CoopEnv, CoopParallelEnv

DEFAULT = "scenarios/paper/fig04_fixed_graph.yaml"
FAST_WHEELS = ["robot.wheel_speed_limit=60", "physics.collide_robots=false"]


def episode(env, policy) -> tuple[float, dict]:
    obs, _ = env.reset(seed=0)
    total, done = 0.0, False
    while not done:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        total += reward
        done = terminated or truncated
    return total, info


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=DEFAULT)
    ap.add_argument("--mode", default="kinematic", choices=("kinematic", "dynamic"))
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()
    sets = [f"duration={args.duration}", *FAST_WHEELS, *args.sets]
    env = CoopEnv(args.scenario, mode=args.mode, sets=sets)
    env.action_space.seed(0)
    for name, policy in (
        ("random", lambda obs: env.action_space.sample()),
        ("baseline", BaselinePolicy(env)),
    ):
        total, info = episode(env, policy)
        print(
            f"{name:9s} return {total:10.3f}  final formation error "
            f"{info['costs']['formation']:.3f}  ({info['status']} at {info['time']:.2f} s"
            + (f": {info['cause']})" if info["cause"] else ")")
        )
    # the same law in the loop itself, with the env's one extra step of message delay
    # (and no time governor: the env's actions run the clock at physical rate)
    delay = env.sim.scenario.comms.delay + env.core.dt
    more = [f"comms.delay={delay:g}", "governor.enabled=false"]
    loop = Simulation.from_yaml(args.scenario, mode=args.mode, sets=[*sets, *more], check=False)
    ref = loop.run().arrays["state"]
    got = env.sim.result().arrays["state"]  # the baseline's episode, the last one run
    gap = np.abs(got - ref).max() if got.shape == ref.shape else np.inf
    print(f"baseline vs the loop with comms.delay = {delay:g} s: largest state gap {gap:.2e}")
    # the decentralised environment: each robot's law on its own observation
    penv = CoopParallelEnv(args.scenario, mode=args.mode, sets=sets)
    policy = BaselinePolicy(penv)
    obs, _ = penv.reset(seed=0)
    total = 0.0
    while penv.agents:
        obs, rewards, *_ = penv.step(policy(obs))
        total += rewards["robot_1"]
    print(f"parallel baseline: team return {total:.3f}")


if __name__ == "__main__":
    main()
