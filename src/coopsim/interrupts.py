"""The signals that stop a command (SIGINT, SIGTERM), counted as they arrive.

coopsim.cli's handlers count each one before raising its KeyboardInterrupt. An extension
can swallow that interrupt and raise an error of its own in its place (pybind11 does, when
a Ctrl-C arrives while MuJoCo's bindings convert an argument: "incompatible function
arguments"). Code that keeps partial results on Ctrl-C (coopsim.sim.loop, coopsim.cli)
compares :data:`received` before and after, and treats such an error as the interrupt it
replaced. Only signals handled by coopsim.cli are counted: in a Python session, where
Ctrl-C is Python's own, an error stays an error.
"""

from __future__ import annotations

received = 0  # signals counted since the process started


def note() -> None:
    """Count one signal (called by the handlers, before they raise)."""
    global received
    received += 1
