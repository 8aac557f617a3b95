"""Train a centralised PPO policy (stable-baselines3) on CoopEnv and compare it with a
random policy and the paper's law (the baseline) on the same episode.

    pip install torch==2.13.0            # a CPU build first (plain `torch` may pull CUDA)
    pip install -e ".[rl,train]"         # gymnasium, pettingzoo, stable-baselines3
    .venv/bin/python examples/train_ppo.py [--timesteps 200000] [--n-envs 4]
        [--duration 10] [--scenario PATH] [--save ppo_coop.zip]

Not run in CI. The task: fig04's five robots from the paper's initial poses into the
formation within ``--duration`` seconds (the default reward: formation error, a little
effort, footprint overlap), on fast wheels (robot.wheel_speed_limit = 60 rad/s, robots
passing through each other, as in scenarios/fig05_fast_wheels.yaml) so the action box
does not clip the law. Actions are rescaled to [-1, 1] and observations and
rewards normalised (VecNormalize). docs/ENVS.md says what it reaches.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from coopsim.envs import BaselinePolicy, CoopEnv

DEFAULT = "scenarios/paper/fig04_fixed_graph.yaml"
FAST_WHEELS = ["robot.wheel_speed_limit=60", "physics.collide_robots=false"]


def make_env(args, seed_offset: int = 0):
    import gymnasium as gym

    def thunk():
        env = CoopEnv(
            args.scenario,
            sets=[f"duration={args.duration}", *FAST_WHEELS, *args.sets],
        )
        return gym.wrappers.RescaleAction(env, -1.0, 1.0)

    return thunk


def evaluate(env, act, seed: int = 0) -> tuple[float, float]:
    """(return, final formation error) of one episode of ``act(obs) -> action``."""
    obs, _ = env.reset(seed=seed)
    total, done, info = 0.0, False, {}
    while not done:
        obs, reward, terminated, truncated, info = env.step(act(obs))
        total += reward
        done = terminated or truncated
    return total, info["costs"]["formation"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default=DEFAULT)
    ap.add_argument("--timesteps", type=int, default=200_000)
    ap.add_argument("--n-envs", type=int, default=4)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--save", default=None, help="where to save the trained model (.zip)")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args()

    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    torch.set_num_threads(1)
    venv = VecNormalize(DummyVecEnv([make_env(args) for _ in range(args.n_envs)]))
    model = PPO(
        "MlpPolicy",
        venv,
        n_steps=1024,
        batch_size=256,
        gamma=0.995,
        learning_rate=3e-4,
        seed=args.seed,
        verbose=0,
    )
    t0 = time.perf_counter()
    model.learn(total_timesteps=args.timesteps)
    wall = time.perf_counter() - t0
    if args.save:
        model.save(args.save)

    env = make_env(args)()  # an unnormalised copy for evaluation
    venv.training = False

    def ppo(obs):
        action, _ = model.predict(venv.normalize_obs(obs[None]), deterministic=True)
        return action[0]

    base = BaselinePolicy(env.unwrapped)
    low, high = env.unwrapped.action_space.low, env.unwrapped.action_space.high
    env.action_space.seed(args.seed)
    rows = {
        "random": evaluate(env, lambda obs: env.action_space.sample()),
        "PPO": evaluate(env, ppo),
        # the baseline speaks in the env's units: rescale it to the wrapper's [-1, 1]
        "baseline": evaluate(env, lambda obs: 2 * (base(obs) - low) / (high - low) - 1),
    }
    print(f"{args.timesteps} steps of PPO in {wall:.0f} s ({args.timesteps / wall:.0f} steps/s)")
    print(f"{'policy':9s} {'return':>10s} {'final formation error':>22s}")
    for name, (ret, err) in rows.items():
        print(f"{name:9s} {ret:10.2f} {err:22.3f}")
    print(f"(initial formation error {_initial_error(env):.3f})")


def _initial_error(env) -> float:
    from coopsim.analysis.metrics import formation_error

    sim = env.unwrapped.sim
    return float(formation_error(np.array(sim.scenario.agents.initial_poses), sim.built.formation))


if __name__ == "__main__":
    main()
