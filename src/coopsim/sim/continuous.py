"""The continuous-time laws (``control_hold: continuous``): the law evaluated inside the
integrator instead of sampled and held, so a run converges to the paper's continuous-time
limits as dt^4 instead of dt. Kinematic mode only (MuJoCo robots take a sampled command).

Integrator. Classical RK4 on the closed loop x' = f(x, u(t, x, r(t))), with f the unicycle
(56) or the chained form (1) (coopsim.model.chained.unicycle_rhs, chained_rhs), and the
law evaluated at each of the four stages (t_k, t_k + h/2 twice, t_k + h) on the stage
state. The sigma-process takes eta itself (no average over a hold); the tracking law takes
its reference at the stage time (:class:`SmoothTracking`). The record keeps the ticks:
state and chained state at t_k, and the law's u and command of the first stage.

Dense history. Each agent's broadcast value y(t) = message(t, q(t)) is stored at the ticks
with its time derivative y' (a central difference along the flow, (y(t + d, x + d f) -
y(t - d, x - d f)) / 2d with d = h / 1000: the message is any smooth function of t and q,
a user's too). Between ticks it is the cubic Hermite interpolant of (y, y') at both ends:
error O(h^4). Past the newest tick with a known slope (delays under one step) the newest
cubic is extrapolated, at most one step; before t = 0 the history is y(0) (constant
initial function, as in zoh). The virtual agent's message is an explicit function of
time, evaluated at the send time itself.

Streams (:class:`Streams`): a link carries its sender's signal continuously. The comms
layer's random events are drawn per tick and per link, from each run's own generator in
the same order as in zoh: the slice of the signal sent over [t_i, t_{i+1}] (packet i)
travels with delay d_i = tau + jitter U[0, 1) (tau the link's delay in seconds, any value;
jitter uniform on [0, J) s instead of zoh's whole steps) or is lost (Bernoulli, or
Gilbert-Elliott as in zoh). The receiver uses its newest send time received,

    s(t) = max over received packets i with t >= t_i + d_i of min(t - d_i, t_{i+1}),

and r_j = sum_l b_jl (y_j(s_jl) - y_l(s_jl)) (own value at the same send time, as in zoh).
Without jitter and loss s = t - tau: the paper's y(t - tau). A lost packet leaves the
receiver holding y at the end of the last slice it got (the last message it got) until a
newer slice arrives; jitter can make it skip ahead. The active graph (a switching schedule
on the tick grid, or a proximity graph from the positions at the tick) is held over each
step. ``age`` in the record is t - s at the tick, in control steps rounded up.

Breakpoints. With the constant history before 0, r's slope jumps at t = tau on each link:
a run's step is cut there (each run at its own delays; a batch pads the others with
zero-length substeps, so a run equals itself alone). The later, milder breakpoints (2 tau,
tau + tau', ...) are not cut: with delays that are not whole steps the order in dt is then
between 2 and 4 (whole steps: 4). Where r jumps (loss, jitter) RK4 is first order in that
step, and the node slopes are right derivatives, so the interval before a jump is
interpolated with the slope after it; no continuous-time theorem covers those channels.

The time governor, ``physics.time_scale`` and the safety filter act on a sampled command
and are refused here (:func:`check_continuous`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coopsim.control.base import check_output
from coopsim.control.tracking import TrackingController
from coopsim.errors import ConfigError
from coopsim.model.chained import chained_rhs, unicycle_rhs
from coopsim.model.reference import UnicycleReference
from coopsim.sim.comms import ChannelSpec
from coopsim.sim.loop import Loop
from coopsim.sim.plants import KinematicPlant, UnicycleAgents
from coopsim.sim.topology import LinkWeights


@dataclass(frozen=True)
class StreamChannel(ChannelSpec):
    """The channel of a continuous-hold run: :class:`coopsim.sim.comms.ChannelSpec`'s
    fields with the delays in seconds, not whole steps (built by
    :func:`coopsim.build.channel_of`; construct it with keywords)."""

    delay: float = 0.0
    link_delay: np.ndarray | None = None  # (n_nodes, n_nodes) s, [receiver, sender]
    jitter: float = 0.0

    @property
    def max_delay(self) -> float:
        """The longest a packet travels, s."""
        base = self.delay if self.link_delay is None else float(np.max(self.link_delay))
        return base + self.jitter


def check_continuous(builts, mode: str) -> None:
    """A ConfigError naming the key when a continuous hold cannot run: dynamic mode, the
    time governor, ``physics.time_scale`` or the safety filter (all act on a held command)."""
    from coopsim.build import governor_on, safety_on

    why = "control_hold: continuous evaluates the law inside the kinematic integrator"
    if mode == "dynamic":
        raise ConfigError(
            "control_hold",
            f"{why}; dynamic mode (MuJoCo) samples the law every control step",
            value="continuous",
            hint="use control_hold: zoh with --mode dynamic (a smaller control_step for accuracy)",
        )
    for b in builts:
        s = b.scenario
        if governor_on(s, mode):
            raise ConfigError(
                "governor.enabled", f"{why}; the governor rescales a held command", value=True
            )
        if safety_on(s, mode):
            raise ConfigError(
                "safety.enabled", f"{why}; the safety filter edits a held command", value=True
            )
        if s.physics.time_scale != 1.0:
            raise ConfigError(
                "physics.time_scale",
                f"{why} on physical time; a slowed controller clock needs control_hold: zoh",
                value=s.physics.time_scale,
            )


def hermite(y0, d0, y1, d1, theta, h):
    """Cubic Hermite on [t_i, t_i + h] at t_i + theta h from values and slopes at both ends
    (exact at theta = 0 and 1)."""
    t2 = theta * theta
    t3 = t2 * theta
    return (
        (2 * t3 - 3 * t2 + 1) * y0
        + (t3 - 2 * t2 + theta) * h * d0
        + (3 * t2 - 2 * t3) * y1
        + (t3 - t2) * h * d1
    )


class History:
    """The agents' broadcast values y (B, m, c) and slopes y' at the ticks, in a ring of
    ``size`` ticks, read anywhere by :func:`hermite` (module docstring)."""

    def __init__(self, y0: np.ndarray, h: float, size: int):
        self.y0, self.h, self.size = y0.copy(), h, size
        self.y = np.zeros((size, *y0.shape))
        self.dy = np.zeros((size, *y0.shape))
        self.k = -1  # newest tick with a value
        self.sloped = -1  # newest tick with a slope
        self._rows = np.arange(y0.shape[0])[:, None]

    def put(self, k: int, y: np.ndarray) -> None:
        self.y[k % self.size], self.k = y, k

    def put_slope(self, k: int, dy: np.ndarray) -> None:
        self.dy[k % self.size], self.sloped = dy, k

    def stale(self, s: np.ndarray) -> np.ndarray:
        """(B, L) bool: send times already out of the ring (held values serve them)."""
        return (s > 0) & (np.floor(s / self.h) < self.k - self.size + 1)

    def at_time(self, s: np.ndarray) -> np.ndarray:
        """y of every agent at one send time per run, s (B,): (B, m, c)."""
        i = np.minimum(np.floor(s / self.h), self.sloped - 1).astype(np.int64)
        theta = (s / self.h - i)[:, None, None]
        rows = self._rows[:, 0]
        lo, hi = i % self.size, (i + 1) % self.size
        ya, da, yb, db = self.y[lo, rows], self.dy[lo, rows], self.y[hi, rows], self.dy[hi, rows]
        before = (i < 0)[:, None, None]
        if before.any():  # past tick 0 within step 0: y(0) + y'(0) s (linear)
            ya, da = np.where(before, yb - self.h * db, ya), np.where(before, db, da)
        out = hermite(ya, da, yb, db, theta, self.h)
        return np.where((s <= 0)[:, None, None], self.y0, out)

    def at(self, s: np.ndarray, node: np.ndarray) -> np.ndarray:
        """y of agents ``node`` (L,) at send times s (B, L): (B, L, c)."""
        i = np.minimum(np.floor(s / self.h), self.sloped - 1).astype(np.int64)
        theta = (s / self.h - i)[..., None]
        lo, hi = i % self.size, (i + 1) % self.size
        ya, yb = self.y[lo, self._rows, node], self.y[hi, self._rows, node]
        da, db = self.dy[lo, self._rows, node], self.dy[hi, self._rows, node]
        before = (i < 0)[..., None]  # past tick 0 within step 0: y(0) + y'(0) s (linear)
        ya, da = np.where(before, yb - self.h * db, ya), np.where(before, db, da)
        out = hermite(ya, da, yb, db, theta, self.h)
        return np.where((s <= 0)[..., None], self.y0[self._rows, node], out)


class Streams:
    """The comms layer of continuous-hold runs (module docstring), for B runs sharing the
    links (as :class:`coopsim.sim.comms.Network`): per tick :meth:`begin` (values, the
    graph, the packets sent), :meth:`slope`, then :meth:`relative` at any stage time."""

    def __init__(self, topologies, *, n_nodes: int, m: int, channels, rngs, dt: float):
        self.B = len(topologies)
        if not (len(channels) == len(rngs) == self.B):
            raise ConfigError("batch", "one channel and one random generator per run")
        self.links = LinkWeights(topologies, n_nodes)
        self.n_nodes, self.m, self.offset = n_nodes, m, n_nodes - m
        self.channels, self.rngs, self.h = list(channels), list(rngs), float(dt)
        src, dst = self._src, self._dst = self.links.src, self.links.dst
        n_links = src.size
        self._base = np.stack(
            [
                np.full(n_links, float(c.delay))
                if c.link_delay is None
                else np.asarray(c.link_delay, dtype=float)[dst, src]
                for c in channels
            ]
        )  # (B, L) s
        self._random = [b for b, c in enumerate(channels) if c.jitter or c.loss != "none"]
        self._rand = np.array(self._random, dtype=np.int64)
        self.zero = not self._random and not self._base.any()  # r from current values only
        self.needs_now = bool((self._base == 0).any())  # some link reads the current value
        # one delay per run on every link, no jitter or loss: one send time per run
        self._uniform = not self._random and bool((self._base == self._base[:, :1]).all())
        # t = tau: r's slope jumps there (the constant history before 0 meets the moving
        # one); each run's step is split at its own (B, P), padded with inf
        cuts = [np.unique(row[row > 0]) for row in self._base]
        self._cuts = np.full((self.B, max([c.size for c in cuts] + [1])), np.inf)
        for b, c in enumerate(cuts):
            self._cuts[b, : c.size] = c
        span = max(c.max_delay for c in channels)
        self.size = int(np.ceil(span / self.h)) + 4  # ticks of history kept
        w = self.size
        self._arrive = np.full((w, self.B, n_links), np.inf)  # packet i at slot i % w
        self._delay = np.zeros((w, self.B, n_links))
        self._end = np.full((w, 1, 1), -np.inf)  # t_{i+1} of the packet in each slot
        self._floor = np.full((self.B, n_links), -np.inf)  # s at the last tick
        self._bad = np.zeros((self.B, n_links), dtype=bool)  # Gilbert-Elliott state
        self._virtual = src < self.offset  # links from the virtual agent 0
        self._vany, self._agent = bool(self._virtual.any()), ~self._virtual
        self._own = dst - self.offset  # receivers and agent senders as agent indices
        self._sender = src[self._agent] - self.offset
        deg = np.bincount(dst, minlength=n_nodes)
        table = np.full((n_nodes, max(int(deg.max(initial=0)), 1)), n_links, dtype=np.int64)
        fill = np.zeros(n_nodes, dtype=np.int64)
        for li, j in enumerate(dst.tolist()):
            table[j, fill[j]] = li
            fill[j] += 1
        self._in = table[self.offset :]  # (m, deg) in-links of each agent, padded
        self.history: History | None = None
        self._held: tuple[np.ndarray, np.ndarray] | None = None  # (own, sender) at _floor
        self._w = np.zeros((self.B, n_links))
        self._box: dict | None = None

    @property
    def uses_history(self) -> bool:
        return not self.zero

    def stops(self, k: int) -> np.ndarray:
        """(S, B): the ends of each run's substeps of step k, the delays tau strictly
        inside it first (each run its own), then t_{k+1}, padded with t_{k+1}."""
        t0, t1 = k * self.h, (k + 1) * self.h
        tol = 1e-9 * self.h
        inside = (self._cuts > t0 + tol) & (self._cuts < t1 - tol)
        if not inside.any():
            return np.full((1, self.B), t1)
        cut = np.sort(np.where(inside, self._cuts, t1), axis=1)[:, : int(inside.sum(1).max())]
        return np.concatenate([cut.T, np.full((1, self.B), t1)])

    def begin(self, k: int, y: np.ndarray, positions) -> np.ndarray:
        """Tick k: the agents' values y (B, m, c) into the history, the graph of step k
        (held over it), packet k's fate on every link; returns the graph index (B,)."""
        if self.history is None and not self.zero:
            self.history = History(y, self.h, self.size)
        if self.history is not None:
            self.history.put(k, y)
        self._w, graph = self.links.at(k, positions)
        if self._random:
            self._floor = self.sigma(np.full(self.B, k * self.h))  # packets up to k - 1
            self._send(k)
        return graph

    def _send(self, k: int) -> None:
        delay = self._base.copy()
        sent = np.ones(delay.shape, dtype=bool)
        n = self._src.size
        for b in self._random:  # each run from its own stream, in zoh's order
            ch, rng = self.channels[b], self.rngs[b]
            if ch.jitter:
                delay[b] += ch.jitter * rng.random(n)
            if ch.loss == "bernoulli":
                sent[b] = ~(rng.random(n) < ch.p)
            elif ch.loss == "gilbert_elliott":
                u = rng.random(n)
                self._bad[b] = np.where(self._bad[b], u >= ch.p_bg, u < ch.p_gb)
                loss = np.where(self._bad[b], ch.loss_bad, ch.loss_good)
                sent[b] = ~(rng.random(n) < loss)
        slot = k % self.size
        self._arrive[slot] = np.where(sent, k * self.h + delay, np.inf)
        self._delay[slot] = delay
        self._end[slot] = (k + 1) * self.h

    def slope(self, k: int, dy: np.ndarray, virtual) -> None:
        """The agents' slopes y' (B, m, c) at tick k; then, on links that may stall (jitter,
        loss), the values held at the newest send times still in the ring are refreshed
        (an older one is a stalled link's, unchanged since; at k = 0 none is older).
        ``virtual``: the virtual agent's law of time (B,) -> (B, c)."""
        hist = self.history
        hist.put_slope(k, dy)
        if self._random:
            s = self._floor
            own, other = self._values(s, virtual)
            if self._held is not None:
                fresh = ~hist.stale(s)[..., None]
                own = np.where(fresh, own, self._held[0])
                other = np.where(fresh, other, self._held[1])
            self._held = (own, other)

    def sigma(self, t: np.ndarray) -> np.ndarray:
        """(B, L): each link's newest send time received by times t (B,) (module docstring)."""
        t = t[:, None]
        s = t - self._base  # runs without jitter and loss: y(t - tau)
        if self._random:
            b, t = self._rand, t[self._rand]
            got = np.where(
                t >= self._arrive[:, b], np.minimum(t - self._delay[:, b], self._end), -np.inf
            ).max(axis=0)
            floor = np.maximum(self._floor[b], np.minimum(s[b], 0.0))  # y(0) before t = 0
            s[b] = np.maximum(floor, got)
        return s

    def _values(self, s: np.ndarray, virtual) -> tuple[np.ndarray, np.ndarray]:
        """(own, sender) (B, L, c) at send times s (B, L): the agents' from the history, the
        virtual agent's from its law ``virtual`` (B,) -> (B, c) (y(0) before t = 0)."""
        hist, vl = self.history, self._virtual
        if self._uniform:  # one send time per run: interpolate once per agent
            y = hist.at_time(s[:, 0])
            own = y[:, self._own]
            other = np.empty_like(own)
            other[:, self._agent] = y[:, self._sender]
        else:
            own = hist.at(s, self._own)
            other = np.empty_like(own)
            other[:, self._agent] = hist.at(s[:, self._agent], self._sender)
        if self._vany:
            sv = np.maximum(s[:, vl], 0.0)
            if (sv == sv[:, :1]).all():
                other[:, vl] = virtual(sv[:, 0])[:, None]
            else:
                for i, li in enumerate(np.flatnonzero(vl)):
                    other[:, li] = virtual(sv[:, i])
        return own, other

    def relative(self, t: np.ndarray, now, vnow, virtual, *, tick: bool = False):
        """(r (B, m, c), age (B, m) in steps, or None off the tick) at stage time t: r_j =
        sum_l b_jl (y_j(s_jl) - y_l(s_jl)), t (B,). ``now`` (B, m, c) the agents' values at t (where
        :attr:`needs_now`), ``vnow`` (B, c) the virtual agent's, ``virtual`` its law of time.
        ``tick`` keeps the links' values for :meth:`inbox`."""
        s = self.sigma(t)
        off = self.offset
        if self.zero:
            own = now[:, self._own]
            other = np.empty_like(own)
            other[:, self._agent] = now[:, self._sender]
            if self._vany:
                other[:, self._virtual] = vnow[:, None]
        else:
            own, other = self._values(s, virtual)
            if self.needs_now:
                cur = s == t[:, None]
                if cur.any():
                    b, li = np.nonzero(cur)
                    own[b, li] = now[b, self._dst[li] - off]
                    v = self._virtual[li]
                    other[b[~v], li[~v]] = now[b[~v], self._src[li[~v]] - off]
                    if v.any():
                        other[b[v], li[v]] = vnow[b[v]]
            if self._random:
                stale = self.history.stale(s)
                if stale.any():
                    own = np.where(stale[..., None], self._held[0], own)
                    other = np.where(stale[..., None], self._held[1], other)
        n_links = self._src.size
        diff = np.zeros((self.B, n_links + 1, own.shape[2]))
        np.multiply(self._w[:, :, None], own - other, out=diff[:, :n_links])
        r = diff[:, self._in].sum(axis=2)
        if not tick:
            return r, None
        steps = np.zeros((self.B, n_links + 1), dtype=np.int64)
        ticks = np.ceil((t[:, None] - s) / self.h - 1e-9).astype(np.int64)
        np.copyto(steps[:, :n_links], ticks, where=self._w > 0)
        self._box = {"sender": other, "own": own, "age": ticks}
        return r, steps[:, self._in].max(axis=2)

    def inbox(self, k: int) -> dict[str, np.ndarray]:
        """What each link delivered at tick k's first stage (as Network.inbox): ``src``,
        ``dst`` (L,), ``weight`` (B, L), ``sender`` and ``own`` (B, L, c), ``age`` (B, L)
        in control steps rounded up."""
        box = self._box
        return {
            "src": self._src,
            "dst": self._dst,
            "weight": self._w,
            "sender": box["sender"].copy(),
            "own": box["own"].copy(),
            "age": box["age"].copy(),
        }


