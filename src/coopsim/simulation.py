"""The public Python API: one scenario's closed loop, driven tick by tick or to the end.

    from coopsim import Simulation

    sim = Simulation.from_yaml("scenarios/paper/fig04_fixed_graph.yaml", mode="dynamic")
    sim.step()                  # one control tick of the scenario's own controller
    sim.step(np.zeros((5, 2)))  # or of your command: (v1, v2) per robot
    sim.state, sim.chained, sim.time, sim.messages   # what the loop sees now
    sim.model, sim.data         # MuJoCo's MjModel / MjData (dynamic mode)
    sim.law_command()           # the law's command now, advancing nothing (coopsim.envs)
    result = sim.run()          # on to the end; the numbers of summary.json
    sim.save("out/")            # summary.json, trajectory.npz, plots (video=True: MP4)

A controller of your own (``coopsim.control.base.Controller``: ``n_message``,
``message``, ``virtual_message``, ``control``) replaces the built-in law with
``controller=``; it is checked before the run (:func:`coopsim.control.base.check_controller`)
and the summary makes no theorem claim for it. The command line (``coopsim run``,
``compare``, ``sweep``) runs through this class. docs/API.md has complete examples.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from coopsim.batch import parts_of
from coopsim.build import Built, build
from coopsim.config import Scenario, load_scenario
from coopsim.constants import MODES
from coopsim.control.base import Controller, check_controller
from coopsim.errors import ConfigError
from coopsim.results import metric_series, summarize, write_outputs
from coopsim.sim.comms import FixedTopology, Network
from coopsim.sim.loop import Loop, Outcome
from coopsim.theory import enforce, report


@dataclass(frozen=True)
class Result:
    """A finished (or stopped) run: the outcome, the theory report, summary.json's data,
    the record's arrays and the metric series (name -> (K+1,) on arrays["t"])."""

    built: Built
    outcome: Outcome
    theory: dict
    summary: dict
    arrays: dict
    series: dict
    wall_time: float  # s, the loop's wall time


def user_theory(controller) -> dict:
    """The theory report of a run with the user's controller: no theorem is claimed."""
    name = f"{type(controller).__module__}:{type(controller).__qualname__}"
    return {
        "theorem": None,
        "problem": None,
        "assumptions": [],
        "notes": [f"user controller {name}: the paper's theorems are not claimed for it"],
        "controller": name,
    }


