"""Who may hear whom, tick by tick: the topologies of one run, and their links as arrays
for a batch of runs.

A topology is a fixed graph, a schedule of graphs (eq. 64, periodic, switching times), or a
proximity graph recomputed from the robots' positions every tick. Each run's topology
names the links (sender, receiver) that can ever carry a message; :class:`LinkWeights`
stacks B runs' topologies over one link list (the runs of a batch must share it) and
gives, per tick, every link's weight b_jl in every run (0 when the link is not in the
active graph), which is all the comms layer needs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from coopsim.errors import ConfigError
from coopsim.model.graphs import Digraph


@dataclass(frozen=True)
class EdgeSet:
    """Edge arrays of one graph in node indices of the network (virtual agent = 0)."""

    src: np.ndarray
    dst: np.ndarray
    w: np.ndarray
    laplacian: np.ndarray

    @classmethod
    def of(cls, graph: Digraph) -> EdgeSet:
        src, dst, w = graph.edge_arrays()
        return cls(src, dst, w, graph.laplacian())


class Topology(Protocol):
    """Who may hear whom at each tick; implemented by the three classes below."""

    graphs: list[Digraph]  # the graphs it switches among (empty for a proximity graph)

    def links(self) -> tuple[np.ndarray, np.ndarray]:
        """(senders, receivers): every pair that can ever carry a message."""
        ...

    def at(self, k: int, positions: np.ndarray | None) -> tuple[int, EdgeSet]:
        """The graph active at tick k: its index (-1 for a proximity graph) and edges."""
        ...


def _union_links(edge_sets) -> tuple[np.ndarray, np.ndarray]:
    """The (sender, receiver) pairs of any of the edge sets, sorted by sender, then receiver."""
    src = np.concatenate([np.asarray(e.src, dtype=np.int64) for e in edge_sets])
    dst = np.concatenate([np.asarray(e.dst, dtype=np.int64) for e in edge_sets])
    n = int(max(src.max(initial=-1), dst.max(initial=-1))) + 1
    src, dst = np.divmod(np.unique(src * n + dst), max(n, 1))  # one key per pair
    src.setflags(write=False)  # kept by the topology and shared: read-only
    dst.setflags(write=False)
    return src, dst


class FixedTopology:
    """One graph for the whole run."""

    def __init__(self, graph: Digraph):
        self.graphs = [graph]
        self.edge_sets = [EdgeSet.of(graph)]
        self._links = None

    def links(self) -> tuple[np.ndarray, np.ndarray]:
        """Every (sender, receiver) pair that can ever carry a message (computed once: a
        batch asks for each run's links to group the runs and to build their network)."""
        if self._links is None:
            self._links = _union_links(self.edge_sets)
        return self._links

    def at(self, k: int, positions: np.ndarray | None) -> tuple[int, EdgeSet]:
        return 0, self.edge_sets[0]


class SwitchingTopology:
    """A piecewise-constant schedule over graphs, evaluated on the tick grid.

    ``index_of_tick`` maps a tick to the active graph. The rules are built by
    :func:`paper64_rule`, :func:`periodic_rule` and :func:`times_rule`, which check that
    every switching instant lies on the tick grid (so switching is exact, not smeared).
    """

    def __init__(self, graphs: list[Digraph], index_of_tick):
        self.graphs = list(graphs)
        self.edge_sets = [EdgeSet.of(g) for g in graphs]
        self.schedule = index_of_tick
        self._links = None

    def links(self) -> tuple[np.ndarray, np.ndarray]:
        if self._links is None:
            self._links = _union_links(self.edge_sets)
        return self._links

    def at(self, k: int, positions: np.ndarray | None) -> tuple[int, EdgeSet]:
        i = self.schedule(k)
        return i, self.edge_sets[i]


def steps_of(seconds: float, dt: float, field: str) -> int:
    """``seconds`` as a whole number of control steps ``dt``, or a ConfigError."""
    n = round(seconds / dt)
    if abs(n * dt - seconds) > 1e-9 * max(1.0, abs(seconds)):
        lo, hi = np.floor(seconds / dt) * dt, np.ceil(seconds / dt) * dt
        raise ConfigError(
            field,
            f"{seconds} s is not a whole number of control steps ({dt} s)",
            hint=f"use {lo:.10g} or {hi:.10g}, or a control_step that divides {seconds}",
        )
    return int(n)


@dataclass(frozen=True)
class Schedule:
    """Which graph is active at tick k: ``(k // dwell) % n`` with an optional phase
    (eq. 64 and periodic dwell), or by switching ticks (graph i from ``ticks[i-1]``).
    Callable on one tick; :meth:`many` evaluates B runs' schedules at once."""

    dwell: int = 0  # ticks per graph (periodic kinds)
    n: int = 1  # graphs in the cycle
    ticks: tuple[int, ...] | None = None  # switching ticks (kind "times")

    def __call__(self, k: int) -> int:
        if self.ticks is not None:
            return int(np.searchsorted(np.array(self.ticks, dtype=np.int64), k, side="right"))
        return (k // self.dwell) % self.n

    @staticmethod
    def many(schedules: list[Schedule], k: int) -> np.ndarray:
        """(B,) active graph indices of B schedules at tick k."""
        first = schedules[0]
        if all(s == first for s in schedules):
            return np.full(len(schedules), first(k), dtype=np.int64)
        return np.array([s(k) for s in schedules], dtype=np.int64)


def paper64_rule(dt: float) -> Schedule:
    """Eq. (64): G1 if t - round(t) >= 0 else G2, round = nearest integer.

    So G1 is active on [k, k + 1/2) and G2 on [k + 1/2, k + 1). At the tie t = k + 1/2
    the printed rule is ambiguous (round half up gives G2, round half to even
    alternates); we take round half up, which makes the schedule periodic.
    """
    half = steps_of(0.5, dt, "control_step (eq. 64 switches every 0.5 s)")
    return Schedule(dwell=half, n=2)


def periodic_rule(period: float, n_graphs: int, dt: float) -> Schedule:
    """Each graph in turn for ``period`` seconds."""
    return Schedule(dwell=steps_of(period, dt, "switching.period"), n=n_graphs)


def times_rule(times: list[float], dt: float) -> Schedule:
    """Graph i is active from ``times[i-1]`` (graph 0 from t = 0)."""
    ticks = tuple(steps_of(t, dt, f"switching.times[{i}]") for i, t in enumerate(times))
    return Schedule(ticks=ticks, n=len(ticks) + 1)


class ProximityTopology:
    """Edges both ways between robots closer than ``radius``; virtual edges appended.

    Recomputed every tick from the measured positions (scenario units). The graph is
    symmetric with equal weights, hence balanced (Assumption 3 holds at every instant;
    a spanning tree does not have to, and the run records when it is lost).
    """

    def __init__(self, m: int, radius: float, weight: float, virtual: Digraph | None):
        self.m = m
        self.radius = radius
        self.weight = weight
        self.offset = 1 if virtual is not None else 0
        self.n_nodes = m + self.offset
        if virtual is not None:
            src, dst, w = virtual.edge_arrays()
            keep = src == 0
            self._vsrc, self._vdst, self.virtual_weights = src[keep], dst[keep], w[keep]
        else:
            self._vsrc = self._vdst = np.zeros(0, dtype=np.int64)
            self.virtual_weights = np.zeros(0)
        self.graphs: list[Digraph] = []
        self._i, self._j = self.pairs = np.triu_indices(m, 1)
        self._r2 = radius * radius
        self._last_key: bytes | None = None
        self._last: EdgeSet | None = None

    def links(self) -> tuple[np.ndarray, np.ndarray]:
        """Every ordered pair of agents, plus the virtual agent's edges."""
        a, b = self._i + self.offset, self._j + self.offset
        return np.concatenate([a, b, self._vsrc]), np.concatenate([b, a, self._vdst])

    def at(self, k: int, positions: np.ndarray | None) -> tuple[int, EdgeSet]:
        p = positions
        dx = p[self._i, 0] - p[self._j, 0]
        dy = p[self._i, 1] - p[self._j, 1]
        near = dx * dx + dy * dy < self._r2
        key = np.packbits(near).tobytes()
        if key != self._last_key:
            a, b = self._i[near] + self.offset, self._j[near] + self.offset
            src = np.concatenate([a, b, self._vsrc])
            dst = np.concatenate([b, a, self._vdst])
            w = np.concatenate([np.full(2 * a.size, self.weight), self.virtual_weights])
            lap = np.zeros((self.n_nodes, self.n_nodes))
            np.add.at(lap, (dst, src), -w)
            lap[np.diag_indices(self.n_nodes)] -= lap.sum(axis=1)
            self._last_key, self._last = key, EdgeSet(src, dst, w, lap)
        return -1, self._last


# --- a batch of runs' topologies over one link list -----------------------------------


class LinkWeights:
    """B runs' topologies (the same kind and the same links: a batch varies weights,
    schedules and ranges, not who can talk to whom) as link-weight arrays.

    ``src``, ``dst`` (L,): the links, node indices of the network; ``at(k, positions)``
    gives W (B, L), the weight b_jl of each link in each run's graph active at tick k
    (0 where the link is not in it), and the active graph index per run (-1: proximity).
    """

    def __init__(self, topologies: list[Topology], n_nodes: int):
        first = topologies[0]
        self.B = len(topologies)
        self.src, self.dst = (np.asarray(a, dtype=np.int64) for a in first.links())
        kind = type(first)
        for i, t in enumerate(topologies[1:], 1):
            src, dst = t.links()
            if type(t) is not kind or not (
                np.array_equal(src, self.src) and np.array_equal(dst, self.dst)
            ):
                raise ConfigError(
                    "batch",
                    f"run {i} of the batch has other links than run 0 ({type(t).__name__} "
                    f"with {len(src)} links against {kind.__name__} with {len(self.src)})",
                    hint="runs with different graphs run in separate batches "
                    "(coopsim.sim.batch groups them)",
                )
        self.n_nodes = n_nodes
        lut = np.full(n_nodes * n_nodes, -1, dtype=np.int64)
        lut[self.dst * n_nodes + self.src] = np.arange(self.src.size)
        self.lut = lut  # receiver * n_nodes + sender -> link index
        self.proximity = kind is ProximityTopology
        if self.proximity:
            self._setup_proximity(topologies)
            return
        n_graphs = len(first.graphs)
        self.weights = np.zeros((self.B, n_graphs, self.src.size))  # (B, G, L)
        for b, t in enumerate(topologies):
            for g, es in enumerate(t.edge_sets):
                self.weights[b, g, lut[es.dst * n_nodes + es.src]] = es.w
        self._schedules = [t.schedule for t in topologies] if kind is SwitchingTopology else None
        self._zero = np.zeros(self.B, dtype=np.int64)
        self._rows = np.arange(self.B)

    def _setup_proximity(self, topologies: list[ProximityTopology]) -> None:
        self._i, self._j = topologies[0].pairs
        self._r2 = np.array([t.radius * t.radius for t in topologies])[:, None]  # (B, 1)
        self._pair_w = np.array([t.weight for t in topologies])[:, None]
        self._virtual_w = np.stack([t.virtual_weights for t in topologies])  # (B, V)
        self._graph = np.full(self.B, -1, dtype=np.int64)

    def at(self, k: int, positions: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """(W (B, L), graph index (B,)) at tick k; ``positions`` (B, m, >= 2) for a
        proximity graph (scenario units)."""
        if self.proximity:
            p = positions
            dx = p[:, self._i, 0] - p[:, self._j, 0]
            dy = p[:, self._i, 1] - p[:, self._j, 1]
            near = (dx * dx + dy * dy < self._r2) * self._pair_w  # (B, P)
            return np.concatenate([near, near, self._virtual_w], axis=1), self._graph
        if self._schedules is None:
            return self.weights[:, 0], self._zero
        g = Schedule.many(self._schedules, k)
        return self.weights[self._rows, g], g