def streams_of(builts, rngs) -> Streams:
    """The continuous-hold comms layer of a batch (one Built and Generator per run)."""
    first = builts[0]
    return Streams(
        [b.topology for b in builts],
        n_nodes=first.n_nodes,
        m=first.m,
        channels=[b.channel for b in builts],
        rngs=rngs,
        dt=first.dt,
    )


# --- the laws in continuous time -------------------------------------------------------


class SmoothReference:
    """A tabulated reference read at any time: w1 and its derivatives (and w2 of (3)) from
    their expressions, q^d by cubic Hermite on the table with q^d' from (3) (q1d' = w1,
    q2d' = w2, qid' = q(i-1)d w1), and for robots w2 = v1d + q3d v2d (63). Exact on the
    grid (the table's values), O(h^4) between."""

    def __init__(self, reference, table):
        self.t0, self.K = float(table.t[0]), table.t.shape[0]
        self.h = float(table.t[1] - table.t[0]) if self.K > 1 else 1.0
        self.qd = table.qd
        dq = np.empty_like(table.qd)
        dq[:, 0], dq[:, 1] = table.w[:, 0], table.w2
        dq[:, 2:] = table.qd[:, 1:-1] * table.w[:, :1]
        self.dq = dq
        self.fw = reference.w1.derivatives(table.w.shape[1] - 1)
        if isinstance(reference, UnicycleReference):
            v1, v2 = reference.v1d.derivatives(0)[0], reference.v2d.derivatives(0)[0]
            self.w2 = lambda t, qd: v1(t) + qd[:, 2] * v2(t)
        else:
            f2 = reference.w2.derivatives(0)[0]
            self.w2 = lambda t, qd: f2(t)

    def at(self, t: np.ndarray):
        """(qd (R, n), w (R, n-1), w2 (R,)) at times t (R,)."""
        x = (t - self.t0) / self.h
        i = np.clip(np.floor(x).astype(np.int64), 0, max(self.K - 2, 0))
        j = np.minimum(i + 1, self.K - 1)
        qd = hermite(self.qd[i], self.dq[i], self.qd[j], self.dq[j], (x - i)[:, None], self.h)
        w = np.column_stack([np.broadcast_to(f(t), t.shape) for f in self.fw])
        return qd, w, np.broadcast_to(self.w2(t, qd), t.shape).astype(float)


