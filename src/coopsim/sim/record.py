"""The trajectory record: preallocated arrays filled by the loop, saved as trajectory.npz.

Rows are control ticks: ``t`` (K+1,), ``state`` (K+1, m, d) plant state, ``q`` (K+1, m, n)
chained state, ``u`` (K, m, 2) chained inputs, ``cmd`` (K, m, 2) plant commands,
``graph`` (K,) active graph index (-1 for a proximity graph), ``age`` (K, m) age in
ticks of the oldest message each agent used, plus per-step plant extras (wheel torques
and the like). A run that stops early keeps the rows it completed.
"""

from __future__ import annotations

import numpy as np


class Record:
    def __init__(self, steps: int, m: int, d: int, n: int, dt: float):
        self.dt = dt
        self.k = 0  # completed steps
        self.t = np.arange(steps + 1) * dt
        self.state = np.full((steps + 1, m, d), np.nan)
        self.q = np.full((steps + 1, m, n), np.nan)
        self.u = np.full((steps, m, 2), np.nan)
        self.cmd = np.full((steps, m, 2), np.nan)
        self.graph = np.zeros(steps, dtype=np.int16)
        self.age = np.zeros((steps, m), dtype=np.int32)
        self.extras: dict[str, np.ndarray] = {}

    def log_step(self, k, state, q, u, cmd, graph, age) -> None:
        self.state[k] = state
        self.q[k] = q
        self.u[k] = u
        self.cmd[k] = cmd
        self.graph[k] = graph
        self.age[k] = age

    def log_extras(self, k: int, extras: dict[str, np.ndarray]) -> None:
        for key, value in extras.items():
            arr = self.extras.get(key)
            if arr is None:
                arr = self.extras[key] = np.zeros(
                    (len(self.u), *np.shape(value)), np.asarray(value).dtype
                )
            arr[k] = value

    def log_final(self, k: int, state, q) -> None:
        self.state[k] = state
        self.q[k] = q
        self.k = k

    def arrays(self) -> dict[str, np.ndarray]:
        """The completed part: ticks 0..k for states, 0..k-1 for per-step quantities."""
        k = self.k
        out = {
            "t": self.t[: k + 1],
            "state": self.state[: k + 1],
            "q": self.q[: k + 1],
            "u": self.u[:k],
            "cmd": self.cmd[:k],
            "graph": self.graph[:k],
            "age": self.age[:k],
        }
        out.update({f"extra_{key}": v[:k] for key, v in self.extras.items()})
        return out
