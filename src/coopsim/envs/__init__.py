"""Reinforcement-learning environments over coopsim's closed loop (docs/ENVS.md).

    from coopsim.envs import CoopEnv, CoopParallelEnv, BaselinePolicy

    CoopEnv            Gymnasium, centralised: all robots' commands in one action
    CoopParallelEnv    PettingZoo ParallelEnv, one agent per robot
    BaselinePolicy     the scenario's own law as a policy of the observation
    EnvSpec            the env settings (the reward's weights), env_spec() to load them

They need the ``rl`` extra (gymnasium, pettingzoo): ``pip install -e ".[rl]"``. Names
resolve when first used (PEP 562): importing this package imports neither.
"""

from __future__ import annotations

_EXPORTS = {
    "CoopEnv": "coopsim.envs.gym_env",
    "CoopParallelEnv": "coopsim.envs.parallel_env",
    "BaselinePolicy": "coopsim.envs.baseline",
    "EnvSpec": "coopsim.envs.config",
    "RewardSpec": "coopsim.envs.config",
    "env_spec": "coopsim.envs.config",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'coopsim.envs' has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(module), name)


def __dir__() -> list[str]:
    return __all__
