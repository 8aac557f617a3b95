"""The plant interface, the kinematic plants, and the agent models that connect a plant
to the chained form.

A *plant* holds the physical state and advances it one control step under a held
command (zero-order hold, docs/ARCHITECTURE.md). :class:`Plant` is the interface with
its default hooks; the MuJoCo plant (:class:`coopsim.physics.plant.DynamicPlant`)
implements it too and takes the kinematic unicycle's place in dynamic mode.

An *agent model* maps the plant's state to the chained form (1) the controllers work
in, and the controllers' inputs (u1, u2) back to the plant's command:

- :class:`UnicycleAgents`: wheeled robots (56) through (58), or (62) when the offsets
  are centroid-relative; command (v1, v2) = (speed, turn rate).
- :class:`ChainedAgents`: chained-form agents (1) directly; command = (u1, u2).
"""

from __future__ import annotations

import numpy as np

from coopsim.model.chained import (
    chained_rhs,
    poses_to_chained,
    rk4_step,
    robot_inputs,
    unicycle_arc_step,
)


class Plant:
    """m agents' physical state, advanced one control step at a time.

    Subclasses implement ``state`` and ``step``; the other hooks have defaults (as
    dm_control's ``Physics.check_divergence`` defaults to a no-op). A plant raises
    :class:`coopsim.errors.DivergedError` from ``step`` when its own health fails.
    """

    m: int

    def state(self) -> np.ndarray:
        """(m, d): what the controller measures (poses (x, y, theta) or chained q)."""
        raise NotImplementedError

    def true_state(self) -> np.ndarray:
        """(m, d) without measurement noise: what the record keeps. Default: ``state()``."""
        return self.state()

    def step(self, cmd: np.ndarray) -> None:
        """Hold ``cmd`` (m, 2) for one control step."""
        raise NotImplementedError

    def extras(self) -> dict[str, np.ndarray]:
        """Per-step quantities to record (wheel torques, saturation). Default: none."""
        return {}

    def describe(self) -> dict:
        """The plant's parameters for the run summary. Default: none."""
        return {}


class KinematicPlant(Plant):
    """A kinematic plant advanced one control step at a time with the command held.

    ``advance(x, cmd, dt)`` is the step: the exact arc for unicycles, RK4 for the
    chained form (1) of any order. Measurement is exact (``true_state`` is ``state``).
    """

    def __init__(self, advance, x0: np.ndarray, dt: float):
        self.advance = advance
        self.x = np.array(x0, dtype=float)
        self.m = self.x.shape[0]
        self.dt = dt

    def state(self) -> np.ndarray:
        return self.x

    def step(self, cmd: np.ndarray) -> None:
        self.x = self.advance(self.x, cmd, self.dt)


def kinematic_unicycle(poses0: np.ndarray, dt: float) -> KinematicPlant:
    """Robots (56), stepped exactly (an arc per control step)."""
    return KinematicPlant(unicycle_arc_step, poses0, dt)


def kinematic_chained(q0: np.ndarray, dt: float, substeps: int = 4) -> KinematicPlant:
    """Chained agents (1), RK4 with ``substeps`` per control step."""
    return KinematicPlant(lambda x, u, h: rk4_step(chained_rhs, x, u, h, substeps), q0, dt)


class UnicycleAgents:
    """Robots (56) seen as chained agents through (58) with formation offsets (m, 2)."""

    def __init__(self, offsets: np.ndarray):
        self.offsets = np.asarray(offsets, dtype=float)

    def to_chained(self, pose: np.ndarray) -> np.ndarray:
        return poses_to_chained(pose, self.offsets)

    def to_command(self, u: np.ndarray, q: np.ndarray) -> np.ndarray:
        """(v1, v2) = (u2 + q3 u1, -u1), the inverse of the input map in (58)."""
        return robot_inputs(u, q)


class ChainedAgents:
    """Chained-form agents (1): the plant state is q itself."""

    def to_chained(self, state: np.ndarray) -> np.ndarray:
        return state

    def to_command(self, u: np.ndarray, q: np.ndarray) -> np.ndarray:
        return u
