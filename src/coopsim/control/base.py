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


def check_controller(controller, q0: np.ndarray, *, virtual: bool) -> None:
    """Check a user's controller up front (as Gymnasium's env_checker checks an env): the
    three methods and ``n_message`` exist, and called once at t = 0 on the initial chained
    states ``q0`` (m, n) (on a copy of the controller where it can be copied, so its own
    state is not advanced) they return finite arrays of the declared shapes. A ConfigError
    names the method and the shape expected."""
    import copy

    m = q0.shape[0]
    for name in ("message", "virtual_message", "control"):
        if not callable(getattr(controller, name, None)):
            raise ConfigError(
                f"controller.{name}",
                "is missing: a controller needs n_message, message(t, q), "
                "virtual_message(t) and control(t, q, r)",
                hint="see coopsim.control.base.Controller and docs/API.md",
            )
    n_msg = getattr(controller, "n_message", None)
    if isinstance(n_msg, bool) or not isinstance(n_msg, int | np.integer) or n_msg < 1:
        raise ConfigError(
            "controller.n_message", "must be an integer >= 1 (values each agent sends)", value=n_msg
        )
    try:
        probe = copy.deepcopy(controller)
    except Exception:  # an uncopyable controller is probed as it is
        probe = controller
    q = np.array(q0, dtype=float)
    shapes = (
        ("message", lambda: probe.message(0.0, q), (m, n_msg)),
        ("control", lambda: probe.control(0.0, q, np.zeros((m, n_msg))), (m, 2)),
    )
    for name, call, shape in shapes:
        _finite(name, check_output(name, call(), shape))
    v = probe.virtual_message(0.0)
    if virtual and v is None:
        raise ConfigError(
            "controller.virtual_message",
            "returned None, but the scenario has a virtual agent (virtual_agent): it must "
            f"return its broadcast, shape ({n_msg},)",
        )
    if v is not None:
        if not virtual:
            raise ConfigError(
                "controller.virtual_message",
                "returned a message, but the scenario has no virtual agent: return None",
            )
        _finite("virtual_message", check_output("virtual_message", v, (n_msg,)))


def _finite(method: str, arr: np.ndarray) -> None:
    if not np.isfinite(arr).all():
        raise ConfigError(
            f"controller.{method}",
            f"returned non-finite values at t = 0 (shape {arr.shape})",
            hint="check the controller's arithmetic on the initial states",
        )
