"""The simulation loop. Its phase order, written down once:

    for each control tick k of physical time (t = k dt), controller clock s:
      1. measure    y = plant.state()                    (poses or chained state)
      2. transform  q = agents.to_chained(y)             (58)/(62), identity for chained
      3. broadcast  Y = [virtual_message(s); message(s, q)]
      4. comms      r = network.exchange(k, Y, positions) (delay, loss, switching; physical time)
      5. control    u = controller.control(s, q, r)
      6. actuate    c = agents.to_command(u, q)          (v1, v2) for robots
      7. govern     lambda = clock.rate(c); c = lambda c (sim/governor.py; 1 without one)
      8. filter     c = safety.filter(y, c)              (collision avoidance; when on)
      9. check      state and command finite and within output.divergence_bound
     10. record, then plant.step(c) holds c for dt (the plant checks its own health);
         s += lambda dt

The run ends when the controller's clock reaches ``duration`` (exactly: the last tick's
lambda is cut to land on it), so a governed run takes longer in physical time.
On the first tick the controller's outputs are checked against its declared shapes
(``n_message``): a ConfigError naming the method and the shape expected.
A DivergedError or KeyboardInterrupt stops the loop; the record keeps what was done.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from coopsim.control.base import Controller, check_output
from coopsim.errors import DivergedError
from coopsim.sim.comms import Network
from coopsim.sim.governor import Clock
from coopsim.sim.plants import Plant
from coopsim.sim.record import Record


@dataclass
class Outcome:
    status: str  # completed | diverged | interrupted
    record: Record
    t_end: float  # physical time reached, s
    cause: str = ""
    robot: int | None = None
    plant: dict | None = None  # the plant's description (Plant.describe())
    s_end: float | None = None  # controller time reached, s
    stats: dict = field(default_factory=dict)  # clock and safety-filter statistics


def simulate(
    plant: Plant,
    agents,
    controller: Controller,
    network: Network,
    *,
    steps: int,
    dt: float,
    bound: float,
    clock: Clock | None = None,
    safety=None,
) -> Outcome:
    """Run until the controller's clock reaches ``steps * dt`` s; never raises for
    divergence or Ctrl-C.

    agents   the agent model (UnicycleAgents or ChainedAgents, coopsim.sim.plants)
    bound    a state or command beyond it in absolute value ends the run as diverged
    clock    the controller's clock (sim/governor.py): None runs it at physical time
    safety   a filter with ``filter(poses (m, 3), cmd (m, 2)) -> cmd`` and ``stats()``
             (coopsim.control.safety.SafetyFilter), or None

    The controller sees ``plant.state()`` (a measurement: noisy in dynamic mode with
    pose noise); the record keeps ``plant.true_state()``, so metrics, plots and videos
    show what the robots really did.
    """
    loop = Loop(
        plant,
        agents,
        controller,
        network,
        duration=steps * dt,
        dt=dt,
        bound=bound,
        clock=clock,
        safety=safety,
    )
    return loop.run()


class Loop:
    """The loop of the module docstring, one tick per :meth:`step` (:meth:`run` runs all)."""

    def __init__(
        self,
        plant: Plant,
        agents,
        controller: Controller,
        network: Network,
        *,
        duration: float,
        dt: float,
        bound: float,
        clock: Clock | None = None,
        safety=None,
    ):
        self.plant, self.agents, self.controller, self.network = plant, agents, controller, network
        self.dt, self.bound, self.duration = float(dt), float(bound), float(duration)
        self.clock = clock
        self.safety = safety
        # A constant-rate clock lands on the grid s_k = k (lambda dt) exactly; a governed
        # one accumulates lambda dt and cuts the last tick to land on the duration.
        self._fixed = 1.0 if clock is None else clock.fixed_rate
        estimate = round(self.duration / (self.dt * (self._fixed or 1.0)))
        self.truth = plant.true_state()
        self.q_true = agents.to_chained(self.truth)
        self.m, self.n_msg = plant.m, controller.n_message
        self.record = Record(estimate, self.m, self.truth.shape[1], self.q_true.shape[1], dt)
        self.record.state[0], self.record.q[0], self.record.s[0] = self.truth, self.q_true, 0.0
        self.virtual = controller.virtual_message(0.0)
        if self.virtual is not None:
            check_output("virtual_message", self.virtual, (self.n_msg,))
        self.k = 0
        self.s = 0.0
        self._steps = estimate if self._fixed is not None else None

    @property
    def done(self) -> bool:
        """The controller's clock has reached the duration."""
        if self._steps is not None:
            return self.k >= self._steps
        return self.s >= self.duration * (1 - 1e-12)

    def step(self) -> None:
        """One control tick (phases 1-10); raises DivergedError."""
        k, s, plant, agents, ctl = self.k, self.s, self.plant, self.agents, self.controller
        if k >= self.record.capacity:  # a governed run outlasting the first allotment
            self.record.reserve(2 * self.record.capacity + 1)
        y = plant.state()
        q = agents.to_chained(y)
        msg = ctl.message(s, q)
        if k == 0:
            msg = check_output("message", msg, (self.m, self.n_msg))
        if self.virtual is not None:
            msg = np.vstack([ctl.virtual_message(s), msg])
        r, graph, age = self.network.exchange(k, msg, y)
        u = ctl.control(s, q, r)
        if k == 0:
            u = check_output("control", u, (self.m, 2))
        cmd = agents.to_command(u, q)
        lam = 1.0
        if self.clock is not None:
            lam = self.clock.rate(cmd)
            if self._fixed is None and s + lam * self.dt > self.duration:
                lam = max((self.duration - s) / self.dt, 0.0)  # land on the duration
            cmd = lam * cmd
        if self.safety is not None:
            cmd = self.safety.filter(y, cmd)
        truth = plant.true_state()
        q_true = q if truth is y else agents.to_chained(truth)
        _check(k * self.dt, truth, cmd, self.bound)
        self.record.log_step(k, truth, q_true, s, u, cmd, lam, graph, age)
        plant.step(cmd)
        extras = plant.extras()
        if extras:
            self.record.log_extras(k, extras)
        self.k = k + 1
        if self._fixed is None:
            self.s = s + lam * self.dt
        else:
            self.s = self.k * (self._fixed * self.dt)

    def finish(self) -> None:
        """Log the final state (after the last tick)."""
        truth = self.plant.true_state()
        q_true = self.agents.to_chained(truth)
        _check(self.k * self.dt, truth, np.zeros((self.m, 2)), self.bound)
        self.record.log_final(self.k, truth, q_true, self.s)

    def run(self) -> Outcome:
        """Tick until done; a divergence or Ctrl-C ends the run with the record so far."""
        rec = self.record
        try:
            while not self.done:
                self.step()
            self.finish()
            return self._outcome("completed", self.k * self.dt)
        except DivergedError as exc:
            k = self.k
            rec.k = k
            if not np.isfinite(rec.state[k]).all():  # diverged before tick k was logged
                truth = self.plant.true_state()
                if np.isfinite(truth).all():
                    rec.state[k], rec.q[k] = truth, self.agents.to_chained(truth)
                else:  # keep the last good row
                    rec.state[k], rec.q[k] = rec.state[max(k - 1, 0)], rec.q[max(k - 1, 0)]
                rec.s[k] = self.s
            return self._outcome("diverged", exc.time, exc.cause, exc.robot)
        except KeyboardInterrupt:
            k = self.k
            rec.k = k if np.isfinite(rec.state[k]).all() else max(k - 1, 0)  # last logged tick
            return self._outcome(
                "interrupted", rec.k * self.dt, "interrupted by the user (SIGINT)"
            )

    def _outcome(self, status: str, t_end: float, cause: str = "", robot=None) -> Outcome:
        stats = {}
        if self.clock is not None:
            stats["clock"] = self.clock.stats()
        if self.safety is not None:
            stats["safety"] = self.safety.stats()
        s_end = float(self.record.s[self.record.k])
        if not math.isfinite(s_end):
            s_end = self.s
        return Outcome(status, self.record, t_end, cause, robot, s_end=s_end, stats=stats)


def _check(t: float, y: np.ndarray, cmd: np.ndarray, bound: float) -> None:
    """Finite and within ``bound``; the fast path is two reductions (NaN fails <=)."""
    if np.abs(y).max() <= bound and np.abs(cmd).max() <= bound:
        return
    if not (np.isfinite(y).all() and np.isfinite(cmd).all()):
        bad = ~(np.isfinite(y).all(axis=1) & np.isfinite(cmd).all(axis=1))
        robot = int(np.argmax(bad)) + 1
        raise DivergedError(t, "non-finite state or command", robot)
    big = np.abs(y).max(axis=1)
    if big.max() > bound:
        robot = int(np.argmax(big)) + 1
        raise DivergedError(t, f"state beyond {bound:g} (runaway): {big.max():.3g}", robot)
    big = np.abs(cmd).max(axis=1)
    robot = int(np.argmax(big)) + 1
    raise DivergedError(t, f"command beyond {bound:g} (runaway): {big.max():.3g}", robot)
