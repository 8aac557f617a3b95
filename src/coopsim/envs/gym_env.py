"""A Gymnasium environment: one scenario, all robots' commands in one action.

    from coopsim.envs import CoopEnv

    env = CoopEnv("scenarios/paper/fig10_virtual_tracking.yaml", mode="dynamic")
    obs, info = env.reset(seed=0)          # (m, dim): row j is robot j's observation
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    env.baseline_action()                  # what the scenario's law would command now
    env.state()                            # the global state, for a centralised critic

Spaces (float64): observation Box (m, dim) (coopsim.envs.observations; ``layout`` names
the columns), action Box (m, 2) bounded by the wheels at physics.scale (unbounded for
chained agents). The step, the reward and the end of an episode are
coopsim.envs.core's; docs/ENVS.md has the whole design.
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from coopsim.envs.core import EnvCore, as_scenario
from coopsim.errors import ConfigError

RENDER_MODES = ("rgb_array",)
SEED_HIGH = 2**32  # seeds drawn for unseeded resets lie in [0, SEED_HIGH)


def warn_options(options: dict | None) -> None:
    """The environments take no reset options; the APIs require accepting the argument
    (PettingZoo's API test passes one), so any given are ignored with a warning."""
    if options:
        warnings.warn(
            f"reset options {sorted(options)} ignored: coopsim's environments take none",
            stacklevel=3,
        )


def check_render_mode(render_mode) -> None:
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ConfigError(
            "render_mode", f"must be None or one of {', '.join(RENDER_MODES)}", value=render_mode
        )


class CoopEnv(gym.Env):
    """The centralised environment (module docstring).

    scenario       a coopsim.config.Scenario or a YAML path (``sets``: overrides)
    mode           "kinematic" or "dynamic"
    reward         {term: weight} (coopsim.envs.rewards), or ``env_config``: an EnvSpec,
                   a dict of the ``env:`` section, or a YAML file holding it
    render_mode    None or "rgb_array" (``render_options``: coopsim.render options such
                   as width, height, quality, camera, overlays; ``gl``: egl or osmesa)

    ``reset(seed=s)`` is ``Simulation.reset(s)``: the same seed, the same episode bit for
    bit. Without a seed, the next seed is drawn from the env's generator (Gymnasium's
    convention: a fresh episode each time, reproducible after one seeded reset).
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": 30}  # noqa: RUF012 (the API's)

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
        if render_mode is not None:  # MUJOCO_GL first: the simulation may import mujoco
            from coopsim.envs.render import prepare

            backend = prepare(scn, gl)
        self.core = EnvCore(scn, mode=mode, env_config=env_config, reward=reward, check=check)
        core = self.core
        self.render_mode = render_mode
        self.metadata = {**type(self).metadata, "render_fps": 1.0 / core.dt}
        low, high = core.layout.bounds()
        self.observation_space = spaces.Box(
            np.tile(low, (core.m, 1)), np.tile(high, (core.m, 1)), dtype=np.float64
        )
        bound = np.tile(core.bound, (core.m, 1))
        self.action_space = spaces.Box(-bound, bound, dtype=np.float64)
        self.state_space = spaces.Box(-np.inf, np.inf, (core.state_dim,), dtype=np.float64)
        self._view = None
        if render_mode is not None:
            from coopsim.envs.render import LiveView

            self._view = LiveView(core.sim, backend, **(render_options or {}))
        elif render_options:
            raise ConfigError("render_options", "apply only with render_mode='rgb_array'")

    @property
    def layout(self):
        """The columns of an observation row (coopsim.envs.observations.Layout)."""
        return self.core.layout

    @property
    def sim(self):
        """The coopsim.Simulation underneath (read it; step the env, not the simulation)."""
        return self.core.sim

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        warn_options(options)
        if seed is None:
            seed = int(self.np_random.integers(SEED_HIGH))
        return self.core.reset(seed)

    def step(self, action):
        return self.core.step(action)

    def baseline_action(self) -> np.ndarray:
        """(m, 2) the scenario's own law at this observation, clipped to the action box
        (coopsim.envs.core.EnvCore.baseline_action)."""
        return self.core.baseline_action()

    def state(self) -> np.ndarray:
        """The global state (``state_space``): true states, chained states, clock."""
        return self.core.state()

    def render(self):
        if self._view is None:
            return None  # Gymnasium's convention for render_mode None
        return self._view.frame()

    def close(self):
        if self._view is not None:
            self._view.close()
