"""B variants of one scenario as one batch: what they must share, and the loop's parts
with a leading batch axis (a single run is a batch of one, through the same code).

Within a batch the runs may differ in anything a sweep varies that stays an array: gains
(gamma, beta, mu, alpha), delays, jitter, loss and seeds, initial poses and formation,
graph weights and switching schedules, the reference's parameters, durations, governor
margins, robot limits seen by the governor and the filter, time scales. They must share
what fixes the arrays' shapes and the code path (:func:`group_key`): the mode, the agent
model, m and n, the problem, the control step and hold, the virtual agent's presence, the
graph's links (structure), whether the governor and the safety filter are on, and the
reference table's length. :func:`groups` splits a list of runs by that key. Faults
(``faults:``, docs/FAULTS.md) may differ between the runs of a batch: each run's faults
act on its own rows only (coopsim.sim.faults).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from coopsim.build import (
    Built,
    clock_of,
    controller_of,
    governor_on,
    network_of,
    safety_of,
    safety_on,
)
from coopsim.constants import MODES
from coopsim.errors import ConfigError
from coopsim.sim import continuous
from coopsim.sim.comms import Network
from coopsim.sim.faults import FaultSchedule, schedule_of
from coopsim.sim.governor import Clock
from coopsim.sim.loop import Loop
from coopsim.sim.plants import (
    ChainedAgents,
    Plant,
    SingleRunPlant,
    UnicycleAgents,
    kinematic_chained,
    kinematic_unicycle,
)


def group_key(built: Built, mode: str) -> tuple:
    """What the runs of one batch must share (module docstring)."""
    scn = built.scenario
    src, dst = built.topology.links()
    table = built.reference_table
    return (
        mode,
        scn.agents.model,
        built.m,
        built.n,
        scn.problem,
        built.dt,
        scn.control_hold,
        built.virtual is not None,
        type(built.topology).__name__,
        src.tobytes(),
        dst.tobytes(),
        len(built.graphs),
        governor_on(scn, mode),
        safety_on(scn, mode),
        None if table is None else table.t.shape[0],
        None if built.mu is None else built.mu.shape,
    )


def groups(builts: list[Built], mode: str, *, size: int | None = None) -> list[list[int]]:
    """Indices of ``builts`` grouped into batches that share :func:`group_key`, each at
    most ``size`` runs (chunks bound memory), in the order the runs first appear."""
    if size is not None and size < 1:
        raise ConfigError("--batch", "must be an integer >= 1", value=size)
    by_key: dict[tuple, list[int]] = {}
    for i, b in enumerate(builts):
        by_key.setdefault(group_key(b, mode), []).append(i)
    out = []
    for members in by_key.values():
        step = size or len(members)
        out.extend(members[i : i + step] for i in range(0, len(members), step))
    return out


@dataclass
class Parts:
    """The loop's participants for B runs (leading axis B on every array)."""

    plant: Plant
    agents: object
    controller: object
    network: Network
    clock: Clock | None
    safety: list | None
    duration: np.ndarray  # (B,) s of controller time
    bound: np.ndarray  # (B,) output.divergence_bound
    dt: float
    hold: str = "zoh"  # control_hold: "continuous" runs coopsim.sim.continuous.ContinuousLoop
    faults: FaultSchedule | None = None  # the runs' timed faults (coopsim.sim.faults)

    def loop(self) -> Loop:
        # the continuous hold has no governor, filter or faults (refused at build)
        zoh = self.hold != "continuous"
        kind = Loop if zoh else continuous.ContinuousLoop
        extra = dict(clock=self.clock, safety=self.safety, faults=self.faults) if zoh else {}
        return kind(
            self.plant,
            self.agents,
            self.controller,
            self.network,
            duration=self.duration,
            dt=self.dt,
            bound=self.bound,
            **extra,
        )


def parts_of(
    builts: list[Built], mode: str, *, seeds: list[int] | None = None, controller=None
) -> Parts:
    """The loop's parts for the runs ``builts`` (one batch: they share :func:`group_key`).
    Each run's random streams (comms loss and jitter, pose noise) are children of its seed
    (default: its scenario's ``seed``), as in a run of its own. ``controller`` replaces the
    scenario's law (batches of one only)."""
    if mode not in MODES:
        raise ConfigError("--mode", f"must be one of {', '.join(MODES)}", value=mode)
    keys = {group_key(b, mode) for b in builts}
    if len(keys) != 1:
        raise ConfigError(
            "batch",
            "these runs cannot share one batch: they differ in the number of robots, the "
            "chained order, the problem, the control step, the graph's links or another "
            "shape-setting key",
            hint="coopsim.batch.groups splits runs into batches that can",
        )
    return grouped_parts(builts, mode, seeds=seeds, controller=controller)


