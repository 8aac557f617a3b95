"""The simulation loop, for a batch of B runs of one scenario's variants (B = 1 for a
single run: the same code). Its phase order, written down once:

    for each control tick k of physical time (t = k dt), each run's controller clock s:
      1. measure    y = plant.state()                    (B, m, d) poses or chained states
      2. transform  q = agents.to_chained(y)             (58)/(62), identity for chained
      3. broadcast  Y = [virtual_message(s); message(s, q)]
      4. comms      r = network.exchange(k, Y, positions) (delay, loss, switching; physical time)
      5. control    u = controller.control(s, q, r)
      6. actuate    c = agents.to_command(u, q)          (v1, v2) for robots
      7. govern     lambda = clock.rate(c); c = lambda c (sim/governor.py; 1 without one)
      8. filter     c = safety[b].filter(y[b], c[b])     (collision avoidance; when on;
                    a batch tests every run's constraints in one pass first)
      9. check      state and command finite and within output.divergence_bound
     10. record, then plant.step(c) holds c for dt (the plant checks its own health);
         s += lambda dt

Faults (coopsim.sim.faults, docs/FAULTS.md): at a tick where some run's faults change,
before phase 1, the new fault state goes to the comms layer (link masks, delay spikes,
loss bursts) and to the plant (sensor bias and noise on the measurement of phase 1; wheel,
torque and friction faults in the MuJoCo model); a stopped robot's command is zero after
phase 8. The record keeps which robots are working at each tick. Without faults nothing
of this runs.

A run ends when its controller clock reaches its ``duration`` (exactly: a governed run's
last lambda is cut to land on it), so a governed run takes longer in physical time; or
when it diverges (a failed check or plant health). An ended run is frozen (its plant no
longer moves, its rows stop at its end) while the others go on. On the first tick the
controller's outputs are checked against its declared shapes (``n_message``): a
ConfigError naming the method and the shape expected. A KeyboardInterrupt stops every
run; the record keeps what was done.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from coopsim import interrupts
from coopsim.control.base import Controller, check_output
from coopsim.errors import ConfigError
from coopsim.sim.comms import Network
from coopsim.sim.faults import NEVER, FaultSchedule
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
    run: int = 0  # the run's index in its batch

    def arrays(self) -> dict[str, np.ndarray]:
        """This run's arrays (coopsim.sim.record.Record.arrays)."""
        return self.record.arrays(self.run)


class Sensed(NamedTuple):
    """What phases 1-4 of tick k delivered, per run: the measurement y (B, m, d), the
    chained state q (B, m, n), the relative information r (B, m, n_message), the active
    graph (B,) and the message ages (B, m). Made each tick: a named tuple, which costs
    a third of a frozen dataclass's __init__."""

    k: int
    y: np.ndarray
    q: np.ndarray
    r: np.ndarray
    graph: np.ndarray
    age: np.ndarray


