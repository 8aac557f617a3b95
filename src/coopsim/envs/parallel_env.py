"""A PettingZoo ParallelEnv: one agent per robot (``robot_1`` .. ``robot_m``, or
``agent_1`` .. for chained agents), all acting at each control tick.

    from coopsim.envs import CoopParallelEnv

    env = CoopParallelEnv("scenarios/paper/fig04_fixed_graph.yaml")
    obs, infos = env.reset(seed=0)        # {agent: (dim,) its own observation}
    actions = {a: env.action_space(a).sample() for a in env.agents}
    obs, rewards, terminations, truncations, infos = env.step(actions)
    env.state()                            # the global state, for a centralised critic

Each agent observes only its own row (coopsim.envs.observations): its measurement and
its inbox. The game is fully cooperative: every agent gets the team's reward
(coopsim.envs.rewards), and the episode ends for all at once (all terminated on a
divergence, all truncated at ``duration``), after which ``agents`` is empty.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from coopsim.envs.core import EnvCore, as_scenario
from coopsim.envs.gym_env import RENDER_MODES, SEED_HIGH, check_render_mode, warn_options
from coopsim.errors import ConfigError


class CoopParallelEnv(ParallelEnv):
    """The decentralised environment (module docstring); arguments as for
    coopsim.envs.CoopEnv."""

    metadata = {  # noqa: RUF012 (the API's class attribute)
        "name": "coopsim_v0",
        "render_modes": list(RENDER_MODES),
        "render_fps": 30,
    }

    def __init__(
        self,
        scenario,
        *,
        mode: str = "kinematic",
        reward: dict | None = None,
        env_config=None,
        sets=(),
        render_mode: str | None = None,
        render_options: dict | None = None,
        gl: str | None = None,
        check: bool = True,
    ):
        check_render_mode(render_mode)
        scn = as_scenario(scenario, sets)
        backend = None
        if render_mode is not None:
            from coopsim.envs.render import prepare

            backend = prepare(scn, gl)
        self.core = EnvCore(scn, mode=mode, env_config=env_config, reward=reward, check=check)
        core = self.core
        self.render_mode = render_mode
        self.metadata = {**type(self).metadata, "render_fps": 1.0 / core.dt}
        self.possible_agents = list(core.agents)
        self.agents: list[str] = []
        self._index = {a: j for j, a in enumerate(self.possible_agents)}
        low, high = core.layout.bounds()
        self._obs_spaces = {
            a: spaces.Box(low, high, dtype=np.float64) for a in self.possible_agents
        }
        self._act_spaces = {
            a: spaces.Box(-core.bound, core.bound, dtype=np.float64) for a in self.possible_agents
        }
        self.state_space = spaces.Box(-np.inf, np.inf, (core.state_dim,), dtype=np.float64)
        self._rng = np.random.default_rng()
        self._view = None
        if render_mode is not None:
            from coopsim.envs.render import LiveView

            self._view = LiveView(core.sim, backend, **(render_options or {}))
        elif render_options:
            raise ConfigError("render_options", "apply only with render_mode='rgb_array'")

    @property
    def layout(self):
        """The columns of an agent's observation (coopsim.envs.observations.Layout)."""
        return self.core.layout

    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs_spaces[self._agent(agent, "observation_space")]

    def action_space(self, agent: str) -> spaces.Box:
        return self._act_spaces[self._agent(agent, "action_space")]

    def _agent(self, agent, where: str) -> str:
        if agent not in self._index:
            raise ConfigError(where, self._not_an_agent(agent))
        return agent

    def _not_an_agent(self, agent) -> str:
        names = self.possible_agents
        return f"{agent!r} is not an agent of this env; its agents are {names[0]} .. {names[-1]}"

    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start an episode: ``Simulation.reset(seed)`` (without a seed, one drawn from
        the env's generator); (observations, infos) per agent."""
        warn_options(options)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        else:
            seed = int(self._rng.integers(SEED_HIGH))
        obs, info = self.core.reset(seed)
        self.agents = list(self.possible_agents)
        return self._per_agent(obs), {a: dict(info) for a in self.agents}

    def step(self, actions: dict):
        """One control tick with every live agent's (2,) action: (observations, rewards,
        terminations, truncations, infos), each a dict over the agents."""
        if not self.agents:
            self.core.check_running()  # before reset, or after the end: the core's error
        if not isinstance(actions, dict):
            raise ConfigError(
                "actions", f"expected a dict {{agent: action}}, got {type(actions).__name__}"
            )
        unknown = [a for a in actions if a not in self._index]
        if unknown:
            raise ConfigError("actions", self._not_an_agent(unknown[0]))
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ConfigError(
                "actions",
                f"no action for {', '.join(missing)}; every live agent acts at every step",
            )
        joint = np.empty((len(self.possible_agents), 2))
        for a in self.agents:
            act = _as_array(actions[a])
            if act is None or act.shape != (2,):
                shape = "not an array of numbers" if act is None else f"shape {act.shape}"
                raise ConfigError(f"actions[{a!r}]", f"has {shape}; expected (2,): {self._unit()}")
            joint[self._index[a]] = act
        obs, reward, terminated, truncated, info = self.core.step(joint)
        agents = self.agents
        out = (
            self._per_agent(obs),
            {a: reward for a in agents},
            {a: terminated for a in agents},
            {a: truncated for a in agents},
            {a: info for a in agents},
        )
        if terminated or truncated:
            self.agents = []
        return out

    def _unit(self) -> str:
        return "(v1 [scenario units/s], v2 [rad/s])" if self.core.robots else "(u1, u2)"

    def _per_agent(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        return {a: obs[j] for j, a in enumerate(self.possible_agents)}

    def baseline_actions(self) -> dict[str, np.ndarray]:
        """{agent: (2,)} the scenario's law at this observation, clipped to the action box
        (coopsim.envs.core.EnvCore.baseline_action)."""
        a = self.core.baseline_action()
        return {agent: a[j] for j, agent in enumerate(self.possible_agents)}

    def state(self) -> np.ndarray:
        """The global state (``state_space``): true states, chained states, clock."""
        return self.core.state()

    def render(self):
        if self._view is None:
            return None
        return self._view.frame()

    def close(self):
        if self._view is not None:
            self._view.close()


def _as_array(value) -> np.ndarray | None:
    """``value`` as a float array, or None if it is not numbers."""
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return None
