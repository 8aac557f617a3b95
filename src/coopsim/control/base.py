"""The controller interface the simulation loop drives (docs/ARCHITECTURE.md), and the
virtual agent's law the built-in controllers share.

A controller is a few array operations on (m, n) chained states. The loop calls, per
control tick t (in this order):

1. ``message(t, q)``: what each agent broadcasts, (m, n_message);
2. ``virtual_message(t)``: the virtual agent 0's broadcast, (n_message,), or None;
3. ``control(t, q, r)``: the inputs u = (u1, u2), (m, 2), from the agent's own state and
   the relative information r (m, n_message) delivered by the comms layer.

Write your own by implementing these three methods and ``n_message``; the loop checks
the shapes of what they return on the first tick (:func:`check_output`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

from coopsim.errors import ConfigError


class Controller(Protocol):
    n_message: int  # values each agent broadcasts

    def message(self, t: float, q: np.ndarray) -> np.ndarray: ...

    def virtual_message(self, t: float) -> np.ndarray | None: ...

    def control(self, t: float, q: np.ndarray, r: np.ndarray) -> np.ndarray: ...


def check_output(method: str, value, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as a float array of exactly ``shape``, or a ConfigError naming the method,
    the shape expected and the shape found."""
    arr = np.asarray(value, dtype=float)
    if arr.shape != shape:
        raise ConfigError(
            f"controller.{method}",
            f"returned an array of shape {arr.shape}; expected {shape}",
            hint="message -> (m, n_message), virtual_message -> (n_message,) or None, "
            "control -> (m, 2)",
        )
    return arr


@dataclass(frozen=True)
class VirtualLaw:
    """The virtual agent 0's law (it only sends; Assumption 2).

    kind ``fixed``: eqs. (19)-(20), q10 = -(beta/gamma) e^{-gamma t}, x20 = 0 (Theorems 2, 6);
    ``decaying``: eq. (25), q10 = q10_0 e^{-alpha10 t}, x20 = x20_0 e^{-alpha20 t} (Theorem 4);
    ``tracking``: eqs. (52)-(53), (z10, z20) = (0, 0) (Theorems 8, 10, 12).
    """

    kind: Literal["fixed", "decaying", "tracking"]
    alpha10: float | None = None  # 1/s
    alpha20: float | None = None  # 1/s
    q10_0: float | None = None
    x20_0: float = 0.0