class Simulation:
    """One scenario's closed loop (module docstring).

    scenario    a validated :class:`coopsim.config.Scenario`
    mode        "kinematic" (exact kinematics) or "dynamic" (MuJoCo robots)
    controller  your own controller in place of the scenario's law, or None
    check       enforce the theorem's assumptions (``checks.enforce``) for the built-in law
    built       the scenario already built (coopsim.build.build), to skip building it again
    """

    def __init__(
        self,
        scenario: Scenario,
        *,
        mode: str = "kinematic",
        controller: Controller | None = None,
        check: bool = True,
        built: Built | None = None,
    ):
        if mode not in MODES:
            raise ConfigError("mode", f"must be one of {', '.join(MODES)}", value=mode)
        self.scenario, self.mode = scenario, mode
        self.built = build(scenario) if built is None else built
        if controller is None and scenario.controller.custom is not None:
            from coopsim.control.user import load_controller

            controller = load_controller(scenario.controller.custom, self.built)
        self._user = controller
        if controller is None:
            self.theory = report(self.built)
            if check:
                enforce(self.theory, scenario.checks.enforce)
        else:
            self.theory = user_theory(controller)
        self.reset()

    @classmethod
    def from_yaml(
        cls,
        path,
        *,
        mode: str = "kinematic",
        sets: list[str] | tuple[str, ...] = (),
        controller: Controller | None = None,
        check: bool = True,
    ) -> Simulation:
        """Load a scenario file with ``--set``-style overrides (``"comms.delay=0.2"``)."""
        return cls(load_scenario(path, list(sets)), mode=mode, controller=controller, check=check)

    # -- driving ------------------------------------------------------------------------

    def reset(self, seed: int | None = None) -> None:
        """Back to t = 0 with fresh plant, comms, controller and filter; the random streams
        (comms loss and jitter, pose noise) are children of ``seed`` (default: the
        scenario's ``seed``), so the same seed gives the same run, bit for bit."""
        built = self.built
        seed = built.scenario.seed if seed is None else int(seed)
        if self._user is not None:
            from coopsim.model.chained import poses_to_chained

            q0 = (
                built.initial
                if built.offsets is None
                else poses_to_chained(built.initial, built.offsets)
            )
            check_controller(self._user, q0, virtual=built.virtual is not None)
        parts = parts_of([built], self.mode, seeds=[seed], controller=self._user)
        self.plant, self.agents, self.controller = parts.plant, parts.agents, parts.controller
        self._loop = parts.loop()
        self._outcome: Outcome | None = None
        self._wall = 0.0
        self._held_ok = self._fixed_without_faults()
        self._measures = type(self._loop) is Loop  # a tick that starts with Loop.measure

    def _fixed_without_faults(self) -> bool:
        """Whether the run's comms are the discrete loop's Network over a fixed graph
        without faults (the links' weights stay those of the first tick)."""
        loop = self._loop
        return (
            type(loop) is Loop
            and type(loop.network) is Network
            and not loop.faults
            and isinstance(self.built.topology, FixedTopology)
        )

    def step(self, command: np.ndarray | None = None) -> None:
        """One control tick: the scenario's controller, or ``command`` (m, 2) as the plant's
        command ((v1, v2) per robot, (u1, u2) per chained agent). A run that leaves its
        bounds (or whose plant fails its health check) ends there as diverged: ``done``
        turns true and ``result()`` says why. After the end a step is an error."""
        if self.done:
            raise ConfigError(
                "step", "the run is over (done); call reset() to start again", value=self.time
            )
        if command is not None:
            command = np.asarray(command, dtype=float)
            want = (self.built.m, 2)
            if command.shape != want:
                raise ConfigError(
                    "command",
                    f"has shape {command.shape}; expected {want}: one (v1, v2) per robot, "
                    "or (u1, u2) per chained agent",
                )
            command = command[None]
        self._advance(command)

    def _advance(self, command: np.ndarray | None) -> None:
        """:meth:`step` after its checks: ``command`` (1, m, 2) float or None (the law).
        coopsim.envs calls it with the action it has already checked."""
        loop = self._loop
        t0 = time.perf_counter()
        loop.step(command)
        self._wall += time.perf_counter() - t0
        if loop.done:
            self._outcome = loop.outcomes()[0]

    def run(self) -> Result:
        """Tick to the end (the controller's clock at ``duration``) and return the result.
        A divergence or Ctrl-C ends the run early; the result says which (``status``)."""
        t0 = time.perf_counter()
        self._outcome = self._loop.run()[0]
        self._wall += time.perf_counter() - t0
        return self.result()

    # -- what the loop sees -------------------------------------------------------------

    @property
    def done(self) -> bool:
        """The run has ended: its controller's clock reached the duration, or it diverged
        (``result().summary["status"]`` says which)."""
        return self._loop.done

    @property
    def time(self) -> float:
        """Physical time, s (tick count times control_step)."""
        return self._loop.k * self._loop.dt

    @property
    def controller_time(self) -> float:
        """The controller's clock, s (equal to ``time`` unless time-governed)."""
        return float(self._loop.s[0])

    @property
    def state(self) -> np.ndarray:
        """(m, 3) true poses (x, y in scenario units, unwrapped heading) or (m, n) chained
        states."""
        return self.plant.true_state()[0].copy()

    @property
    def chained(self) -> np.ndarray:
        """(m, n) chained states of the true state, through (58)/(62) for robots."""
        return self.agents.to_chained(self.plant.true_state())[0]

    @property
    def messages(self) -> np.ndarray | None:
        """(m, n_message): the relative information r_j = sum_l b_jl (y_j - y_l) the comms
        delivered at the last tick (delayed, lost, switched), or None before the first."""
        last = self._loop.last
        return None if last is None else last[0][0].copy()

    @property
    def inbox(self) -> dict[str, np.ndarray] | None:
        """Per link (sender -> receiver) what it held after the last tick's exchange:
        ``src``, ``dst`` (L,) node indices (virtual agent 0 first when present, then the
        agents), ``weight`` (L,) in the active graph (0: not in it), ``sender`` (L,
        n_message) the sender's message, ``own`` (L, n_message) the receiver's at the same
        stamp, ``age`` (L,) in ticks; None before the first tick
        (coopsim.sim.comms.Network.inbox)."""
        if self._loop.last is None:
            return None
        box = self._loop.network.inbox(self._loop.k - 1)
        return {k: (v if k in ("src", "dst") else v[0]) for k, v in box.items()}

    def held_messages(self) -> tuple[np.ndarray, int] | None:
        """``inbox`` without a copy per link, where every link holds messages of one tick
        (``coopsim.sim.comms.Network.held``: the paper's channel, one delay on every link,
        no jitter, no loss) over a fixed graph without faults: (messages (n_nodes,
        n_message), a view of the comms history: read it, do not write it, before the
        next tick; their age in ticks), or None on any other channel and before the first
        tick (read ``inbox`` there)."""
        loop = self._loop
        if not self._held_ok or loop.last is None:
            return None
        return loop.network.held(loop.k - 1)

    def measure(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(y (m, d), q (m, n)): the measurement the next tick acts on and its chained
        state, taken now (``Loop.measure``: the tick reuses them, so reading them between
        ticks adds no work; coopsim.envs observes through it). Views of the loop's arrays:
        read them, do not write them, before the next tick. None once the run is over, and
        on a continuous-hold run (it measures inside its integration step)."""
        if self._outcome is not None or not self._measures:
            return None
        y, q = self._loop.measure()
        return y[0], q[0]

    def initial_inbox(self) -> dict[str, np.ndarray]:
        """What each link holds before the first tick, by the comms layer's convention that
        the history is constant before t = 0 (coopsim.sim.comms): the keys of ``inbox``,
        with ``sender`` and ``own`` the t = 0 messages of the true state, ``weight`` the
        graph of tick 0 and ``age`` 0. Read-only: it calls the controller's ``message``
        and ``virtual_message`` (the built-in laws keep no state) and advances nothing."""
        loop = self._loop
        y = self.plant.true_state()
        msg = loop.controller.message(loop.s, self.agents.to_chained(y))
        if loop.virtual is not None:
            msg = np.concatenate([loop.controller.virtual_message(loop.s)[:, None], msg], axis=1)
        links = loop.network.links
        w, _ = links.at(0, y)
        src, dst = links.src, links.dst
        return {
            "src": src,
            "dst": dst,
            "weight": w[0].copy(),
            "sender": msg[0, src],
            "own": msg[0, dst],
            "age": np.zeros(src.size, dtype=np.int64),
        }

    def law_command(self, state: np.ndarray | None = None) -> np.ndarray:
        """(m, 2) the command the scenario's controller gives now, without advancing anything
        (no exchange, no random draw, no clock step): its ``control`` at the controller's
        clock on the chained form of ``state`` (m, d) (measured poses or chained states;
        default the true state) with the relative information the comms delivered at the
        last tick (``messages``; before the first tick, that of ``initial_inbox``). No
        governor and no safety filter. It is the law with one more control step of message
        latency than ``step()``'s (which exchanges at the tick itself): on a fixed graph
        with one delay N, no jitter and no loss, stepping with it runs the scenario with
        ``comms.delay`` + ``control_step``."""
        loop = self._loop
        truth = self.plant.true_state()
        y = truth if state is None else np.asarray(state, dtype=float)[None]
        if y.shape != truth.shape:
            raise ConfigError("state", f"has shape {y.shape[1:]}; expected {truth.shape[1:]}")
        q = self.agents.to_chained(y)
        if loop.last is not None:
            r = loop.last[0]
        else:
            box = self.initial_inbox()
            r = np.zeros((1, self.built.m, box["sender"].shape[1]))
            diff = box["weight"][:, None] * (box["own"] - box["sender"])
            np.add.at(r[0], box["dst"] - (self.built.n_nodes - self.built.m), diff)
        u = loop.controller.control(loop.s, q, r)
        return self.agents.to_command(u, q)[0]

    @property
    def last_command(self) -> np.ndarray | None:
        """(m, 2) the command the plant held over the last tick, after the governor and the
        safety filter (the record's ``cmd``); None before the first tick."""
        k = self._loop.k
        return None if k == 0 else self._loop.record.cmd[k - 1, 0].copy()

    def trajectory(self) -> dict[str, np.ndarray]:
        """The record so far without closing it (``result()`` closes it and computes the
        summary): ``t``, ``s`` (k+1,), ``state`` (k+1, m, d) (its last row the current true
        state), ``graph`` (k,), ``cmd`` (k, m, 2); a finished run's arrays as recorded."""
        if self._outcome is not None:
            return self._outcome.arrays()
        loop, rec = self._loop, self._loop.record
        k = loop.k
        return {
            "t": np.arange(k + 1) * loop.dt,
            "s": np.append(rec.s[:k, 0], loop.s[0]),
            "state": np.concatenate([rec.state[:k, 0], self.plant.true_state()]),
            "graph": rec.graph[:k, 0].copy(),
            "cmd": rec.cmd[:k, 0].copy(),
        }

    @property
    def outcome(self) -> Outcome | None:
        """The loop's outcome once the run has ended (``status`` completed or diverged,
        ``t_end``, ``cause``, ``robot``), else None; cheaper than ``result()``."""
        return self._outcome

    @property
    def model(self):
        """MuJoCo's MjModel (dynamic mode; None in kinematic mode)."""
        return getattr(self.plant, "model", None)

    @property
    def data(self):
        """MuJoCo's MjData (dynamic mode; None in kinematic mode)."""
        return getattr(self.plant, "data", None)

    # -- results ------------------------------------------------------------------------

    def result(self) -> Result:
        """The numbers so far (a run stepped by hand and not yet done reads as
        interrupted at ``time``)."""
        out = self._outcome
        if out is None:  # stepped by hand, not done: close the record where it stands
            loop = self._loop
            k, rec = loop.k, loop.record
            rec.reserve(k)
            truth = loop.plant.true_state()
            rec.log_state(k, np.ones(1, dtype=bool), truth, loop.agents.to_chained(truth), loop.s)
            rec.end[0] = k
            out = loop.outcomes()[0]
            out.status, out.cause = "interrupted", "stopped before the end (Simulation.step)"
        arrays = out.arrays()
        c = self.theory.get("c_predicted")
        named = metric_series(self.built, arrays, None if c is None else np.array(c))
        out.plant = self.plant.describe()
        summary = summarize(
            self.built,
            out,
            theory=self.theory,
            mode=self.mode,
            wall=self._wall,
            arrays=arrays,
            named=named,
        )
        if self._user is not None:
            summary["controller"] = self.theory["controller"]
        return Result(self.built, out, self.theory, summary, arrays, named, self._wall)

    def save(self, out_dir, *, video: bool = False, plots: bool | None = None, **view) -> Path:
        """Write the standard outputs into ``out_dir`` (as ``coopsim run --out``); with
        ``video`` also video.mp4 (``view``: coopsim.render.render_video's options)."""
        res = self.result()
        out = Path(out_dir)
        with_plots = self.scenario.output.plots if plots is None else plots
        write_outputs(
            out,
            self.built,
            summary=res.summary,
            arrays=res.arrays,
            named=res.series,
            with_plots=with_plots,
        )
        if video:
            from coopsim.render import render_video

            render_video(out, **view)
        return out
