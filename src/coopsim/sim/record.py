"""The trajectory record of B runs: arrays filled by the loop, one tick per row.

Rows are control ticks of physical time, then runs: ``state`` (K+1, B, m, d) plant state,
``q`` (K+1, B, m, n) chained state, ``s`` (K+1, B) the controller's clock (equal to the
physical time unless the run is time-governed), ``u`` (K, B, m, 2) chained inputs of the
law, ``cmd`` (K, B, m, 2) plant commands as applied (after the governor and the safety
filter), ``lam`` (K, B) the clock rate ds/dt, ``graph`` (K, B) active graph index (-1 for a
proximity graph), ``age`` (K, B, m) age in ticks of the oldest message each agent used,
plus per-step plant extras (wheel torques and the like); with faults, ``working``
(K+1, B, m) bool, the robots working at each tick (not stopped, in the network, both
wheels sound: coopsim.sim.faults), its last row that of the last tick. Each run has its
own last tick
``end[b]`` (a run stops when its clock reaches its duration, or when it diverges):
:meth:`arrays` gives run b's rows 0..end[b], as trajectory.npz holds them. The arrays grow
(doubling) when a governed run needs more ticks than first allotted.
"""

from __future__ import annotations

import numpy as np


class Record:
    def __init__(self, steps: int, B: int, m: int, d: int, n: int, dt: float):
        self.dt = dt
        self.B = B
        self.end = np.zeros(B, dtype=np.int64)  # completed steps of each run
        self.rows = 1  # state rows written (row 0, the initial state, by the loop)
        self.capacity = 0
        self.state = np.zeros((0, B, m, d))
        self.q = np.zeros((0, B, m, n))
        self.s = np.zeros((0, B))
        self.u = np.zeros((0, B, m, 2))
        self.cmd = np.zeros((0, B, m, 2))
        self.lam = np.zeros((0, B))
        self.graph = np.zeros((0, B), dtype=np.int16)
        self.age = np.zeros((0, B, m), dtype=np.int32)
        self.extras: dict[str, np.ndarray] = {}
        self.working: np.ndarray | None = None  # (K+1, B, m) bool, with faults only
        self.reserve(steps)

    def track_working(self, runs: np.ndarray) -> None:
        """Keep ``working`` (faults): every robot working until the loop says otherwise;
        ``runs`` (B,) bool, the runs with faults, whose arrays hold it."""
        if self.working is None:
            self.working = np.ones((self.capacity + 1, *self.state.shape[1:3]), dtype=bool)
        self._working_runs = np.asarray(runs, dtype=bool)

    def reserve(self, steps: int) -> None:
        """Room for ``steps`` ticks (``steps`` + 1 states); existing rows are kept."""
        if steps <= self.capacity:
            return
        self.state = _grow(self.state, steps + 1)
        self.q = _grow(self.q, steps + 1)
        self.s = _grow(self.s, steps + 1)
        self.u = _grow(self.u, steps)
        self.cmd = _grow(self.cmd, steps)
        self.lam = _grow(self.lam, steps)
        self.graph = _grow(self.graph, steps)
        self.age = _grow(self.age, steps)
        self.extras = {k: _grow(v, steps) for k, v in self.extras.items()}
        if self.working is not None:
            self.working = _grow(self.working, steps + 1)
        self.capacity = steps

    def log_step(self, k, state, q, s, u, cmd, lam, graph, age) -> None:
        """Tick k of every run (the loop logs frozen runs too; their rows past ``end`` are
        not part of their arrays). ``rows`` counts the state rows written so far."""
        if k >= self.capacity:
            self.reserve(max(2 * self.capacity, k + 1))
        self.state[k] = state
        self.q[k] = q
        self.s[k] = s
        self.u[k] = u
        self.cmd[k] = cmd
        self.lam[k] = lam
        self.graph[k] = graph
        self.age[k] = age
        self.rows = max(self.rows, k + 1)

    def log_extras(self, k: int, extras: dict[str, np.ndarray]) -> None:
        for key, value in extras.items():
            arr = self.extras.get(key)
            if arr is None:
                arr = self.extras[key] = np.zeros(
                    (self.capacity, *np.shape(value)), np.asarray(value).dtype
                )
            arr[k] = value

    def log_state(self, k: int, runs: np.ndarray, state, q, s) -> None:
        """The state of ``runs`` (B,) bool after their last tick, k (their final row)."""
        if k > self.capacity:
            self.reserve(k)
        self.rows = max(self.rows, k + 1)
        self.state[k, runs] = state[runs]
        self.q[k, runs] = q[runs]
        self.s[k, runs] = s[runs]

    def arrays(self, b: int = 0) -> dict[str, np.ndarray]:
        """Run b's completed part: ticks 0..end[b] for states, 0..end[b]-1 per step."""
        k = int(self.end[b])
        out = {
            "t": np.arange(k + 1) * self.dt,
            "s": self.s[: k + 1, b],
            "state": self.state[: k + 1, b],
            "q": self.q[: k + 1, b],
            "u": self.u[:k, b],
            "cmd": self.cmd[:k, b],
            "lam": self.lam[:k, b],
            "graph": self.graph[:k, b],
            "age": self.age[:k, b],
        }
        out.update({f"extra_{key}": v[:k, b] for key, v in self.extras.items()})
        if self.working is not None and self._working_runs[b]:
            out["working"] = self.working[: k + 1, b]
        return out


def _grow(arr: np.ndarray, rows: int) -> np.ndarray:
    """``arr`` with room for ``rows`` rows; the new rows are unwritten (np.empty: memory is
    touched only when the loop writes a tick).

    numpy asks the kernel for transparent huge pages on arrays above 4 MB; where THP is
    in madvise mode with direct compaction (this project's VMs), each first touch of such
    an array then compacts memory: a (1001, 256, 5, 3) record took 0.5 s to fill instead
    of 0.04 s. The record is written a row at a time, so small pages lose nothing."""
    with small_pages():
        out = np.empty((rows, *arr.shape[1:]), dtype=arr.dtype)
    out[: len(arr)] = arr
    return out


class small_pages:
    """Within the block, numpy does not madvise new large arrays for huge pages."""

    try:  # numpy >= 2
        from numpy._core import multiarray as _set
    except ImportError:  # numpy 1.x
        from numpy.core import multiarray as _set

    def __enter__(self):
        ma = self._set
        self._prev = ma._get_madvise_hugepage() if hasattr(ma, "_get_madvise_hugepage") else None
        if self._prev is not None:
            ma._set_madvise_hugepage(False)

    def __exit__(self, *exc):
        if self._prev is not None:
            self._set._set_madvise_hugepage(self._prev)
