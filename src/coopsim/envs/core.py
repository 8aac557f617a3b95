"""The environments' engine: one scenario's closed loop stepped by actions, with
observations, rewards and the end of an episode. Both environments (gym_env.py,
parallel_env.py) drive it; it imports neither Gymnasium nor PettingZoo.

A step is one control tick (``control_step`` s): the action, one command per agent
((v1 [scenario units/s], v2 [rad/s]) per robot, (u1, u2) per chained agent), goes to
``Simulation.step`` in place of the scenario's law, as ``step(command)`` documents: the
controller still broadcasts, the comms still deliver, the safety filter still applies
(where it is on), the controller's clock runs at physical rate (no time governor: that is
a property of the law's own commands). Actions are clipped to the action box.

The episode ends when the clock reaches ``duration`` (truncated), or when the loop stops
the run as diverged (terminated): a state or command beyond ``output.divergence_bound``
or not finite, or the plant's health check (a tipped robot, a MuJoCo warning; docs/
PHYSICS.md). The same seed gives the same episode bit for bit: ``reset(seed)`` is
``Simulation.reset(seed)``, and the measurement noise of the observations (dynamic mode
with ``physics.pose_noise``) comes from a stream of its own, a child of the same seed.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from coopsim.build import robot_params
from coopsim.config import Scenario, load_scenario
from coopsim.envs import kernels
from coopsim.envs.config import EnvSpec, env_spec
from coopsim.envs.observations import Observer
from coopsim.envs.rewards import Reward, weights_of
from coopsim.errors import ConfigError
from coopsim.sim.comms import FixedTopology
from coopsim.simulation import Simulation

NOISE_STREAM = 2  # spawn key of the observation noise (0, 1: comms, plant: coopsim.batch)


def action_bound(scenario: Scenario) -> np.ndarray:
    """(2,) the largest |v1| (scenario units/s) and |v2| (rad/s) the wheels allow at
    physics.scale: r w_max / scale and 2 r w_max / track (each alone; both at once ask
    more of one wheel than it has, and the dynamic robots' wheel layer clips each wheel);
    (inf, inf) for chained agents."""
    if scenario.agents.model == "chained":
        return np.array([np.inf, np.inf])
    p = robot_params(scenario)
    reach = p.wheel_radius * p.wheel_speed_limit
    return np.array([reach / scenario.physics.scale, 2.0 * reach / p.track])


def as_scenario(scenario, sets=()) -> Scenario:
    """A Scenario from a Scenario or a YAML path (with ``--set``-style overrides)."""
    if isinstance(scenario, Scenario):
        if sets:
            raise ConfigError("sets", "overrides apply to a scenario file, not a Scenario")
        return scenario
    if isinstance(scenario, str | Path):
        return load_scenario(scenario, list(sets))
    raise ConfigError(
        "scenario",
        f"expected a coopsim.config.Scenario or a YAML path, got {type(scenario).__name__}",
    )


class EnvCore:
    """One scenario as an episodic environment of m agents (module docstring).

    scenario    a Scenario or a YAML path (``sets``: overrides such as "comms.delay=0.2")
    mode        "kinematic" or "dynamic" (MuJoCo robots)
    env_config  the ``env:`` settings: an EnvSpec, a dict, or a YAML file (config.py)
    reward      the reward weights as a dict, in place of env_config
    check       enforce the scenario's theorem assumptions (``checks.enforce``)
    """

    def __init__(
        self,
        scenario,
        *,
        mode: str = "kinematic",
        env_config=None,
        reward: dict | None = None,
        sets=(),
        check: bool = True,
    ):
        scn = as_scenario(scenario, sets)
        self.spec: EnvSpec = env_spec(env_config, reward=reward, default=scn.env)
        self.sim = Simulation(scn, mode=mode, check=check)
        built = self.built = self.sim.built
        self.scenario, self.mode, self.m, self.dt = scn, mode, built.m, built.dt
        self.robots = scn.agents.model == "unicycle"
        self.tracking = scn.problem == "tracking"
        prefix = "robot" if self.robots else "agent"
        self.agents = [f"{prefix}_{j}" for j in range(1, self.m + 1)]
        self.bound = action_bound(scn)
        self.weights = weights_of(self.spec.reward, built, mode)
        self.reward = Reward(built, self.weights, self.bound)
        box = self.sim.initial_inbox()
        self.observer = Observer(
            src=box["src"],
            dst=box["dst"],
            m=self.m,
            offset=built.n_nodes - self.m,
            n=built.n,
            n_message=box["sender"].shape[1],
            robots=self.robots,
            tracking=self.tracking,
            formation=built.formation,
            dt=self.dt,
            fixed=isinstance(built.topology, FixedTopology) and built.faults is None,
            offsets=built.offsets,
        )
        self.layout = self.observer.layout
        phys = scn.physics
        noisy = mode == "dynamic" and (phys.pose_noise > 0 or phys.heading_noise > 0)
        self._noise = np.array([phys.pose_noise, phys.pose_noise, phys.heading_noise])
        self._noisy = noisy
        self._clip = bool(np.isfinite(self.bound).all())
        # without measurement noise or faults the loop measures the true state (bit for
        # bit): the observation reads it and its chained state, those of the next tick
        # (Simulation.measure)
        self._ahead = not noisy and built.faults is None
        self._shape = (self.m, 2)
        self._high = np.tile(self.bound, (self.m, 1))  # (m, 2): no broadcasting per step
        self._table = built.reference_table
        self._started = False
        self._over: str | None = None
        self._measured: np.ndarray | None = None  # the measurement behind the observation
        self._desired: np.ndarray | None = None  # the desired pose or q^d the costs use
        self._obs_noise = None

    # -- episodes -----------------------------------------------------------------------

    def reset(self, seed: int) -> tuple[np.ndarray, dict]:
        """Start an episode: ``Simulation.reset(seed)``; the (m, dim) observation and info."""
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ConfigError("seed", "must be an integer >= 0", value=seed)
        self.sim.reset(seed)
        self._started, self._over = True, None
        if self._noisy:
            ss = np.random.SeedSequence(int(seed), spawn_key=(NOISE_STREAM,))
            self._obs_noise = np.random.default_rng(ss)
        obs = self._observe(self.sim.state, self.sim.initial_inbox(), 0, 0.0)
        return obs, {"time": 0.0, "controller_time": 0.0}

    def step(self, action) -> tuple[np.ndarray, float, bool, bool, dict]:
        """One control tick under ``action`` (m, 2): (observation, reward, terminated,
        truncated, info). info: ``costs`` {term: cost rate}, ``time``, ``controller_time``;
        at the end ``status`` (completed | diverged), ``cause`` and ``robot``."""
        if self._over is not None or not self._started:
            self.check_running()
        a = self.check_action(action)
        sim = self.sim
        sim._advance(a[None])  # Simulation.step without the checks just made
        out = sim.outcome
        s = sim.controller_time
        if out is None:  # the plant's own arrays: read now, replaced (not written) by a step
            ahead = sim.measure() if self._ahead else None
            if ahead is None:
                truth, chained = sim.plant.true_state()[0], None
            else:  # the true state, measured by the loop, and its chained state
                truth, chained = ahead
            obs = self._observe(truth, None, 1, s, chained)
        else:
            truth = sim.state
            if not np.isfinite(truth).all():  # the last good state
                truth = sim.trajectory()["state"][-1]
            obs = self._observe(truth, None, 1, s)
        w = self.reward
        diverged = out is not None and out.status == "diverged"
        applied = sim.last_command if w.needs_applied else None
        costs, reward = w.step(truth, self._desired, a, applied, diverged, s)
        info = {"costs": costs, "time": sim.time, "controller_time": s}
        terminated = truncated = False
        if out is not None:
            terminated, truncated = diverged, not diverged
            info.update(status=out.status, cause=out.cause, robot=out.robot)
            self._over = f"{out.status} at t = {out.t_end:.6g} s" + (
                f": {out.cause}" if out.cause else ""
            )
        return obs, reward, terminated, truncated, info

    def check_running(self) -> None:
        """ConfigError unless an episode is under way (reset() called, not yet over)."""
        if not self._started:
            raise ConfigError("step", "call reset() before the first step()")
        if self._over is not None:
            raise ConfigError(
                "step", f"the episode is over ({self._over}); call reset() to start a new one"
            )

    def check_action(self, action) -> np.ndarray:
        """``action`` as a finite (m, 2) float array clipped to the action box, or a
        ConfigError saying what was expected. An action inside the box (each |value| at
        most its bound, which NaN and inf are not) is returned as it is: one comparison."""
        try:
            a = np.asarray(action, dtype=float)
        except (TypeError, ValueError):
            raise ConfigError(
                "action", f"expected an array of numbers of shape ({self.m}, 2): {self._what()}"
            ) from None
        if a.shape != self._shape:
            raise ConfigError(
                "action", f"has shape {a.shape}; expected ({self.m}, 2): {self._what()}"
            )
        if self._clip and kernels.inside(a, self._high):
            return a
        finite = np.isfinite(a)
        if np.count_nonzero(finite) < a.size:
            j = int(np.flatnonzero(~finite)[0]) // 2
            raise ConfigError(
                "action",
                f"{self.agents[j]}'s command {a[j].tolist()} is not finite; "
                "every value must be a finite number",
            )
        if self._clip:  # np.clip's checks cost more than the two ufuncs
            a = np.minimum(np.maximum(a, -self._high), self._high)
        return a

    def _what(self) -> str:
        """What an action holds, for the errors."""
        if self.robots:
            return "one (v1 [scenario units/s], v2 [rad/s]) per robot"
        return "one (u1, u2) per chained agent"

    # -- what the agents see ------------------------------------------------------------

    def _observe(
        self,
        truth: np.ndarray,
        inbox: dict | None,
        age_offset: int,
        s: float,
        chained: np.ndarray | None = None,
    ) -> np.ndarray:
        """The (m, dim) observation of ``truth`` (measured: with noise where the scenario
        has it) and ``inbox`` (None: what the links hold now, ``Simulation.held_messages``
        where it has them, else ``Simulation.inbox``) at controller time s; ``chained``
        the measurement's chained state where the loop has it (None: transformed here);
        keeps the measurement (``_measured``) and the reference the costs compare with
        (``_desired``)."""
        measured = truth
        if self._noisy:
            measured = truth + self._obs_noise.normal(0.0, self._noise, size=truth.shape)
        self._measured = measured
        qd = None
        if self.tracking:
            qd, pose_d = self._reference(s)
            self._desired = pose_d if self.robots else qd
        pose = measured if self.robots else None
        if chained is None and not self.robots:
            chained = measured
        held = None if inbox is not None else self.sim.held_messages()
        if held is not None:
            return self.observer.observe_held(pose, chained, s, qd, held[0], held[1] + age_offset)
        return self.observer.observe(
            pose=pose,
            chained=chained,
            time=s,
            desired=qd,
            inbox=self.sim.inbox if inbox is None else inbox,
            age_offset=age_offset,
        )

    def _reference(self, s: float) -> tuple[np.ndarray, np.ndarray | None]:
        """(q^d (n,), the desired pose (3,) or None) at controller time s: the table's row
        (the clock runs at physical rate under actions: on the table's grid)."""
        tab = self._table
        i = round(s / self.built.controller_step)
        if 0 <= i < len(tab.t) and abs(tab.t[i] - s) <= 1e-9 * max(1.0, s):
            return tab.qd[i], None if tab.pose is None else tab.pose[i]
        at = tab.at(np.array([min(s, tab.t[-1])]))
        return at.qd[0], None if at.pose is None else at.pose[0]

    def state(self) -> np.ndarray:
        """The global state, for centralised critics: the true states (m, d) flattened,
        then (robots) their chained states (m, n), the controller's clock, and (tracking)
        q^d(s)."""
        sim = self.sim
        truth = sim.state
        parts = [truth.ravel()]
        if self.robots:
            parts.append(sim.agents.to_chained(truth[None])[0].ravel())
        s = sim.controller_time
        parts.append([s])
        if self.tracking:
            parts.append(self._reference(s)[0])
        return np.concatenate(parts)

    @property
    def state_dim(self) -> int:
        n, d = self.built.n, 3 if self.robots else self.built.n
        return self.m * (d + (n if self.robots else 0)) + 1 + (n if self.tracking else 0)

    def baseline_action(self) -> np.ndarray:
        """(m, 2) the scenario's law at the current observation (Simulation.law_command on
        the measured state behind it), clipped to the action box."""
        if not self._started:
            raise ConfigError("baseline_action", "call reset() first")
        a = self.sim.law_command(self._measured)
        return np.clip(a, -self.bound, self.bound) if self._clip else a