class SmoothTracking(TrackingController):
    """The tracking law (48)-(49) with its reference at any time (:class:`SmoothReference`),
    for the stages of the continuous hold; a batch's runs that share a reference share one."""

    def __init__(self, builts):
        first = builts[0]
        keys: list = []
        rows: list[list[int]] = []
        for b, built in enumerate(builts):
            key = built.scenario.reference
            if key in keys:
                rows[keys.index(key)].append(b)
            else:
                keys.append(key)
                rows.append([b])
        owner = {b: rs[0] for rs in rows for b in rs}
        tables = [builts[owner[b]].reference_table for b in range(len(builts))]
        super().__init__(
            first.n,
            np.array([b.alpha for b in builts]),
            tables,
            first.virtual is not None,
            dt=np.array([b.controller_step for b in builts]),
        )
        self._smooth = [
            (np.array(rs), SmoothReference(builts[rs[0]].reference, builts[rs[0]].reference_table))
            for rs in rows
        ]
        self._span = (self.t0 - self._dt.max(), self.t0 + self._dt.max() * (self._last_k + 1))
        self._memo: tuple | None = None  # (t, reference at t): message and control share t

    def reference(self, t):
        """(q^d (B, n), w (B, n-1), w2 (B,)) at controller times t (B,), any time within a
        step of the table; (n,), (n-1,), float for a float t and one run."""
        single = np.ndim(t) == 0 and self.B == 1
        tt = np.broadcast_to(np.asarray(t, dtype=float), (self.B,))
        lo, hi = self._span
        if not ((tt >= lo) & (tt <= hi)).all():
            raise ValueError(f"t = {t!r} is outside the reference table [{lo}, {hi}]")
        memo = self._memo
        if memo is not None and np.array_equal(memo[0], tt):
            qd, w, w2 = memo[1]
        else:
            qd, w = np.empty((self.B, self.n)), np.empty((self.B, self.n - 1))
            w2 = np.empty(self.B)
            for rs, ref in self._smooth:
                ts = tt[rs]
                if (ts == ts[0]).all():  # one time: evaluate once, as for a run alone
                    qd[rs], w[rs], w2[rs] = (v[0] for v in ref.at(ts[:1]))
                else:
                    qd[rs], w[rs], w2[rs] = ref.at(ts)
            self._memo = (tt.copy(), (qd, w, w2))
        if single:
            return qd[0], w[0], float(w2[0])
        return qd, w, w2


