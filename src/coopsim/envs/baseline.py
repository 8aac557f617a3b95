"""The paper's laws as a policy of the observation: the baseline a learned policy is
compared with, in the same environment and on the same information.

    policy = BaselinePolicy(env)           # a CoopEnv or a CoopParallelEnv
    action = policy(obs)                   # (m, dim) -> (m, 2), or {agent: row} -> {agent: (2,)}

Agent j's command is the scenario's controller (``control`` of the sigma-process or the
backstepping law) on agent j's row alone: its chained state, the clock, and the relative
information r_j = sum over its slots of weight (own - message) (coopsim.sim.comms),
clipped to the action box. So it is decentralised, and it sees what a learned policy
sees: the messages as of the last exchange, one control step older than those the
built-in loop uses at its own tick. On a fixed graph with one delay N and an ideal
channel, the baseline's episode is the scenario's own run with ``comms.delay`` raised by
one ``control_step`` (the delay margin tau* says how much room that leaves; tests pin
it). It equals ``env.baseline_action()`` (Simulation.law_command), computed another way.
"""

from __future__ import annotations

import numpy as np

from coopsim.errors import ConfigError


class BaselinePolicy:
    """The scenario's law as a policy (module docstring)."""

    def __init__(self, env):
        core = getattr(env, "core", env)
        self._core = core
        self._ctl = core.sim.controller
        if not getattr(self._ctl, "batched", False):
            raise ConfigError("controller", "the baseline is the scenario's built-in law")

    def __call__(self, obs):
        if isinstance(obs, dict):
            names = list(obs)
            acts = self.act(np.stack([obs[a] for a in names]))
            return {a: acts[i] for i, a in enumerate(names)}
        return self.act(np.asarray(obs, dtype=float))

    def act(self, rows: np.ndarray) -> np.ndarray:
        """(k, 2) commands of k agents from their observation rows (k, dim): any of the
        agents, in any order (each row is all its agent's law needs)."""
        core = self._core
        lay = core.layout
        if rows.ndim != 2 or rows.shape[1] != lay.dim:
            raise ConfigError("obs", f"has shape {rows.shape}; expected (k, {lay.dim}) rows")
        q = rows[None, :, lay.fields["chained"]]
        s = rows[:1, lay.fields["time"].start]  # (1,): one clock
        r = core.observer.relative(rows)[None]
        u = self._ctl.control(s, q, r)
        cmd = core.sim.agents.to_command(u, q)[0]  # (v1, v2) of (58), or u itself
        return np.clip(cmd, -core.bound, core.bound) if np.isfinite(core.bound).all() else cmd