class SingleRun:
    """A controller written for one run ((m, n) states, float t: coopsim.control.base)
    driven as a batch of one; its outputs are checked in its own shapes."""

    batched = True

    def __init__(self, controller):
        self.inner = controller
        self.n_message = controller.n_message

    def message(self, t, q):
        out = self.inner.message(float(t[0]), q[0])
        return check_output("message", out, (q.shape[1], self.n_message))[None]

    def virtual_message(self, t):
        v = self.inner.virtual_message(float(np.asarray(t).reshape(-1)[0]))
        return None if v is None else check_output("virtual_message", v, (self.n_message,))[None]

    def control(self, t, q, r):
        out = self.inner.control(float(t[0]), q[0], r[0])
        return check_output("control", out, (q.shape[1], 2))[None]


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
    """Run one run until its controller's clock reaches ``steps * dt`` s; never raises for
    divergence or Ctrl-C. (Batches: :class:`Loop` and :meth:`Loop.run`.)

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
        safety=None if safety is None else [safety],
    )
    return loop.run()[0]


class Loop:
    """The loop of the module docstring, one tick of every run per :meth:`step`.

    duration  s of controller time, a float or (B,) per run
    safety    one filter per run (or None)
    faults    the runs' timed faults (coopsim.sim.faults.FaultSchedule), or None
    """

    def __init__(
        self,
        plant: Plant,
        agents,
        controller: Controller,
        network: Network,
        *,
        duration,
        dt: float,
        bound,
        clock: Clock | None = None,
        safety: list | None = None,
        faults: FaultSchedule | None = None,
    ):
        if not getattr(controller, "batched", False):
            controller = SingleRun(controller)
        self.plant, self.agents, self.controller, self.network = plant, agents, controller, network
        self.B = plant.B
        if isinstance(controller, SingleRun) and self.B != 1:
            raise ValueError("a controller written for one run drives batches of one")
        self.dt = float(dt)
        self.duration = np.broadcast_to(np.asarray(duration, dtype=float), (self.B,)).copy()
        self.bound = np.broadcast_to(np.asarray(bound, dtype=float), (self.B,)).copy()
        self.clock = clock
        self.safety = safety
        # the filters' fast path for all runs at once (control/safety_batch.py): batches of
        # up to 32 robots, where a loop over the runs' filters would cost ~20 us a run
        self._safety_batch = None
        if safety is not None and self.B > 1:
            from coopsim.control.safety_batch import batch_of  # imports the QP library

            self._safety_batch = batch_of(safety)
        # A constant-rate clock lands on the grid s_k = k (lambda dt) exactly; a governed
        # one accumulates lambda dt and cuts the last tick to land on the duration.
        rate = np.ones(self.B) if clock is None else clock.fixed_rate
        self._rate = None if rate is None else np.asarray(rate, dtype=float)
        self._rate_dt = None if rate is None else self._rate * self.dt  # s_k = k (lambda dt)
        per = self._rate if self._rate is not None else np.ones(self.B)
        self._steps = np.rint(self.duration / (self.dt * per)).astype(np.int64)
        self._first_due = int(self._steps.min())  # no run is due before this tick
        truth = plant.true_state()
        q_true = agents.to_chained(truth)
        self.m, self.n_msg = plant.m, controller.n_message
        rec = self.record = Record(
            int(self._steps.max()), self.B, self.m, truth.shape[2], q_true.shape[2], dt
        )
        rec.state[0], rec.q[0], rec.s[0] = truth, q_true, 0.0
        self.virtual = controller.virtual_message(np.zeros(self.B))
        if self.virtual is not None:
            check_output("virtual_message", self.virtual, (self.B, self.n_msg))
        self.k = 0
        self.s = np.zeros(self.B)
        self.ended = np.zeros(self.B, dtype=bool)
        self._all_on = True  # no run has ended (the hot path skips its masks)
        self.status = np.array(["running"] * self.B, dtype=object)
        self.causes: dict[int, tuple[float, str, int | None]] = {}  # run -> (t, cause, robot)
        self.last = None  # (r, graph index, ages) delivered by the comms at the last tick
        self.sensed: Sensed | None = None  # what this tick's sense() delivered
        self._measured: tuple | None = None  # (k, y, q) of this tick's measure()
        self._ones = np.ones(self.B)
        self._ones.setflags(write=False)
        self._none = np.zeros(self.B, dtype=bool)
        self._none.setflags(write=False)
        self._bound_min = float(self.bound.min())
        self._grid = self._rate is not None  # s on the fixed-rate grid
        # A Python bound on every run's clock: s_hi >= max s, advanced by max lambda dt
        # a tick. Off the grid, while s_hi is two steps short of the shortest duration no
        # run can reach its duration this tick, and both the landing on the duration and
        # the test for it are skipped (each a few numpy calls a tick).
        self._s_hi = 0.0
        self._s_step = self.dt * max(1.0, clock.max_rate if clock is not None else 1.0)
        self._s_far = float(self.duration.min()) * (1 - 1e-12) - 2.0 * self._s_step
        self.faults = faults
        self._fault_tick = NEVER if faults is None else faults.next_tick
        self._stopped: np.ndarray | None = None  # (B, m) robots whose command is zero
        if faults is not None:
            rec.track_working(np.array([p is not None for p in faults.plans]))

    @property
    def active(self) -> np.ndarray:
        """(B,) bool: the runs still going."""
        return ~self.ended

    @property
    def done(self) -> bool:
        """Every run has ended (its clock at its duration, or diverged)."""
        return bool(self.ended.all())

    def _due(self) -> np.ndarray:
        """(B,) bool: the runs whose clock has reached their duration."""
        if self._grid:
            if self.k < self._first_due:
                return self._none
            return self.k >= self._steps
        return self.s >= self.duration * (1 - 1e-12)

    def measure(self) -> tuple[np.ndarray, np.ndarray]:
        """Phases 1-2 of this tick (the faults due at it first), once: the measurement y
        (B, m, d) and its chained state q (B, m, n). :meth:`sense` goes on from them, so a
        caller that reads them between ticks (coopsim.envs, observing the state the next
        tick acts on) moves that work earlier and adds none. The loop's own arrays: read
        them, do not write them. Runs under the caller's floating-point error state."""
        got = self._measured
        if got is not None and got[0] == self.k:
            return got[1], got[2]
        k = self.k
        if k >= self._fault_tick:
            self._apply_faults(k)
        y = self.plant.state()
        q = self.agents.to_chained(y)
        self._measured = (k, y, q)
        return y, q

    def sense(self) -> Sensed:
        """Phases 1-4 of this tick (measure, transform, broadcast, comms), once: what the
        controller (or a policy) acts on. :meth:`act` does the rest; :meth:`step` both.
        Each runs under numpy's errstate(all="ignore"): an ended run's numbers may be
        anything, and the checks (not numpy's warnings) report a run that goes wrong."""
        if self.sensed is not None and self.sensed.k == self.k:
            return self.sensed
        with np.errstate(all="ignore"):
            return self._sense()

    def _sense(self) -> Sensed:
        """:meth:`sense` under the caller's error state."""
        if self.sensed is not None and self.sensed.k == self.k:
            return self.sensed
        k, s, ctl = self.k, self.s, self.controller
        y, q = self.measure()
        msg = ctl.message(s, q)
        if k == 0:
            msg = check_output("message", msg, (self.B, self.m, self.n_msg))
        if self.virtual is not None:
            msg = np.concatenate([ctl.virtual_message(s)[:, None, :], msg], axis=1)
        r, graph, age = self.network.exchange(k, msg, y)
        self.last = (r, graph, age)
        self.sensed = Sensed(k, y, q, r, graph, age)
        return self.sensed

    def _apply_faults(self, k: int) -> None:
        """The faults from tick k on: to the comms layer and the plant (module docstring)."""
        state = self.faults.advance(k)
        self._fault_tick = self.faults.next_tick
        self.network.set_faults(state)
        self.plant.set_faults(state)
        self._stopped = state.stopped

    def step(self, command: np.ndarray | None = None) -> None:
        """One control tick (phases 1-10) of every active run: :meth:`sense`, then
        :meth:`act`, under one error state."""
        with np.errstate(all="ignore"):
            self._sense()
            self._act(command)

    def act(self, command: np.ndarray | None = None) -> None:
        """Phases 5-10 of this tick, on what :meth:`sense` delivered (sensed first if it
        was not).

        ``command`` (B, m, 2), the plant's command ((v1, v2) for robots, (u1, u2) for
        chained agents), replaces phases 5-7 for this tick: the controller still broadcasts
        and the comms still deliver (``last``), the safety filter still applies, and the
        clock runs at physical rate (lambda = 1)."""
        with np.errstate(all="ignore"):
            self._act(command)

    def _act(self, command: np.ndarray | None) -> None:
        """:meth:`act` under the caller's error state."""
        sensed = self._sense()
        k, s, plant, agents, ctl, rec = (
            self.k, self.s, self.plant, self.agents, self.controller, self.record,
        )  # fmt: skip
        if k >= rec.capacity:  # a governed run outlasting the first allotment
            rec.reserve(2 * rec.capacity + 1)
        active = ~self.ended
        y, q, r, graph, age = sensed.y, sensed.q, sensed.r, sensed.graph, sensed.age
        lam = self._ones
        law = None  # the law's own command where the governor scales it
        if command is not None:
            cmd = np.asarray(command, dtype=float)
            if cmd.shape != (self.B, self.m, 2):
                raise ConfigError(
                    "command", f"has shape {cmd.shape}; expected {(self.B, self.m, 2)}"
                )
            u = agents.to_inputs(cmd, q)
        else:
            u = ctl.control(s, q, r)
            if k == 0:
                u = check_output("control", u, (self.B, self.m, 2))
            cmd = agents.to_command(u, q)
            law = cmd
            if self.clock is not None:
                lam = self.clock.rate(cmd, active)
                if not self._grid and self._s_hi > self._s_far:  # land on the duration
                    lam = np.minimum(lam, np.maximum((self.duration - s) / self.dt, 0.0))
                cmd = lam[:, None, None] * cmd
        if self._safety_batch is not None:
            cmd = self._safety_batch.filter(y, cmd, active)
        elif self.safety is not None:
            cmd = cmd.copy()
            for b in np.flatnonzero(active):
                cmd[b] = self.safety[b].filter(y[b], cmd[b])
        if self._stopped is not None:  # faults: a stopped robot's motors give nothing
            cmd = np.where(self._stopped[:, :, None], 0.0, cmd)
        truth = plant.true_state()
        q_true = q if truth is y else agents.to_chained(truth)
        bad = self._check(k * self.dt, truth, cmd, active)
        if self.clock is not None and law is not None:
            bad = bad | self._check_law(k * self.dt, law, active & ~bad)
        rec.log_step(k, truth, q_true, s, u, cmd, lam, graph, age)
        if self.faults is not None:
            rec.working[k] = self.faults.working
        if bad is not self._none and bad.any():  # ended at tick k
            self._keep_last_good(bad, k, truth)
            self._end(bad, k, "diverged")
            active = active & ~bad
        failed = plant.step(cmd, active)
        extras = plant.extras()
        if extras:
            rec.log_extras(k, extras)
        if failed is not None and failed.any():  # tick k was logged; the step failed
            failures = plant.failures
            for b in np.flatnonzero(failed & active):
                cause, robot = failures.get(int(b), ("plant health check failed", None))
                self.causes[int(b)] = ((k + 1) * self.dt, cause, robot)
            self._end(failed & active, k, "diverged")
            active = active & ~failed
        self.k = k + 1
        if command is not None:  # a user command breaks the constant-rate grid
            self._grid = False
        self._s_hi += self._s_step  # on the grid too: a user command may leave it
        if self._grid:
            s_new = self.k * self._rate_dt
        else:
            s_new = s + lam * self.dt
        self.s = s_new if self._all_on else np.where(active, s_new, s)
        if not self._grid and self._s_hi <= self._s_far:  # no clock near its duration
            return
        due = self._due()
        if due is self._none:
            return
        finishing = active & due
        if finishing.any():
            self._finish(finishing)

    def _finish(self, runs: np.ndarray) -> None:
        """Log the final state of ``runs`` (their clocks reached the duration); a final
        state that fails the check ends its run as diverged there."""
        k, rec = self.k, self.record
        truth = self.plant.true_state()
        with np.errstate(all="ignore"):
            q_true = self.agents.to_chained(truth)
        with np.errstate(invalid="ignore"):
            bad = self._check(k * self.dt, truth, np.zeros((self.B, self.m, 2)), runs)
        rec.log_state(k, runs, truth, q_true, self.s)
        if rec.working is not None and k > 0:  # the final row: the last tick's robots
            rec.working[k, runs] = rec.working[k - 1, runs]
        self._keep_last_good(bad, k, truth)
        self._end(runs & ~bad, k, "completed")
        self._end(bad, k, "diverged")

    def _keep_last_good(self, bad: np.ndarray, k: int, state: np.ndarray) -> None:
        """Row k of each ``bad`` run whose ``state`` is not finite: the row before (the
        last good state is its final row)."""
        rec = self.record
        for b in np.flatnonzero(bad):
            if not np.isfinite(state[b]).all():
                rec.state[k, b] = rec.state[max(k - 1, 0), b]
                rec.q[k, b] = rec.q[max(k - 1, 0), b]

    def _end(self, runs: np.ndarray, k: int, status: str) -> None:
        self.ended |= runs
        self._all_on = self._all_on and not runs.any()
        self.record.end[runs] = k
        self.status[runs] = status

    def _check(self, t: float, y: np.ndarray, cmd: np.ndarray, runs: np.ndarray) -> np.ndarray:
        """(B,) bool: the ``runs`` whose state or command is non-finite or beyond the
        bound (the fast path is two reductions; NaN fails <=); causes in ``causes``."""
        if np.abs(y).max() <= self._bound_min and np.abs(cmd).max() <= self._bound_min:
            return self._none  # every run within every bound: two reductions
        ok = (np.abs(y).max(axis=(1, 2)) <= self.bound) & (
            np.abs(cmd).max(axis=(1, 2)) <= self.bound
        )  # the caller ignores invalid-value warnings (NaN fails <=)
        bad = runs & ~ok
        for b in np.flatnonzero(bad):
            with np.errstate(invalid="ignore"):
                big_y, big_c = np.abs(y[b]).max(axis=1), np.abs(cmd[b]).max(axis=1)
            self.causes[int(b)] = (t, *_cause(y[b], cmd[b], big_y, big_c, self.bound[b]))
        return bad

    def _check_law(self, t: float, law: np.ndarray, runs: np.ndarray) -> np.ndarray:
        """(B,) bool: the ``runs`` whose law asks beyond the bound before the governor
        scales it down (a governor at governor.min_lambda hides a law running away)."""
        size = np.abs(law)
        if size.max() <= self._bound_min:  # every run within every bound: one reduction
            return self._none
        big = size.max(axis=2)  # (B, m)
        bad = runs & ~(big.max(axis=1) <= self.bound)
        for b in np.flatnonzero(bad):
            self.causes[int(b)] = (
                t,
                f"the law's command beyond {self.bound[b]:g} (runaway) before the time "
                f"governor scaled it: {big[b].max():.4g}",
                int(np.argmax(big[b])) + 1,
            )
        return bad

    def run(self) -> list[Outcome]:
        """Tick until every run has ended; a Ctrl-C ends them all with the record so far.
        One outcome per run."""
        seen = interrupts.received
        try:
            while not self.done:
                self.step()
        except KeyboardInterrupt:
            self.interrupt()
        except Exception:
            if interrupts.received == seen:
                raise
            self.interrupt()  # a signal's KeyboardInterrupt, replaced by an extension's error
        return self.outcomes()

    def interrupt(self, cause: str = "interrupted by the user (SIGINT)") -> None:
        """End the active runs at their last fully logged tick (Ctrl-C, SIGTERM)."""
        rec = self.record
        last = rec.rows - 1  # the last state row written for every run
        for b in np.flatnonzero(~self.ended):
            rec.end[b] = last
            self.causes[int(b)] = (rec.end[b] * self.dt, cause, None)
        self.status[~self.ended] = "interrupted"
        self.ended[:] = True
        self._all_on = False

    def outcomes(self) -> list[Outcome]:
        """The runs' outcomes as they stand (a run still going reads as running)."""
        out = []
        for b in range(self.B):
            status = str(self.status[b])
            end = int(self.record.end[b]) if self.ended[b] else self.k
            t_end, cause, robot = end * self.dt, "", None
            if b in self.causes:
                t_end, cause, robot = self.causes[b]
            if status == "interrupted":
                t_end = end * self.dt
            stats = {}
            if self.clock is not None:
                stats["clock"] = self.clock.stats(b)
            if self.safety is not None:
                stats["safety"] = self.safety[b].stats()
            s_end = float(self.record.s[end, b]) if self.ended[b] else float(self.s[b])
            out.append(Outcome(status, self.record, t_end, cause, robot, None, s_end, stats, b))
        return out


def _cause(y, cmd, big_y, big_c, bound) -> tuple[str, int]:
    """(cause, robot 1..m) of a failed check of one run."""
    if not (np.isfinite(y).all() and np.isfinite(cmd).all()):
        bad = ~(np.isfinite(y).all(axis=1) & np.isfinite(cmd).all(axis=1))
        return "non-finite state or command", int(np.argmax(bad)) + 1
    if big_y.max() > bound:
        return f"state beyond {bound:g} (runaway): {big_y.max():.3g}", int(np.argmax(big_y)) + 1
    return f"command beyond {bound:g} (runaway): {big_c.max():.3g}", int(np.argmax(big_c)) + 1
