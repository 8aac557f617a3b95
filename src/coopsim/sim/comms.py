"""The communication layer: who hears whom, when, and how late.

Messages are sent at control ticks k (t = k dt). Each node (the virtual agent 0 when
present, then the agents) broadcasts a vector y (the controller decides what: (q1, x2)
for Problem 1, (z1, z2) for Problem 2). For each ordered pair (sender l, receiver j)
the receiver holds the newest message it has received; its *stamp* s_jl is the tick
the message was sent. What the controller gets is the relative information

    r_j = sum_l b_jl(t) (y_j(s_jl) - y_l(s_jl))            (eqs. 29-30, 54-55)

with the receiver's own value taken at the same stamp, so only relative information
is delayed, as in the paper. Before the first delayed sample exists the history is the
initial state (y is constant for t <= 0): a design choice the paper leaves open, and
the one under which the delay-differential equations of Theorems 5, 6, 11, 12 are
usually posed (constant initial function).

Beyond the paper (all seeded from the scenario's seed): per-link delays, random jitter
(an extra delay of 0..J whole steps per message), message loss (Bernoulli, or bursty
Gilbert-Elliott per link), a receiver keeping the last message it got. Delays and
jitter are whole numbers of control steps: see :func:`steps_of`.

Topologies: a fixed graph, a schedule of graphs (eq. 64, periodic, times), or a
proximity graph recomputed from the robots' positions every tick.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from coopsim.errors import ConfigError
from coopsim.model.graphs import Digraph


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


# --- topologies ----------------------------------------------------------------------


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
    pairs = np.unique(np.concatenate([np.column_stack([e.src, e.dst]) for e in edge_sets]), axis=0)
    return pairs[:, 0], pairs[:, 1]


class FixedTopology:
    """One graph for the whole run."""

    def __init__(self, graph: Digraph):
        self.graphs = [graph]
        self._edges = EdgeSet.of(graph)

    def links(self) -> tuple[np.ndarray, np.ndarray]:
        """Every (sender, receiver) pair that can ever carry a message."""
        return _union_links([self._edges])

    def at(self, k: int, positions: np.ndarray | None) -> tuple[int, EdgeSet]:
        return 0, self._edges


class SwitchingTopology:
    """A piecewise-constant schedule over graphs, evaluated on the tick grid.

    ``index_of_tick`` maps a tick to the active graph. The rules are built by
    :func:`paper64_rule`, :func:`periodic_rule` and :func:`times_rule`, which check that
    every switching instant lies on the tick grid (so switching is exact, not smeared).
    """

    def __init__(self, graphs: list[Digraph], index_of_tick):
        self.graphs = list(graphs)
        self._edges = [EdgeSet.of(g) for g in graphs]
        self._index = index_of_tick

    def links(self) -> tuple[np.ndarray, np.ndarray]:
        return _union_links(self._edges)

    def at(self, k: int, positions: np.ndarray | None) -> tuple[int, EdgeSet]:
        i = self._index(k)
        return i, self._edges[i]


def paper64_rule(dt: float):
    """Eq. (64): G1 if t - round(t) >= 0 else G2, round = nearest integer.

    So G1 is active on [k, k + 1/2) and G2 on [k + 1/2, k + 1). At the tie t = k + 1/2
    the printed rule is ambiguous (round half up gives G2, round half to even
    alternates); we take round half up, which makes the schedule periodic.
    """
    half = steps_of(0.5, dt, "control_step (eq. 64 switches every 0.5 s)")
    return lambda k: 0 if (k % (2 * half)) < half else 1


def periodic_rule(period: float, n_graphs: int, dt: float):
    """Each graph in turn for ``period`` seconds."""
    dwell = steps_of(period, dt, "switching.period")
    return lambda k: (k // dwell) % n_graphs


def times_rule(times: list[float], dt: float):
    """Graph i is active from ``times[i-1]`` (graph 0 from t = 0)."""
    ticks = np.array(
        [steps_of(t, dt, f"switching.times[{i}]") for i, t in enumerate(times)], dtype=np.int64
    )
    return lambda k: int(np.searchsorted(ticks, k, side="right"))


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
            self._vsrc, self._vdst, self._vw = src[keep], dst[keep], w[keep]
        else:
            self._vsrc = self._vdst = np.zeros(0, dtype=np.int64)
            self._vw = np.zeros(0)
        self.graphs: list[Digraph] = []
        self._i, self._j = np.triu_indices(m, 1)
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
            w = np.concatenate([np.full(2 * a.size, self.weight), self._vw])
            lap = np.zeros((self.n_nodes, self.n_nodes))
            np.add.at(lap, (dst, src), -w)
            lap[np.diag_indices(self.n_nodes)] -= lap.sum(axis=1)
            self._last_key, self._last = key, EdgeSet(src, dst, w, lap)
        return -1, self._last


# --- the network ---------------------------------------------------------------------


@dataclass(frozen=True)
class ChannelSpec:
    """Delays in whole control steps, and the loss model (built by
    :func:`coopsim.build.channel_of`; construct it with keywords)."""

    delay: int = 0
    link_delay: np.ndarray | None = None  # (n_nodes, n_nodes) steps, [receiver, sender]
    jitter: int = 0
    loss: str = "none"  # none | bernoulli | gilbert_elliott
    p: float = 0.0
    p_gb: float = 0.0
    p_bg: float = 1.0
    loss_good: float = 0.0
    loss_bad: float = 1.0

    @property
    def ideal(self) -> bool:
        """Same delay on every link, no jitter, no loss: the paper's channel."""
        return self.link_delay is None and self.jitter == 0 and self.loss == "none"

    @property
    def max_delay(self) -> int:
        base = self.delay if self.link_delay is None else int(self.link_delay.max())
        return base + self.jitter