def grouped_parts(
    builts: list[Built], mode: str, *, seeds: list[int] | None = None, controller=None
) -> Parts:
    """:func:`parts_of` for runs that :func:`groups` put in one batch (their key is not
    asked again: ~14 us a run)."""
    if mode not in MODES:
        raise ConfigError("--mode", f"must be one of {', '.join(MODES)}", value=mode)
    first = builts[0]
    B = len(builts)
    hold = first.scenario.control_hold
    for b in builts:  # a fault where it has no meaning: one clear error naming it
        if b.faults is not None:
            b.faults.check_mode(mode, b.scenario.agents.model, hold)
    if hold == "continuous":
        continuous.check_continuous(builts, mode)
    seeds = [b.scenario.seed for b in builts] if seeds is None else list(seeds)
    comms_rngs, plant_rngs = Streams(seeds, 0), Streams(seeds, 1)
    plant, agents = _plant(builts, mode, plant_rngs)
    if controller is not None:
        if B != 1:
            raise ConfigError("controller", "a user's controller drives batches of one run")
        ctl = controller
    else:
        ctl = controller_of(builts, continuous=hold == "continuous")
    if hold == "continuous":
        network = continuous.streams_of(builts, list(comms_rngs))
    else:
        network = network_of(builts, comms_rngs)
    plans = [b.faults for b in builts]
    faults = None if hold == "continuous" else schedule_of(plans, network.links)
    return Parts(
        plant=plant,
        agents=agents,
        controller=ctl,
        network=network,
        clock=clock_of(builts, mode),
        safety=None if safety_of(first, mode) is None else [safety_of(b, mode) for b in builts],
        duration=np.array([b.scenario.duration for b in builts]),
        bound=np.array([b.scenario.output.divergence_bound for b in builts]),
        dt=first.dt,
        hold=hold,
        faults=faults,
    )


class Streams(Sequence):
    """One random generator per run, each made when first asked for: run b's stream
    ``which`` (0: comms jitter and loss, 1: pose noise) is child ``which`` of
    SeedSequence(seeds[b]), as in a run of its own. Most runs draw nothing (no jitter,
    loss or noise), and making the two generators cost ~25 us a run."""

    def __init__(self, seeds: list[int], which: int):
        self._seeds, self._which = list(seeds), which
        self._made: dict[int, np.random.Generator] = {}

    def __len__(self) -> int:
        return len(self._seeds)

    def __getitem__(self, b: int) -> np.random.Generator:
        if not -len(self._seeds) <= b < len(self._seeds):
            raise IndexError(b)
        b %= len(self._seeds)
        rng = self._made.get(b)
        if rng is None:
            child = np.random.SeedSequence(self._seeds[b]).spawn(2)[self._which]
            rng = self._made[b] = np.random.default_rng(child)
        return rng


def _plant(builts: list[Built], mode: str, rngs) -> tuple[Plant, object]:
    first = builts[0]
    initial = np.stack([b.initial for b in builts])
    if first.scenario.agents.model == "chained":
        if mode == "dynamic":
            raise ConfigError(
                "agents.model",
                "dynamic mode needs wheeled robots (unicycle agents)",
                value="chained",
                hint="run chained-form scenarios with --mode kinematic",
            )
        return kinematic_chained(initial, first.dt), ChainedAgents()
    agents = UnicycleAgents(np.stack([b.offsets for b in builts]))
    if mode == "kinematic":
        noisy = any(b.faults is not None and b.faults.sensor_noise for b in builts)
        return kinematic_unicycle(initial, first.dt, rngs if noisy else None), agents
    if len(builts) == 1:
        from coopsim.physics.from_scenario import dynamic_plant

        return SingleRunPlant(dynamic_plant(first, rngs[0])), agents
    from coopsim.physics.batch import BatchDynamicPlant

    return BatchDynamicPlant(builts, list(rngs)), agents
