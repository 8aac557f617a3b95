"""What each agent observes: its own measurement and the messages in its inbox.

An agent's observation is one row of floats, the same in both environments (row j of
:class:`~coopsim.envs.CoopEnv`'s (m, dim) observation is agent j's observation in
:class:`~coopsim.envs.CoopParallelEnv`). Columns, in order (``Layout.fields``):

    pose     (3)  x, y (scenario units), theta (rad, unwrapped): the measured pose (robots)
    offset   (2)  the robot's formation offset p_j (scenario units; robots)
    chained  (n)  the chained state of the measured pose, through (58)/(62) (or q itself)
    time     (1)  the controller's clock s (s)
    desired  (n)  the desired chained state q^d(s) of (3)/(63) (tracking problems only)
    slots    (D x (2c + 3))  one block per in-link of the agent, padded to the largest
                  in-degree D: [sender's message (c), own message at the same stamp (c),
                  weight b_jl in the active graph, age (s), mask]

The observation is taken between control ticks: after tick k-1 moved the plant, before
tick k's exchange. So a slot holds what the link held after the exchange of tick k-1
(``Simulation.inbox``), and its age counts to now (>= one control step; before the first
tick every link holds the senders' t = 0 messages, age 0: the comms layer's constant
history). mask is 1 where the link is in the graph active at that exchange and 0 where it
is not, or where the slot is padding; a masked slot is all zeros. A lost message leaves
the link's last one in place, older (its age grows). The sender of each slot is fixed:
``Observer.senders`` (node numbers as in scenario files: 0 the virtual agent, -1 padding).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coopsim.envs import kernels


class Transform58:
    """Transform (58) of m poses into chained states, in rows: (x, y, theta) (3, m) ->
    (q1, q2, q3) (3, m), written into given arrays through buffers made once.
    coopsim.model.chained.poses_to_chained operation for operation (the same bits) in
    eight ufuncs and no temporaries: it runs every step, for the observation.

    offsets  (m, 2) those of (58) (or (62)'s centroid-relative ones)
    """

    def __init__(self, offsets: np.ndarray):
        off = np.asarray(offsets, dtype=float)
        m = len(off)
        self._off = np.ascontiguousarray(off.T)  # (2, m)
        self._d, self._t, self._u = np.empty((2, m)), np.empty((2, m)), np.empty((2, m))
        self._c, self._s = np.empty(m), np.empty(m)

    def __call__(self, q: np.ndarray, xy: np.ndarray, th: np.ndarray) -> None:
        """q (3, m) <- (58) of positions ``xy`` (2, m) and headings ``th`` (m,)."""
        d, t, u, c, s = self._d, self._t, self._u, self._c, self._s
        np.subtract(xy, self._off, out=d)  # (X, Y)
        np.cos(th, out=c)
        np.sin(th, out=s)
        np.multiply(d, c, out=t)  # (X cos, Y cos)
        np.multiply(d, s, out=u)  # (X sin, Y sin)
        np.negative(th, out=q[0])
        np.add(t[0], u[1], out=q[1])  # X cos + Y sin
        np.subtract(t[1], u[0], out=q[2])  # Y cos - X sin


@dataclass(frozen=True)
class Layout:
    """The columns of one agent's observation row: ``fields`` name -> slice, ``dim`` the
    row's length, ``slots`` D and ``n_message`` c (module docstring)."""

    fields: dict[str, slice]
    slots: int
    n_message: int
    dim: int

    @property
    def slot_width(self) -> int:
        """Values per slot: sender's message, own message, weight, age, mask."""
        return 2 * self.n_message + 3

    def slot(self, i: int) -> dict[str, slice]:
        """The columns of slot i's parts (message, own, weight, age, mask)."""
        c, start = self.n_message, self.fields["slots"].start + i * self.slot_width
        return {
            "message": slice(start, start + c),
            "own": slice(start + c, start + 2 * c),
            "weight": slice(start + 2 * c, start + 2 * c + 1),
            "age": slice(start + 2 * c + 1, start + 2 * c + 2),
            "mask": slice(start + 2 * c + 2, start + 2 * c + 3),
        }

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) (dim,) of a row: weights and ages >= 0, masks in [0, 1]."""
        low, high = np.full(self.dim, -np.inf), np.full(self.dim, np.inf)
        for i in range(self.slots):
            part = self.slot(i)
            low[part["weight"]] = low[part["age"]] = 0.0
            low[part["mask"]], high[part["mask"]] = 0.0, 1.0
        return low, high


def layout_of(*, robots: bool, n: int, tracking: bool, slots: int, n_message: int) -> Layout:
    """The row layout for m robots (or chained agents) of chained order n."""
    sizes = [("pose", 3), ("offset", 2)] if robots else []
    sizes += [("chained", n), ("time", 1)]
    if tracking:
        sizes.append(("desired", n))
    sizes.append(("slots", slots * (2 * n_message + 3)))
    fields, at = {}, 0
    for name, size in sizes:
        fields[name] = slice(at, at + size)
        at += size
    return Layout(fields, slots, n_message, at)


class Observer:
    """Builds the agents' observation rows (module docstring) from the measurement and an
    inbox (``Simulation.inbox`` / ``initial_inbox``).

    Each row is gathered from one flat vector by an index built once: [pose | chained |
    time | desired | the links' blocks | the offsets | 0 | held messages | held age]
    (padding slots read the 0), so a step writes the parts and takes one gather. Where
    every link holds the messages of one tick (``Simulation.held_messages``: the paper's
    channel over a fixed graph), :meth:`observe_held` writes those (n_nodes, c) messages
    and their age once, and a second index reads each slot's sender and own message from
    them (its weight and mask stay as the last :meth:`observe` wrote them: constant).

    src, dst   (L,) the network's links, node indices (virtual agent 0 first when present)
    m, offset  the agents are nodes offset .. offset + m - 1
    dt         s per control tick (ages are reported in seconds)
    fixed      the link weights never change (a fixed graph without faults: a robot that
               leaves or a link that is down zeroes weights): masks are constant
    offsets    (m, 2) the offsets of the chained transform (58)/(62) (robots): an
               observation given no chained state computes it from the pose
    """

    def __init__(
        self,
        *,
        src: np.ndarray,
        dst: np.ndarray,
        m: int,
        offset: int,
        n: int,
        n_message: int,
        robots: bool,
        tracking: bool,
        formation: np.ndarray | None,
        dt: float,
        fixed: bool = False,
        offsets: np.ndarray | None = None,
    ):
        agent = np.asarray(dst) - offset
        n_links = agent.size
        slots = int(np.bincount(agent, minlength=m).max(initial=0))
        lay = self.layout = layout_of(
            robots=robots, n=n, tracking=tracking, slots=slots, n_message=n_message
        )
        k = lay.slot_width
        table = np.full((m, slots), -1, dtype=np.int64)  # link of each slot, -1 padding
        senders = np.full((m, slots), -1, dtype=np.int64)
        fill = np.zeros(m, dtype=np.int64)
        for li, j in enumerate(agent.tolist()):
            table[j, fill[j]] = li
            senders[j, fill[j]] = int(src[li]) + (1 - offset)  # node number as in files
            fill[j] += 1
        self.senders = senders
        self.m, self.c, self.dt, self.fixed = m, n_message, dt, fixed
        # the flat vector's parts
        sizes = {
            "pose": 3 * m if robots else 0,
            "chained": m * n,
            "time": 1,
            "desired": n if tracking else 0,
            "links": n_links * k,
            "offset": 2 * m if robots else 0,
            "zero": 1,
            "held": (offset + m) * n_message,
            "held_age": 1,
        }
        at, part = 0, {}
        for name, size in sizes.items():
            part[name] = slice(at, at + size)
            at += size
        flat = self._flat = np.zeros(at)
        if robots:
            flat[part["offset"]] = np.asarray(formation, dtype=float).ravel()
        self._links = flat[part["links"]].reshape(n_links, k)  # a view: written per step
        # pose and chained parts by rows (a component of every agent, contiguous): the
        # transform's ufuncs write them in place
        self._pose = flat[part["pose"]].reshape(3 if robots else 0, m)
        self._xy, self._th = self._pose[:2], self._pose[2:].reshape(-1)
        self._chained = flat[part["chained"]].reshape(n, m)
        self._to_chained = None if offsets is None else Transform58(offsets)
        self._time = part["time"].start  # scalars and the held messages by position
        self._desired = flat[part["desired"]]
        self._held = flat[part["held"]].reshape(offset + m, n_message)
        self._held_age = part["held_age"].start
        zero = part["zero"].start
        rows = np.arange(m)[:, None]
        index = np.empty((m, lay.dim), dtype=np.int64)
        f = lay.fields
        if robots:
            index[:, f["pose"]] = part["pose"].start + rows + m * np.arange(3)
            index[:, f["offset"]] = part["offset"].start + 2 * rows + np.arange(2)
        index[:, f["chained"]] = part["chained"].start + rows + m * np.arange(n)
        index[:, f["time"]] = part["time"].start
        if tracking:
            index[:, f["desired"]] = part["desired"].start + np.arange(n)
        block = part["links"].start + k * table[:, :, None] + np.arange(k)  # (m, D, k)
        block[table < 0] = zero
        index[:, f["slots"]] = block.reshape(m, -1)
        self._index = index
        # the same rows with each slot's messages read from the held ones (observe_held)
        c, held, age = n_message, part["held"].start, part["held_age"].start
        link = np.maximum(table, 0)[:, :, None]
        block[:, :, :c] = held + c * np.asarray(src)[link] + np.arange(c)
        block[:, :, c : 2 * c] = held + c * np.asarray(dst)[link] + np.arange(c)
        block[:, :, 2 * c + 1] = age
        block[table < 0] = zero
        self._index_held = index.copy()
        self._index_held[:, f["slots"]] = block.reshape(m, -1)
        # observe_held's compiled writes and gather (coopsim.envs.kernels.observe_held):
        # where its parts start in the flat vector, a pose of no rows for chained agents,
        # the chained rows of a pose transformed here
        self._at = np.array(  # in the order of kernels.POSE, CHAINED, HELD, TIME, AGE
            [part[k].start for k in ("pose", "chained", "held", "time", "held_age")]
        )
        self._no_pose = np.empty((0, 3))
        self._rows = np.empty((n, m))

    def observe(
        self,
        *,
        pose: np.ndarray | None,
        chained: np.ndarray | None,
        time: float,
        desired: np.ndarray | None,
        inbox: dict[str, np.ndarray],
        age_offset: int,
    ) -> np.ndarray:
        """(m, dim) rows. ``pose`` (m, 3) measured (robots), ``chained`` (m, n) (None: the
        transform of ``pose``, robots only), ``desired`` (n,) q^d(s) (tracking), ``inbox``
        what the links hold, ``age_offset`` ticks to add to its ages (1 after a tick: it
        was filled at the previous one)."""
        flat, c = self._flat, self.c
        self._write_own(pose, chained, time, desired)
        links = self._links
        if links.size:
            w = inbox["weight"]
            links[:, :c] = inbox["sender"]
            links[:, c : 2 * c] = inbox["own"]
            links[:, 2 * c] = w
            np.multiply(inbox["age"] + age_offset, self.dt, out=links[:, 2 * c + 1])
            on = w > 0
            links[:, 2 * c + 2] = on
            if not self.fixed:  # a link outside the active graph carries nothing
                links *= on[:, None]
        return flat[self._index]

    def observe_held(
        self,
        pose: np.ndarray | None,
        chained: np.ndarray | None,
        time: float,
        desired: np.ndarray | None,
        held: np.ndarray,
        age: int,
    ) -> np.ndarray:
        """:meth:`observe` where every link holds messages of one tick: ``held`` (n_nodes, c)
        those messages, ``age`` their age in ticks (``age_offset`` included). Only after an
        :meth:`observe` of the same (fixed) graph, whose weights and masks it keeps."""
        if pose is None:
            pose = self._no_pose
        if chained is not None:
            rows = chained.T
        else:  # robots: (58) of the pose, here
            rows = self._rows
            self._to_chained(rows, pose.T[:2], pose.T[2])
        if desired is not None:
            self._desired[...] = desired
        return kernels.observe_held(
            self._flat, self._index_held, pose, rows, held, self._at, time, age * self.dt
        )

    def _write_own(self, pose, chained, time, desired) -> None:
        """The agents' own parts of the flat vector: pose, chained state, clock, q^d."""
        if pose is not None:
            self._pose[...] = pose.T
            if chained is None:
                self._to_chained(self._chained, self._xy, self._th)
        if chained is not None:
            self._chained[...] = chained.T
        self._flat[self._time] = time
        if desired is not None:
            self._desired[...] = desired

    def relative(self, rows: np.ndarray) -> np.ndarray:
        """(..., m, c) r_j = sum over j's slots of weight (own - message): the relative
        information the laws use (coopsim.sim.comms), from observation rows (..., m, dim)."""
        c, d, k = self.c, self.layout.slots, self.layout.slot_width
        blocks = rows[..., self.layout.fields["slots"]].reshape(*rows.shape[:-1], d, k)
        w = blocks[..., 2 * c : 2 * c + 1]
        return (w * (blocks[..., c : 2 * c] - blocks[..., :c])).sum(axis=-2)