# --- the loop --------------------------------------------------------------------------


class ContinuousLoop(Loop):
    """:class:`coopsim.sim.loop.Loop` (same record, outcomes, per-run ending and freezing)
    with each tick an RK4 step of the closed loop (module docstring). Phases per tick k:
    measure, broadcast y_k into the history, graph and packets of step k, the law at t_k
    (record, check), the slope y'_k, three more stages, the RK4 update of the active runs."""

    def __init__(
        self,
        plant: KinematicPlant,
        agents,
        controller,
        network: Streams,
        *,
        duration,
        dt: float,
        bound,
        clock=None,
        safety=None,
    ):
        if clock is not None or safety is not None:
            raise ConfigError(
                "control_hold",
                "continuous runs on physical time without the governor or safety filter",
                value="continuous",
            )
        if not isinstance(plant, KinematicPlant):
            raise ConfigError(
                "control_hold",
                "continuous needs the kinematic plant (it integrates the closed loop itself)",
                value="continuous",
                hint="use --mode kinematic, or control_hold: zoh",
            )
        super().__init__(plant, agents, controller, network, duration=duration, dt=dt, bound=bound)
        self._rhs = unicycle_rhs if isinstance(agents, UnicycleAgents) else chained_rhs
        self._delta = 1e-3 * self.dt  # s, the slope's central difference

    def _law(self, tt: np.ndarray, x: np.ndarray, q=None, now=None, *, tick=False, k=-1):
        """(x', u, cmd, r, age) of the closed loop at times tt (B,) and state x (B, m, d);
        ``q``, ``now``: its chained state and messages when already computed (the tick's)."""
        ctl, agents, net = self.controller, self.agents, self.network
        q = agents.to_chained(x) if q is None else q
        vnow = None
        if net.zero or net.needs_now:
            now = ctl.message(tt, q) if now is None else now
            if self.virtual is not None:
                vnow = ctl.virtual_message(tt)
        r, age = net.relative(tt, now, vnow, ctl.virtual_message, tick=tick)
        u = ctl.control(tt, q, r)
        if k == 0:
            u = check_output("control", u, (self.B, self.m, 2))
        cmd = agents.to_command(u, q)
        return self._rhs(x, cmd), u, cmd, r, age

    def _flow(self, tt: np.ndarray, x: np.ndarray) -> np.ndarray:
        """x' of the closed loop at times tt (B,) and state x (B, m, d)."""
        return self._law(tt, x)[0]

    def _slope(self, t: float, x: np.ndarray, f: np.ndarray) -> np.ndarray:
        """y' (B, m, c) at (t, x) along x' = f: a central difference of the message."""
        d, ctl, agents = self._delta, self.controller, self.agents
        yp = ctl.message(np.full(self.B, t + d), agents.to_chained(x + d * f))
        ym = ctl.message(np.full(self.B, t - d), agents.to_chained(x - d * f))
        return (yp - ym) / (2 * d)

    def _advance(self, law, t: np.ndarray, x: np.ndarray, f: np.ndarray, stops) -> np.ndarray:
        """x at the last of ``stops`` (S, B): one RK4 step per substep from t (B,), each run
        its own lengths (a zero-length one leaves it as it is); ``f`` the law at (t, x),
        ``law(t, x)`` the closed loop's x'."""
        for j, end in enumerate(stops):
            hh = end - t
            if j:
                f = law(t, x)
            w = hh[:, None, None]
            f2 = law(t + 0.5 * hh, x + (0.5 * w) * f)
            f3 = law(t + 0.5 * hh, x + (0.5 * w) * f2)
            f4 = law(end, x + w * f3)
            new = x + (w / 6.0) * (f + 2.0 * f2 + 2.0 * f3 + f4)
            x, t = (new if j == 0 else np.where(w > 0, new, x)), end
        return x

    def step(self, command: np.ndarray | None = None) -> None:
        """One tick of every active run: an RK4 step with the law at each stage, or with
        ``command`` (B, m, 2) (the plant's command) held over the step; the comms still
        deliver (``last``)."""
        k, h, plant, agents, net, rec = (
            self.k, self.dt, self.plant, self.agents, self.network, self.record,
        )  # fmt: skip
        if k >= rec.capacity:
            rec.reserve(2 * rec.capacity + 1)
        active = ~self.ended
        t = k * h
        with np.errstate(all="ignore"):  # an ended run's numbers may be anything
            x = plant.x
            q = agents.to_chained(x)
            tt = np.full(self.B, t)
            y = self.controller.message(tt, q)
            if k == 0:
                y = check_output("message", y, (self.B, self.m, self.n_msg))
            graph = net.begin(k, y, x)
            if command is None:
                f1, u, cmd, r, age = self._law(tt, x, q, y, tick=True, k=k)
            else:
                cmd = np.asarray(command, dtype=float)
                if cmd.shape != (self.B, self.m, 2):
                    raise ConfigError(
                        "command", f"has shape {cmd.shape}; expected {(self.B, self.m, 2)}"
                    )
                vnow = None if self.virtual is None else self.controller.virtual_message(tt)
                r, age = net.relative(tt, y, vnow, self.controller.virtual_message, tick=True)
                u, f1 = agents.to_inputs(cmd, q), self._rhs(x, cmd)
            self.last = (r, graph, age)
            if net.uses_history:
                net.slope(k, self._slope(t, x, f1), self.controller.virtual_message)
            if command is None:
                new = self._advance(self._flow, tt, x, f1, net.stops(k))
            else:

                def held(s, z):  # the user's command held over the step
                    return self._rhs(z, cmd)

                new = self._advance(held, tt, x, f1, np.full((1, self.B), (k + 1) * h))
        bad = self._check(t, x, cmd, active)
        rec.log_step(k, x, q, tt, u, cmd, np.ones(self.B), graph, age)
        if bad.any():  # ended at tick k
            self._keep_last_good(bad, k, x)
            self._end(bad, k, "diverged")
            active = active & ~bad
        plant.x = new if active.all() else np.where(active[:, None, None], new, x)
        self.k = k + 1
        self.s = np.where(active, self.k * h, self.s)
        finishing = active & self._due()
        if finishing.any():
            self._finish(finishing)
