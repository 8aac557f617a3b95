"""Timed faults at run time: one run's faults compiled to tick intervals, and the state of
B runs' faults between two fault ticks, as the arrays the loop, the comms layer and the
plants apply (docs/FAULTS.md).

A fault is active on the ticks ``start <= k < end`` (``end`` None: to the end of the run);
the ticks are physical time (t = k dt, the comms layer's ticks). :class:`FaultPlan` holds
one run's faults, compiled once by :func:`coopsim.faults.plan_of` (which checks them
against the scenario); :class:`FaultSchedule` holds a batch's plans and, at each tick
where some run's faults change, gives a :class:`FaultState` (B, ...) arrays, computed
then and held until the next change, so the loop pays one integer comparison per tick
and no Python per robot. Runs without faults have the defaults in every array; a batch
without any fault has no schedule at all.

Numbering: robots 0..m-1 and network nodes 0..n_nodes-1 (the virtual agent is node 0
when present), as everywhere in code; the labels say robots 1..m, as in files.

Pure numpy, no mujoco.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from coopsim.errors import ConfigError

NEVER = np.iinfo(np.int64).max  # the tick of a change that never comes

PHYSICS_KINDS = ("wheel_stuck", "wheel_zero_torque", "torque_limit", "friction")
SENSOR_KINDS = ("pose_noise", "heading_noise", "pose_bias", "heading_bias")
MASK_KINDS = ("leave", "link_down")  # multiplicative masks on the link weights
CHANNEL_KINDS = ("delay_spike", "loss_burst")  # through the comms layer's link path
STOPPING_KINDS = ("stop", "wheel_stuck", "wheel_zero_torque", "leave")  # not working
WHEEL_NAMES = ("left", "right")
WHEEL_OK, WHEEL_STUCK, WHEEL_FREE = 0, 1, 2  # FaultState.wheel codes

# A short word per kind for the robots' labels in videos.
TAGS = {
    "stop": "stopped",
    "leave": "offline",
    "wheel_stuck": "wheel stuck",
    "wheel_zero_torque": "wheel off",
    "torque_limit": "torque",
    "friction": "slip",
    "pose_noise": "sensor",
    "heading_noise": "sensor",
    "pose_bias": "sensor",
    "heading_bias": "sensor",
}


@dataclass(frozen=True)
class FaultEvent:
    """One fault of a run, compiled: ``index`` its place in the scenario's ``faults``
    list, active on ticks [start, end) (end None: to the end); ``robots`` 0-based,
    ``links`` (sender, receiver) network node indices; ``wheel`` 0 left, 1 right, None
    both; ``value`` as given (``steps``: a delay spike's extra delay in ticks)."""

    index: int
    kind: str
    at: float  # s, as given
    start: int
    end: int | None = None
    robots: tuple[int, ...] = ()
    links: tuple[tuple[int, int], ...] = ()
    wheel: int | None = None
    value: float | tuple[float, ...] | None = None
    steps: int = 0
    offset: int = 0  # 1 when node 0 is the virtual agent: node = file number - 1 + offset

    def active(self, k: int) -> bool:
        """Whether the fault holds at tick k (instants: rejoin, link_up never hold)."""
        if self.kind in ("rejoin", "link_up"):
            return False
        return self.start <= k and (self.end is None or k < self.end)

    def link_text(self) -> str:
        """The links in file numbering: ``1->2, 0->3``."""
        off = 1 - self.offset
        return ", ".join(f"{a + off}->{b + off}" for a, b in self.links)

    def where(self) -> str:
        """Whom the fault hits, in words: ``robot 2``, ``robots 2, 3``, ``link 1->2``."""
        if self.robots:
            names = ", ".join(str(r + 1) for r in self.robots)
            return f"robot{'s' if len(self.robots) > 1 else ''} {names}"
        if self.links:
            return f"link{'s' if len(self.links) > 1 else ''} {self.link_text()}"
        return "all links"

    def _channel_where(self) -> str:
        return f"links of {self.where()}" if self.robots else self.where()

    def label(self) -> str:
        """What happens, in a few words: ``robot 2 leaves the network``."""
        who, k, v = self.where(), self.kind, self.value
        wheel = "" if self.wheel is None else f" {WHEEL_NAMES[self.wheel]}"
        if k in ("delay_spike", "loss_burst"):
            amount = f"delay +{v:g} s" if k == "delay_spike" else f"loss {v:.0%}"
            return f"{amount} on {self._channel_where()}"
        if k in ("pose_bias", "heading_bias", "pose_noise", "heading_noise"):
            shown = list(v) if isinstance(v, tuple) else f"{v:g}"
            what = k.replace("_", " ").replace("noise", "noise std")
            return f"{who} {what} {shown}" + (" rad" if k.startswith("heading") else "")
        return {
            "stop": f"{who} stops",
            "wheel_stuck": f"{who}{wheel} wheel stuck",
            "wheel_zero_torque": f"{who}{wheel} wheel at zero torque",
            "torque_limit": f"{who}{wheel} torque limit {v} N m",
            "friction": f"{who} friction {v}",
            "leave": f"{who} leaves the network",
            "rejoin": f"{who} rejoins the network",
            "link_down": f"{who} down",
            "link_up": f"{who} up",
        }[k]

    def summary(self, dt: float) -> dict:
        """The event as plain data for summary.json (file numbering, s and ticks)."""
        off = 1 - self.offset
        out = {
            "index": self.index,
            "kind": self.kind,
            "at": self.at,
            "until": None if self.end is None else self.end * dt,
            "start_tick": self.start,
            "end_tick": self.end,
            "label": self.label(),
        }
        if self.robots:
            out["robots"] = [r + 1 for r in self.robots]
        if self.links:
            out["links"] = [[a + off, b + off] for a, b in self.links]
        if self.wheel is not None:
            out["wheel"] = WHEEL_NAMES[self.wheel]
        if self.value is not None:
            out["value"] = list(self.value) if isinstance(self.value, tuple) else self.value
        return out


@dataclass(frozen=True)
class FaultPlan:
    """One run's faults (:class:`FaultEvent`, in the order of the scenario's list, a
    leave or link_down without ``until`` split per robot or link so that a rejoin or
    link_up can end it), over m robots and n_nodes network nodes, ticks of dt s."""

    events: tuple[FaultEvent, ...]
    m: int
    n_nodes: int
    dt: float

    @property
    def offset(self) -> int:
        return self.n_nodes - self.m

    def kinds(self) -> set[str]:
        return {e.kind for e in self.events}

    @property
    def masks(self) -> bool:
        """A robot leaves or a link goes down: masks on the link weights."""
        return bool(self.kinds() & set(MASK_KINDS))

    @property
    def channel(self) -> bool:
        """A delay spike or a loss burst: the run takes the comms layer's link path."""
        return bool(self.kinds() & set(CHANNEL_KINDS))

    @property
    def sensor(self) -> bool:
        return bool(self.kinds() & set(SENSOR_KINDS))

    @property
    def sensor_noise(self) -> bool:
        return bool(self.kinds() & {"pose_noise", "heading_noise"})

    @property
    def physics(self) -> bool:
        """A wheel, torque or friction fault: the MuJoCo model changes."""
        return bool(self.kinds() & set(PHYSICS_KINDS))

    @property
    def max_extra_delay(self) -> int:
        """Ticks: the most extra delay of overlapping delay spikes (their sum, bounded)."""
        return sum(e.steps for e in self.events if e.kind == "delay_spike")

    def change_ticks(self) -> set[int]:
        """Every tick at which some fault starts or ends."""
        out = {e.start for e in self.events}
        out |= {e.end for e in self.events if e.end is not None}
        return out

    def active(self, k: int) -> list[FaultEvent]:
        return [e for e in self.events if e.active(k)]

    def intervals(self, steps: int) -> list[tuple[int, int]]:
        """[k0, k1) tick intervals between consecutive fault ticks over 0..steps."""
        cuts = sorted({0, steps} | {k for k in self.change_ticks() if 0 < k < steps})
        return list(itertools.pairwise(cuts))

    def node_up(self, k: int) -> np.ndarray:
        """(n_nodes,) bool: the nodes in the network at tick k."""
        up = np.ones(self.n_nodes, dtype=bool)
        for e in self.active(k):
            if e.kind == "leave":
                up[np.array(e.robots, dtype=np.int64) + self.offset] = False
        return up

    def links_down(self, k: int) -> set[tuple[int, int]]:
        """The (sender, receiver) node pairs down at tick k (not counting robots that
        left the network)."""
        return {tuple(p) for e in self.active(k) if e.kind == "link_down" for p in e.links}

    def check_mode(self, mode: str, agents: str, hold: str) -> None:
        """A ConfigError naming the fault's kind where it has no meaning in ``mode``
        (kinematic | dynamic) for ``agents`` (unicycle | chained) under ``hold``."""
        if hold != "zoh" and self.events:
            raise ConfigError(
                f"faults[{self.events[0].index}]",
                f"faults run with control_hold: zoh (the sampled loop); got {hold}",
                hint="remove control_hold: continuous, or the faults",
            )
        for e in self.events:
            where = f"faults[{e.index}].kind"
            if e.kind in PHYSICS_KINDS and mode != "dynamic":
                raise ConfigError(
                    where,
                    f"{e.kind} changes the robot's physics (a MuJoCo model parameter): it has "
                    f"a meaning in dynamic mode only, and this run is {mode}",
                    value=e.kind,
                    hint="run with --mode dynamic, or use kind: stop (both modes)",
                )
            if e.kind in SENSOR_KINDS and agents != "unicycle":
                raise ConfigError(
                    where,
                    f"{e.kind} biases or blurs a measured pose; chained-form agents have no "
                    "pose or heading to measure",
                    value=e.kind,
                    hint="sensor faults are for robots (agents.model: unicycle)",
                )

    def summary(self) -> list[dict]:
        return [e.summary(self.dt) for e in self.events]


@dataclass(frozen=True)
class FaultState:
    """B runs' faults on the ticks from ``tick`` to the next fault tick. None in a field:
    no run has such a fault there (the defaults: every link up, no extra delay, ...).

    working      (B, m) bool: not stopped, in the network, both wheels sound
    stopped      (B, m) bool: the command is zero (motor failure)
    link_up      (B, L) float 0/1: multiplies the link weights (robots that left, links down)
    extra_delay  (B, L) int ticks added to the delay of a message sent now
    loss         (B, L) probability that a message sent now is lost (a loss burst)
    bias         (B, m, 3) added to the measured pose (x, y scenario units, theta rad)
    noise        (B, m, 3) std of Gaussian noise added to the measured pose
    wheel        (B, m, 2) int8: WHEEL_OK, WHEEL_STUCK, WHEEL_FREE (zero torque)
    torque       (B, m, 2) wheel torque limit, N m (NaN: the model's)
    friction     (B, m) tyre sliding friction (NaN: the model's)
    """

    tick: int
    working: np.ndarray
    stopped: np.ndarray | None = None
    link_up: np.ndarray | None = None
    extra_delay: np.ndarray | None = None
    loss: np.ndarray | None = None
    bias: np.ndarray | None = None
    noise: np.ndarray | None = None
    wheel: np.ndarray | None = None
    torque: np.ndarray | None = None
    friction: np.ndarray | None = None

    @property
    def has_sensor(self) -> bool:
        return self.bias is not None or self.noise is not None

    @property
    def has_physics(self) -> bool:
        return self.wheel is not None or self.torque is not None or self.friction is not None

    def robot_faults(self, b: int) -> dict:
        """Run b's sensor and physics faults as (m, ...) arrays or None, the keywords of
        :meth:`coopsim.physics.plant.DynamicPlant.set_faults`."""
        return {
            name: None if getattr(self, name) is None else getattr(self, name)[b]
            for name in ("bias", "noise", "wheel", "torque", "friction")
        }


class FaultSchedule:
    """The faults of a batch's B runs (one :class:`FaultPlan` or None per run) over the
    comms layer's links ``src``, ``dst`` (L,) (node indices).

    ``next_tick`` is the first tick at which some run's faults change; the loop calls
    :meth:`advance` there and hands the new :class:`FaultState` to the comms layer and
    the plant. ``working`` is the (B, m) mask of the ticks since then.
    """

    def __init__(self, plans: list[FaultPlan | None], *, m: int, n_nodes: int, src, dst):
        self.plans = list(plans)
        self.B, self.m, self.n_nodes = len(plans), m, n_nodes
        self.offset = n_nodes - m
        self.src = np.asarray(src, dtype=np.int64)
        self.dst = np.asarray(dst, dtype=np.int64)
        lut = np.full(n_nodes * n_nodes, -1, dtype=np.int64)
        lut[self.dst * n_nodes + self.src] = np.arange(self.src.size)
        self._lut = lut
        ticks: set[int] = set()
        for p in self.plans:
            if p is not None:
                ticks |= p.change_ticks()
        self._ticks = sorted(ticks)
        self._i = 0
        self.next_tick = self._ticks[0] if self._ticks else NEVER
        self.working = np.ones((self.B, m), dtype=bool)
        self.state: FaultState | None = None

    def advance(self, k: int) -> FaultState:
        """The faults from tick k on (until ``next_tick``, which moves past k)."""
        while self._i < len(self._ticks) and self._ticks[self._i] <= k:
            self._i += 1
        self.next_tick = self._ticks[self._i] if self._i < len(self._ticks) else NEVER
        self.state = self.state_at(k)
        self.working = self.state.working
        return self.state

    def link_index(self, links) -> np.ndarray:
        """Link indices of (sender, receiver) node pairs (each one of the links)."""
        pairs = np.asarray(links, dtype=np.int64).reshape(-1, 2)
        idx = self._lut[pairs[:, 1] * self.n_nodes + pairs[:, 0]]
        if (idx < 0).any():  # coopsim.faults.plan_of checks the links against the graph
            raise ConfigError("faults", f"links {pairs[idx < 0].tolist()} are not links")
        return idx

    def _channel_links(self, e: FaultEvent) -> np.ndarray:
        """The links a delay spike or loss burst hits: its links, the links to and from
        its robots, or every link."""
        if e.links:
            return self.link_index(e.links)
        if e.robots:
            nodes = np.array(e.robots, dtype=np.int64) + self.offset
            return np.flatnonzero(np.isin(self.src, nodes) | np.isin(self.dst, nodes))
        return np.arange(self.src.size)

    def state_at(self, k: int) -> FaultState:
        """Every run's faults at tick k, as arrays (Python runs over the faults here, once
        per fault tick; never per tick)."""
        B, m, L = self.B, self.m, self.src.size
        stopped = np.zeros((B, m), dtype=bool)
        node_up = np.ones((B, self.n_nodes), dtype=bool)
        link_up = np.ones((B, L))
        extra = np.zeros((B, L), dtype=np.int64)
        keep = np.ones((B, L))
        bias = np.zeros((B, m, 3))
        var = np.zeros((B, m, 3))
        wheel = np.zeros((B, m, 2), dtype=np.int8)
        torque = np.full((B, m, 2), np.nan)
        friction = np.full((B, m), np.nan)
        used: set[str] = set()
        for b, plan in enumerate(self.plans):
            for e in () if plan is None else plan.active(k):
                used.add(e.kind)
                r = np.array(e.robots, dtype=np.int64)
                wheels = [0, 1] if e.wheel is None else [e.wheel]
                kind, v = e.kind, e.value
                if kind == "stop":
                    stopped[b, r] = True
                elif kind == "wheel_stuck":
                    wheel[b, r, e.wheel] = WHEEL_STUCK  # a jammed wheel: stuck wins
                elif kind == "wheel_zero_torque":
                    w = wheel[b, r, e.wheel]
                    wheel[b, r, e.wheel] = np.where(w == WHEEL_OK, WHEEL_FREE, w)
                elif kind == "torque_limit":
                    sel = np.ix_(r, wheels)
                    torque[b][sel] = np.fmin(torque[b][sel], v)  # the lower limit holds
                elif kind == "friction":
                    friction[b, r] = np.fmin(friction[b, r], v)
                elif kind == "leave":
                    node_up[b, r + self.offset] = False
                elif kind == "link_down":
                    link_up[b, self.link_index(e.links)] = 0.0
                elif kind == "delay_spike":
                    extra[b, self._channel_links(e)] += e.steps  # overlapping spikes add
                elif kind == "loss_burst":
                    keep[b, self._channel_links(e)] *= 1.0 - v  # independent losses
                elif kind == "pose_noise":
                    var[b, r, :2] += v * v
                elif kind == "heading_noise":
                    var[b, r, 2] += v * v
                elif kind == "pose_bias":
                    bias[b, r, :2] += v
                elif kind == "heading_bias":
                    bias[b, r, 2] += v
        link_up *= node_up[:, self.src] & node_up[:, self.dst]
        working = ~stopped & node_up[:, self.offset :] & (wheel == WHEEL_OK).all(axis=2)
        return FaultState(
            tick=k,
            working=working,
            stopped=stopped if stopped.any() else None,
            link_up=link_up if (link_up < 1).any() else None,
            extra_delay=extra if extra.any() else None,
            loss=1.0 - keep if (keep < 1).any() else None,
            bias=bias if bias.any() else None,
            noise=np.sqrt(var) if var.any() else None,
            wheel=wheel if "wheel_stuck" in used or "wheel_zero_torque" in used else None,
            torque=torque if "torque_limit" in used else None,
            friction=friction if "friction" in used else None,
        )


def schedule_of(plans: list[FaultPlan | None], links) -> FaultSchedule | None:
    """The batch's schedule over the comms layer's links (coopsim.sim.topology.LinkWeights),
    or None when no run has a fault."""
    if all(p is None for p in plans):
        return None
    first = next(p for p in plans if p is not None)
    return FaultSchedule(plans, m=first.m, n_nodes=first.n_nodes, src=links.src, dst=links.dst)
