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

Topologies (:mod:`coopsim.sim.topology`): a fixed graph, a schedule of graphs (eq. 64,
periodic, times), or a proximity graph recomputed from the robots' positions every tick.

Faults (coopsim.sim.faults, docs/FAULTS.md). A robot that leaves the network sends and
receives nothing and a link that is down carries nothing: both are multiplicative masks
on the link weights (:meth:`Network.set_faults`, at the fault ticks only), so the
receiver's sum runs over the remaining graph. A message sent while its link is down, or
arriving while it is down, is lost; the receiver keeps the last message it had, as with
loss, and uses it once the link is back until a newer one arrives. Delay spikes (extra
whole ticks for the messages sent during the spike) and loss bursts (each message sent
during the burst lost with its probability, drawn from the run's own stream) go through
the link path's ring of messages due. A run takes the link path for the whole run when
its own faults need it (delay spikes, loss bursts, or masks with a nonzero delay): each
run of a batch still equals itself alone.

Batches. The network carries B runs at once (a leading axis on every array): each run
has its own channel (delays, jitter, loss) and its own random stream, and the runs share
the link list (same graph structure; weights and schedules may differ). Each run's
arithmetic is what it would be alone: every sum runs over its own links in a fixed
order, and its random draws come from its own generator in the same order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coopsim.errors import ConfigError
from coopsim.sim.topology import (  # noqa: F401  (re-exported: the comms layer's names)
    EdgeSet,
    FixedTopology,
    LinkWeights,
    ProximityTopology,
    Schedule,
    SwitchingTopology,
    Topology,
    paper64_rule,
    periodic_rule,
    steps_of,
    times_rule,
)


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
    """Delivers (delayed) relative information over the active topology, for B runs.

    ``exchange(k, y, positions)`` is called once per tick with every node's broadcast
    value y (B, n_nodes, n_msg); it returns r (B, m, n_msg) for the agents, the active
    graph index (B,) and the age (B, m) in ticks of the oldest message each agent used
    (0 for an agent that heard nobody).

    Each link (sender l, receiver j) holds the newest message it has received: its stamp
    s and the pair (y_j(s), y_l(s)), copied from the history when the message arrives
    (at most ``max_delay`` ticks after it was sent, so the history still has it). A lost
    message never arrives; the link keeps what it held. With one delay N, no jitter and
    no loss (the paper's channel) this is r = L y(k - N), y(s) = y(0) for s < 0.

    topologies  one per run (same kind and links); channels, rngs: one per run
    """

    def __init__(
        self,
        topologies: list[Topology],
        *,
        n_nodes: int,
        m: int,
        channels: list[ChannelSpec],
        rngs: list[np.random.Generator],
        faults: list | None = None,
    ):
        self.B = len(topologies)
        if not (len(channels) == len(rngs) == self.B):
            raise ConfigError("batch", "one channel and one random generator per run")
        self.links = LinkWeights(topologies, n_nodes)
        self.n_nodes, self.m, self.offset = n_nodes, m, n_nodes - m
        self.channels, self.rngs = list(channels), rngs  # rngs: indexed per run only
        src, dst = self.links.src, self.links.dst
        n_links = src.size
        self._src, self._dst = src, dst
        self._base = np.stack(
            [
                np.full(n_links, c.delay, dtype=np.int64)
                if c.link_delay is None
                else np.asarray(c.link_delay, dtype=np.int64)[dst, src]
                for c in channels
            ]
        )  # (B, L) ticks
        plans = [None] * self.B if faults is None else list(faults)
        # A run's faults that need the ring (coopsim.sim.faults): delay spikes and loss
        # bursts, or masks on a delayed channel (messages sent while a link is down are
        # lost, which reading the history cannot know).
        ring = [
            p is not None and (p.channel or (p.masks and c.max_delay > 0))
            for p, c in zip(plans, channels, strict=True)
        ]
        self._random = [
            b for b, c in enumerate(channels) if c.jitter or c.loss != "none" or ring[b]
        ]
        extra = max((p.max_extra_delay for p in plans if p is not None), default=0)
        self._up: np.ndarray | None = None  # (B, L) link masks of the faults, or None
        self._extra: np.ndarray | None = None  # (B, L) extra delay ticks, or None
        self._burst: np.ndarray | None = None  # (B, L) loss probability of a burst
        self._burst_runs: list[int] = []
        # Runs without jitter or loss hold, on each link, the message sent exactly its
        # delay ago (the initial one before that): read straight from the history. The
        # others go through the ring of messages due to arrive.
        fixed = np.ones(self.B, dtype=bool)
        fixed[self._random] = False
        self._not_random = np.flatnonzero(fixed)
        # The paper's channel (one delay on every link, no jitter, no loss) over a fixed
        # or switching graph: r = L y(k - N) through the Laplacian, one product per run.
        uniform = fixed & np.array([c.link_delay is None for c in channels])
        if self.links.proximity:
            uniform[:] = False
        self._lap_rows = np.flatnonzero(uniform)
        self._link_rows = np.flatnonzero(~uniform)
        fixed &= ~uniform
        self._fixed_rows = np.flatnonzero(fixed)
        self._all_fixed = bool(fixed.all())
        self._fixed_base = self._base[self._fixed_rows]  # (Bf, L)
        if self._lap_rows.size:
            self._setup_laplacians()
        self._lap_delay_of = (  # run -> its delay, for held()
            dict(zip(self._lap_rows.tolist(), self._lap_delay.tolist(), strict=True))
            if self._lap_rows.size
            else {}
        )
        self.hlen = max(c.max_delay for c in channels) + extra + 1
        self._ring = self.hlen
        self._stamp = np.zeros((self.B, n_links), dtype=np.int64)  # newest stamp held
        # newest send tick due to arrive at tick a, in slot a % ring (-1: none)
        self._due = np.full((self._ring, self.B, n_links), -1, dtype=np.int64)
        self._bad = np.zeros((self.B, n_links), dtype=bool)  # Gilbert-Elliott state
        self._rows = np.arange(self.B)[:, None]
        # In-links of each node, padded with link index n_links (a zero column): the
        # relative sum and the ages run over them in a fixed order, whatever B is.
        deg = np.bincount(dst, minlength=n_nodes)
        table = np.full((n_nodes, max(int(deg.max(initial=0)), 1)), n_links, dtype=np.int64)
        fill = np.zeros(n_nodes, dtype=np.int64)
        for li, j in enumerate(dst.tolist()):
            table[j, fill[j]] = li
            fill[j] += 1
        self._in = table[self.offset :]  # (m, deg) for the agents only
        self.history: np.ndarray | None = None
        self._held: tuple[np.ndarray, np.ndarray] | None = None

    def _setup_laplacians(self) -> None:
        """L (Ba, G, N, N) of each graph of the runs on the Laplacian path, whether each
        node hears anyone (Ba, G, N), and their delays (Ba,); the graphs masked by the
        faults' link masks where there are any."""
        rows, n = self._lap_rows, self.n_nodes
        w = self.links.weights[rows]  # (Ba, G, L)
        if self._up is not None:
            w = w * self._up[rows][:, None, :]
        lap = np.zeros((rows.size, w.shape[1], n, n))
        lap[:, :, self._dst, self._src] = -w
        idx = np.arange(n)
        lap[:, :, idx, idx] = w @ (self._dst[:, None] == idx[None, :])  # in-degree
        self._laps = lap
        self._hears = (w @ (self._dst[:, None] == idx[None, :])) > 0  # (Ba, G, N)
        self._lap_agents = np.ascontiguousarray(lap[:, 0, self.offset :])  # fixed graph
        self._hears_agents = self._hears[:, 0, self.offset :]
        self._lap_delay = np.array([self.channels[b].delay for b in rows], dtype=np.int64)
        self._lap_settled = int(self._lap_delay.max(initial=0))  # from this tick on, ages fixed
        self._lap_age = None  # the ages on a fixed graph once every delay has passed
        self._lap_all = rows.size == self.B
        self._ga = np.arange(rows.size)

    def set_faults(self, state) -> None:
        """The comms faults from this tick on (a coopsim.sim.faults.FaultState): link
        masks, extra delays, loss bursts; called at the fault ticks only."""
        changed = not _same(self._up, state.link_up)
        self._up = state.link_up
        self._extra = state.extra_delay
        self._burst = state.loss
        self._burst_runs = (
            [] if state.loss is None else np.flatnonzero((state.loss > 0).any(axis=1)).tolist()
        )
        if changed and self._lap_rows.size:
            self._setup_laplacians()

    def _push(self, k: int, y: np.ndarray) -> None:
        if self.history is None:  # constant history before t = 0
            self.history = np.repeat(y[None], self.hlen, axis=0)  # (H, B, N, c)
            self._history_rows = self.history.reshape(-1, *y.shape[1:])  # (H B, N, c) view
            self._held = (y[:, self._dst].copy(), y[:, self._src].copy())  # (B, L, c)
        self.history[k % self.hlen] = y

    def inbox(self, k: int) -> dict[str, np.ndarray]:
        """What each link holds after tick k's exchange, per run: ``src``, ``dst`` (L,)
        node indices (the virtual agent is node 0 when present), ``weight`` (B, L) of the
        graph active at tick k (0: not in it), ``sender`` (B, L, c) the sender's message
        and ``own`` (B, L, c) the receiver's value at the same stamp, ``age`` (B, L) ticks
        since that message was sent. The relative information r is the weighted sum of
        own - sender over each agent's in-links."""
        own, other = (a.copy() for a in self._held)
        stamp = self._stamp.copy()
        if self._lap_rows.size:  # the Laplacian path holds nothing per link: its stamps
            rows = self._lap_rows
            st = np.maximum(k - self._lap_delay, 0)[:, None].repeat(self._src.size, 1)
            own[rows] = self.history[st % self.hlen, rows[:, None], self._dst]
            other[rows] = self.history[st % self.hlen, rows[:, None], self._src]
            stamp[rows] = st
        return {
            "src": self._src,
            "dst": self._dst,
            "weight": self._w,
            "sender": other,
            "own": own,
            "age": k - stamp,
        }

    def held(self, k: int, run: int = 0) -> tuple[np.ndarray, int] | None:
        """:meth:`inbox` of one run without a copy per link, where every link holds
        messages of one tick: on the Laplacian path (one delay N on every link, no jitter,
        loss or extra fault delay) each link holds after tick k the messages broadcast at
        tick max(k - N, 0), so link l's ``sender`` and ``own`` are rows ``src[l]`` and
        ``dst[l]`` of them. Returns (messages (n_nodes, c), a view of the history: read it
        before the next tick, do not write it; their age in ticks), or None for a run on
        another path and before the first exchange."""
        delay = self._lap_delay_of.get(run)
        if self.history is None or delay is None or self._extra is not None:
            return None
        stamp = max(k - delay, 0)
        return self.history[stamp % self.hlen, run], k - stamp

    def exchange(self, k: int, y: np.ndarray, positions=None):
        """(r (B, m, c), graph index (B,), ages (B, m)) at tick k (class docstring)."""
        self._push(k, y)
        w, graph = self.links.at(k, positions)
        if self._up is not None:  # faults: robots that left, links down
            w = w * self._up
        self._w = w
        if self._lap_rows.size and self._lap_all:
            r, age = self._through_laplacian(k, graph)
            return r, graph, age
        self._receive(k)
        rows = self._link_rows
        own, other = self._held
        n_links = self._src.size
        diff = np.zeros((rows.size, n_links + 1, y.shape[2]))
        np.multiply(w[rows, :, None], own[rows] - other[rows], out=diff[:, :n_links])
        age_l = np.zeros((rows.size, n_links + 1), dtype=np.int64)
        np.subtract(k, self._stamp[rows], out=age_l[:, :n_links], where=w[rows] > 0)
        if not self._lap_rows.size:
            return diff[:, self._in].sum(axis=2), graph, age_l[:, self._in].max(axis=2)
        r = np.empty((self.B, self.m, y.shape[2]))
        age = np.empty((self.B, self.m), dtype=np.int64)
        r[rows] = diff[:, self._in].sum(axis=2)  # (B, m, c)
        age[rows] = age_l[:, self._in].max(axis=2)
        r[self._lap_rows], age[self._lap_rows] = self._through_laplacian(k, graph)
        return r, graph, age

    def _through_laplacian(self, k: int, graph: np.ndarray):
        """r = L y(k - N) and the ages for the runs on the Laplacian path."""
        rows = self._lap_rows
        if k >= self._lap_settled and self._laps.shape[1] == 1:  # every message its delay old
            if self._lap_age is None:  # a fixed graph: the ages and the slots repeat
                self._lap_age = np.where(self._hears_agents, self._lap_delay[:, None], 0)
                self._lap_age.setflags(write=False)
                slots = (np.arange(self.hlen)[:, None] - self._lap_delay) % self.hlen
                self._lap_slots = slots * self.B + rows  # (H, Ba): tick k reads row k % H
            yd = np.take(self._history_rows, self._lap_slots[k % self.hlen], axis=0)
            return self._lap_agents @ yd, self._lap_age
        stamp = np.maximum(k - self._lap_delay, 0)  # (Ba,)
        # history[stamp % H, rows] as one take over (H B) rows: numpy's two-array index
        # gathers these (N, c) blocks several times slower
        yd = np.take(self._history_rows, (stamp % self.hlen) * self.B + rows, axis=0)
        if self._laps.shape[1] == 1:  # a fixed graph
            lap, hears = self._lap_agents, self._hears_agents
        else:
            g = graph[rows]
            lap = self._laps[self._ga, g][:, self.offset :]  # (Ba, m, N)
            hears = self._hears[self._ga, g][:, self.offset :]
        r = lap @ yd  # stacked matmul: each run's product as alone
        return r, np.where(hears, (k - stamp)[:, None], 0)

    def _receive(self, k: int) -> None:
        """Send tick k's messages into the channel; take in those arriving at tick k (the
        runs on the link path; the Laplacian path reads the history itself)."""
        if self._fixed_rows.size:
            self._receive_fixed(k)
        if self._random:
            self._receive_random(k)

    def _receive_fixed(self, k: int) -> None:
        """Runs with fixed delays: each link holds the message sent ``delay`` ticks ago."""
        rows = self._fixed_rows
        stamp = np.maximum(k - self._fixed_base, 0)  # (Bf, L)
        slot = stamp % self.hlen
        own, other = self._held
        r = rows[:, None]
        if self._all_fixed:
            own[:] = self.history[slot, r, self._dst]
            other[:] = self.history[slot, r, self._src]
            self._stamp[:] = stamp
        else:
            own[rows] = self.history[slot, r, self._dst]
            other[rows] = self.history[slot, r, self._src]
            self._stamp[rows] = stamp

    def _receive_random(self, k: int) -> None:
        """Runs with jitter or loss: the ring of messages due to arrive (class docstring)."""
        delay = self._base.copy() if self._extra is None else self._base + self._extra
        sent = np.ones(delay.shape, dtype=bool) if self._up is None else self._up > 0
        n = self._src.size
        for b in self._random:  # each run from its own stream, as alone
            ch, rng = self.channels[b], self.rngs[b]
            if ch.jitter:
                delay[b] += rng.integers(0, ch.jitter + 1, size=n)
            if ch.loss == "bernoulli":
                sent[b] &= ~(rng.random(n) < ch.p)
            elif ch.loss == "gilbert_elliott":
                u = rng.random(n)
                self._bad[b] = np.where(self._bad[b], u >= ch.p_bg, u < ch.p_gb)
                loss = np.where(self._bad[b], ch.loss_bad, ch.loss_good)
                sent[b] &= ~(rng.random(n) < loss)
        for b in self._burst_runs:  # a loss burst (faults), after the run's own draws
            sent[b] &= ~(self.rngs[b].random(n) < self._burst[b])
        slot = (k + delay) % self._ring
        sent[self._not_random] = False  # those runs read the history directly
        bi, li = np.nonzero(sent)
        self._due[slot[bi, li], bi, li] = k  # k is newer than anything due there
        arrived = self._due[k % self._ring]  # (B, L)
        new = arrived > self._stamp
        if self._up is not None:  # a link that is down now takes nothing in
            new &= self._up > 0
        bi, li = np.nonzero(new)
        if bi.size:
            s = arrived[bi, li]
            h = self.history[s % self.hlen, bi]  # (n_new, N, c)
            own, other = self._held
            own[bi, li] = h[np.arange(bi.size), self._dst[li]]
            other[bi, li] = h[np.arange(bi.size), self._src[li]]
            self._stamp[bi, li] = s
        self._due[k % self._ring] = -1


def _same(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    """Two optional arrays hold the same values (None: the defaults)."""
    if a is None or b is None:
        return a is b
    return a.shape == b.shape and bool((a == b).all())