class Network:
    """Delivers (delayed) relative information over the active topology.

    ``exchange(k, y, positions)`` is called once per tick with every node's broadcast
    value y (n_nodes, n_msg); it returns r (m, n_msg) for the agents, the active graph
    index and the age (in ticks) of the oldest message each agent used.

    The paper's channel (one delay, no jitter, no loss) is r = L y(k - N). Otherwise each
    link (sender l, receiver j) that can ever carry a message holds the newest message it
    has received: its stamp s and the pair (y_j(s), y_l(s)), copied from the history
    when the message arrives (at most ``max_delay`` ticks after it was sent, so the
    history still has it). A lost message never arrives; the link keeps what it held.
    """

    def __init__(
        self,
        topology: Topology,
        *,
        n_nodes: int,
        m: int,
        channel: ChannelSpec,
        rng: np.random.Generator,
    ):
        self.topology = topology
        self.n_nodes = n_nodes
        self.m = m
        self.offset = n_nodes - m
        self.channel = channel
        self.rng = rng
        self.hlen = channel.max_delay + 1
        self.history: np.ndarray | None = None
        if not channel.ideal:
            src, dst = topology.links()
            self._src, self._dst = src, dst
            n_links = src.size
            lut = np.full(n_nodes * n_nodes, -1, dtype=np.int64)
            lut[dst * n_nodes + src] = np.arange(n_links)
            self._lut = lut  # (receiver, sender) -> link index
            self._base = (
                np.full(n_links, channel.delay, dtype=np.int64)
                if channel.link_delay is None
                else channel.link_delay[dst, src].astype(np.int64)
            )
            self._stamp = np.zeros(n_links, dtype=np.int64)  # newest stamp held
            # newest send tick due to arrive at tick a, in slot a % ring (-1: none)
            self._ring = channel.max_delay + 1
            self._due = np.full((self._ring, n_links), -1, dtype=np.int64)
            self._bad = np.zeros(n_links, dtype=bool)  # Gilbert-Elliott state per link
            self._all = np.arange(n_links)
            self._held: tuple[np.ndarray, np.ndarray] | None = None

    def _push(self, k: int, y: np.ndarray) -> None:
        if self.history is None:  # constant history before t = 0
            self.history = np.repeat(y[None], self.hlen, axis=0)
            if not self.channel.ideal:
                self._held = (y[self._dst].copy(), y[self._src].copy())
        self.history[k % self.hlen] = y

    def exchange(self, k: int, y: np.ndarray, positions=None):
        self._push(k, y)
        gi, es = self.topology.at(k, positions)
        if self.channel.ideal:
            s = max(k - self.channel.delay, 0)
            r = es.laplacian @ self.history[s % self.hlen]
            age = np.full(self.m, k - s)
            return r[self.offset :], gi, age
        self._receive(k)
        li = self._lut[es.dst * self.n_nodes + es.src]
        own, other = self._held
        diff = es.w[:, None] * (own[li] - other[li])
        r = np.empty((self.n_nodes, y.shape[1]))
        for c in range(y.shape[1]):
            r[:, c] = np.bincount(es.dst, weights=diff[:, c], minlength=self.n_nodes)
        ages = np.zeros(self.n_nodes, dtype=np.int64)
        np.maximum.at(ages, es.dst, k - self._stamp[li])
        return r[self.offset :], gi, ages[self.offset :]

    def _receive(self, k: int) -> None:
        """Send tick k's messages into the channel; take in those arriving at tick k."""
        ch, n = self.channel, self._src.size
        delay = (
            self._base + self.rng.integers(0, ch.jitter + 1, size=n) if ch.jitter else self._base
        )
        sent = self._all
        if ch.loss != "none":
            if ch.loss == "bernoulli":
                lost = self.rng.random(n) < ch.p
            else:
                u = self.rng.random(n)
                self._bad = np.where(self._bad, u >= ch.p_bg, u < ch.p_gb)
                lost = self.rng.random(n) < np.where(self._bad, ch.loss_bad, ch.loss_good)
            sent = sent[~lost]
            delay = delay[~lost] if np.ndim(delay) else delay
        slot = (k + delay) % self._ring
        self._due[slot, sent] = k  # k is newer than anything already due there
        arrived = self._due[k % self._ring]
        new = np.flatnonzero(arrived > self._stamp)
        if new.size:
            s = arrived[new]
            h = self.history[s % self.hlen]  # (len(new), n_nodes, n_msg)
            own, other = self._held
            own[new] = h[np.arange(new.size), self._dst[new]]
            other[new] = h[np.arange(new.size), self._src[new]]
            self._stamp[new] = s
        self._due[k % self._ring] = -1
