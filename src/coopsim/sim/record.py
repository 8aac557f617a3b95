"""The trajectory record: arrays filled by the loop, saved as trajectory.npz.

Rows are control ticks of physical time: ``t`` (K+1,) physical time, ``s`` (K+1,) the
controller's clock (equal to t unless the run is time-governed), ``state`` (K+1, m, d)
plant state, ``q`` (K+1, m, n) chained state, ``u`` (K, m, 2) chained inputs of the law,
``cmd`` (K, m, 2) plant commands as applied (after the governor and the safety filter),
``lam`` (K,) the clock rate ds/dt, ``graph`` (K,) active graph index (-1 for a proximity
graph), ``age`` (K, m) age in ticks of the oldest message each agent used, plus per-step
plant extras (wheel torques and the like). A run that stops early keeps the rows it
completed. The arrays grow (doubling) when a governed run needs more ticks than first
allotted.
"""

from __future__ import annotations

import numpy as np


class Record:
    def __init__(self, steps: int, m: int, d: int, n: int, dt: float):
        self.dt = dt
        self.k = 0  # completed steps
        self._m, self._d, self._n = m, d, n
        self.capacity = 0
        self.state = np.zeros((0, m, d))
        self.q = np.zeros((0, m, n))
        self.s = np.zeros(0)
        self.u = np.zeros((0, m, 2))
        self.cmd = np.zeros((0, m, 2))
        self.lam = np.zeros(0)
        self.graph = np.zeros(0, dtype=np.int16)
        self.age = np.zeros((0, m), dtype=np.int32)
        self.extras: dict[str, np.ndarray] = {}
        self.reserve(steps)

    def reserve(self, steps: int) -> None:
        """Room for ``steps`` ticks (``steps`` + 1 states); existing rows are kept."""
        if steps <= self.capacity:
            return
        self.state = _grow(self.state, steps + 1, np.nan)
        self.q = _grow(self.q, steps + 1, np.nan)
        self.s = _grow(self.s, steps + 1, np.nan)
        self.u = _grow(self.u, steps, np.nan)
        self.cmd = _grow(self.cmd, steps, np.nan)
        self.lam = _grow(self.lam, steps, np.nan)
        self.graph = _grow(self.graph, steps, 0)
        self.age = _grow(self.age, steps, 0)
        self.extras = {k: _grow(v, steps, 0) for k, v in self.extras.items()}
        self.capacity = steps

    def log_step(self, k, state, q, s, u, cmd, lam, graph, age) -> None:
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

    def log_extras(self, k: int, extras: dict[str, np.ndarray]) -> None:
        for key, value in extras.items():
            arr = self.extras.get(key)
            if arr is None:
                arr = self.extras[key] = np.zeros(
                    (self.capacity, *np.shape(value)), np.asarray(value).dtype
                )
            arr[k] = value

    def log_final(self, k: int, state, q, s) -> None:
        if k > self.capacity:
            self.reserve(k)
        self.state[k] = state
        self.q[k] = q
        self.s[k] = s
        self.k = k

    def arrays(self) -> dict[str, np.ndarray]:
        """The completed part: ticks 0..k for states, 0..k-1 for per-step quantities."""
        k = self.k
        out = {
            "t": np.arange(k + 1) * self.dt,
            "s": self.s[: k + 1],
            "state": self.state[: k + 1],
            "q": self.q[: k + 1],
            "u": self.u[:k],
            "cmd": self.cmd[:k],
            "lam": self.lam[:k],
            "graph": self.graph[:k],
            "age": self.age[:k],
        }
        out.update({f"extra_{key}": v[:k] for key, v in self.extras.items()})
        return out


def _grow(arr: np.ndarray, rows: int, fill) -> np.ndarray:
    out = np.full((rows, *arr.shape[1:]), fill, dtype=arr.dtype)
    out[: len(arr)] = arr
    return out
