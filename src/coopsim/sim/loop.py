"""The simulation loop. Its phase order, written down once:

    for each control tick k (t = k dt):
      1. measure    y = plant.state()                    (poses or chained state)
      2. transform  q = agents.to_chained(y)             (58)/(62), identity for chained
      3. broadcast  Y = [virtual_message(t); message(t, q)]
      4. comms      r = network.exchange(k, Y, positions) (delay, loss, switching)
      5. control    u = controller.control(t, q, r)
      6. actuate    c = agents.to_command(u, q)          (v1, v2) for robots
      7. check      state and command finite and within output.divergence_bound
      8. record, then plant.step(c) holds c for dt (the plant checks its own health)

On the first tick the controller's outputs are checked against its declared shapes
(``n_message``): a ConfigError naming the method and the shape expected.
A DivergedError or KeyboardInterrupt stops the loop; the record keeps what was done.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coopsim.control.base import Controller, check_output
from coopsim.errors import DivergedError
from coopsim.sim.comms import Network
from coopsim.sim.plants import Plant
from coopsim.sim.record import Record


@dataclass
class Outcome:
    status: str  # completed | diverged | interrupted
    record: Record
    t_end: float
    cause: str = ""
    robot: int | None = None
    plant: dict | None = None  # the plant's description (Plant.describe())


def simulate(
    plant: Plant,
    agents,
    controller: Controller,
    network: Network,
    *,
    steps: int,
    dt: float,
    bound: float,
) -> Outcome:
    """Run ``steps`` control ticks of ``dt`` seconds; never raises for divergence or Ctrl-C.

    agents   the agent model (UnicycleAgents or ChainedAgents, coopsim.sim.plants)
    bound    a state or command beyond it in absolute value ends the run as diverged

    The controller sees ``plant.state()`` (a measurement: noisy in dynamic mode with
    pose noise); the record keeps ``plant.true_state()``, so metrics, plots and videos
    show what the robots really did.
    """
    truth = plant.true_state()
    q_true = agents.to_chained(truth)
    m, n_msg = plant.m, controller.n_message
    rec = Record(steps, m, truth.shape[1], q_true.shape[1], dt)
    rec.state[0], rec.q[0] = truth, q_true  # tick 0 is kept whatever happens next
    virtual = controller.virtual_message(0.0)
    if virtual is not None:
        check_output("virtual_message", virtual, (n_msg,))
    k = 0
    try:
        for k in range(steps):
            t = k * dt
            y = plant.state()
            q = agents.to_chained(y)
            msg = controller.message(t, q)
            if k == 0:
                msg = check_output("message", msg, (m, n_msg))
            if virtual is not None:
                msg = np.vstack([controller.virtual_message(t), msg])
            r, graph, age = network.exchange(k, msg, y)
            u = controller.control(t, q, r)
            if k == 0:
                u = check_output("control", u, (m, 2))
            cmd = agents.to_command(u, q)
            truth = plant.true_state()
            q_true = q if truth is y else agents.to_chained(truth)
            _check(t, truth, cmd, bound)
            rec.log_step(k, truth, q_true, u, cmd, graph, age)
            plant.step(cmd)
            extras = plant.extras()
            if extras:
                rec.log_extras(k, extras)
        k = steps
        truth = plant.true_state()
        q_true = agents.to_chained(truth)
        _check(k * dt, truth, np.zeros((plant.m, 2)), bound)
        rec.log_final(k, truth, q_true)
        return Outcome("completed", rec, k * dt)
    except DivergedError as exc:
        rec.k = k
        if not np.isfinite(rec.state[k]).all():  # diverged before tick k was logged
            rec.state[k], rec.q[k] = truth, q_true
        return Outcome("diverged", rec, exc.time, exc.cause, exc.robot)
    except KeyboardInterrupt:
        rec.k = k if np.isfinite(rec.state[k]).all() else max(k - 1, 0)  # last logged tick
        return Outcome("interrupted", rec, rec.k * dt, "interrupted by the user (SIGINT)")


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
