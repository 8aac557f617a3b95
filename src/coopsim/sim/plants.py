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

from coopsim.errors import ConfigError, DivergedError
from coopsim.model.chained import (
    chained_inputs,
    chained_rhs,
    poses_to_chained,
    rk4_step,
    robot_inputs,
    unicycle_arc_step,
)


class Plant:
    """B runs' physical states (a leading batch axis; B = 1 for a single run), advanced one
    control step at a time.

    Subclasses implement ``state`` and ``step``; the other hooks have defaults (as
    dm_control's ``Physics.check_divergence`` defaults to a no-op). ``step`` returns the
    runs (B,) bool whose plant failed its own health check in this step (a MuJoCo warning,
    a tipped robot), with the cause and robot of each in ``failures``; it never raises for
    them, so the other runs of a batch go on.
    """

    m: int
    B: int = 1

    def state(self) -> np.ndarray:
        """(B, m, d): what the controller measures (poses (x, y, theta) or chained q)."""
        raise NotImplementedError

    def true_state(self) -> np.ndarray:
        """(B, m, d) without measurement noise: what the record keeps. Default: state()."""
        return self.state()

    def step(self, cmd: np.ndarray, active: np.ndarray) -> np.ndarray | None:
        """Hold ``cmd`` (B, m, 2) for one control step in the ``active`` runs (B,) bool (the
        others stay where they are); the runs that failed, or None for none."""
        raise NotImplementedError

    @property
    def failures(self) -> dict[int, tuple[str, int | None]]:
        """run -> (cause, robot 1..m or None) of each run whose plant failed."""
        return {}

    def extras(self) -> dict[str, np.ndarray]:
        """Per-step quantities to record, (B, ...) each (wheel torques, saturation)."""
        return {}

    def describe(self, b: int = 0) -> dict:
        """Run b's plant parameters for the run summary. Default: none."""
        return {}

    def set_faults(self, state) -> None:
        """The sensor and robot faults from this tick on (a coopsim.sim.faults.FaultState,
        (B, ...) arrays; called at the fault ticks only). Default: a plant that has none
        to apply accepts a state without them and refuses one with them."""
        if state.has_sensor or state.has_physics:
            raise ConfigError(
                "faults",
                f"{type(self).__name__} applies no sensor or robot (wheel, torque, friction) "
                "faults",
            )


def measured(x: np.ndarray, state, rngs) -> np.ndarray:
    """x (B, m, d) as measured under the sensor faults of ``state`` (bias, then Gaussian
    noise drawn from each noisy run's own generator in ``rngs``, one (m, d) draw a call)."""
    out = x if state.bias is None else x + state.bias
    if state.noise is not None:
        out = out.copy() if out is x else out
        for b in np.flatnonzero(state.noise.any(axis=(1, 2))):
            out[b] += rngs[b].standard_normal(out.shape[1:]) * state.noise[b]
    return out


class KinematicPlant(Plant):
    """A kinematic plant advanced one control step at a time with the command held.

    ``advance(x, cmd, dt)`` is the step on (B, m, d) states: the exact arc for unicycles,
    RK4 for the chained form (1) of any order. Measurement is exact (``true_state`` is
    ``state``).
    """

    def __init__(self, advance, x0: np.ndarray, dt: float, rngs=None):
        self.advance = advance
        x = np.array(x0, dtype=float)
        self.x = x[None] if x.ndim == 2 else x
        self.B, self.m = self.x.shape[:2]
        self.dt = dt
        self.rngs = rngs  # one Generator per run: sensor-fault noise (coopsim.sim.faults)
        self._sensor = None  # the FaultState of sensor faults, or None

    def state(self) -> np.ndarray:
        if self._sensor is None:
            return self.x
        return measured(self.x, self._sensor, self.rngs)

    def true_state(self) -> np.ndarray:
        return self.x

    def set_faults(self, state) -> None:
        """Sensor faults (bias, noise) on ``state()``; no robot faults (dynamic only)."""
        if state.has_physics:
            raise ConfigError("faults", "wheel, torque and friction faults need dynamic mode")
        if state.noise is not None and self.rngs is None:
            raise ConfigError("faults", "sensor noise needs a Generator per run (rngs=...)")
        self._sensor = state if state.has_sensor else None

    def step(self, cmd: np.ndarray, active: np.ndarray) -> None:
        new = self.advance(self.x, cmd, self.dt)
        if active.all():
            self.x = new
        else:
            self.x = np.where(active[:, None, None], new, self.x)
        return None


class SingleRunPlant(Plant):
    """A plant of one run with the single-run interface ((m, d) states, ``step(cmd)``
    raising DivergedError: coopsim.physics.plant.DynamicPlant) seen as a batch of one."""

    def __init__(self, plant):
        self.plant = plant
        self.m, self.B = plant.m, 1
        self._failures: dict[int, tuple[str, int | None]] = {}

    def state(self) -> np.ndarray:
        return self.plant.state()[None]

    def true_state(self) -> np.ndarray:
        return self.plant.true_state()[None]

    def step(self, cmd: np.ndarray, active: np.ndarray) -> np.ndarray | None:
        if not active[0]:
            return None
        try:
            self.plant.step(cmd[0])
        except DivergedError as exc:
            self._failures[0] = (exc.cause, exc.robot)
            return np.ones(1, dtype=bool)
        return None

    @property
    def failures(self) -> dict[int, tuple[str, int | None]]:
        return self._failures

    def extras(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v)[None] for k, v in self.plant.extras().items()}

    def describe(self, b: int = 0) -> dict:
        return self.plant.describe()

    def set_faults(self, state) -> None:
        self.plant.set_faults(**state.robot_faults(0))

    def __getattr__(self, name: str):  # model, data, set_markers ... of the wrapped plant
        if name == "plant":
            raise AttributeError(name)
        return getattr(self.plant, name)


def kinematic_unicycle(poses0: np.ndarray, dt: float, rngs=None) -> KinematicPlant:
    """Robots (56), stepped exactly (an arc per control step); poses0 (B, m, 3) or (m, 3);
    ``rngs`` one Generator per run for sensor-fault noise."""
    return KinematicPlant(unicycle_arc_step, poses0, dt, rngs)


def kinematic_chained(q0: np.ndarray, dt: float, substeps: int = 4) -> KinematicPlant:
    """Chained agents (1), RK4 with ``substeps`` per control step; q0 (B, m, n) or (m, n)."""
    return KinematicPlant(lambda x, u, h: rk4_step(chained_rhs, x, u, h, substeps), q0, dt)


class UnicycleAgents:
    """Robots (56) seen as chained agents through (58) with formation offsets (m, 2), or
    (B, m, 2) per run of a batch; states (B, m, 3) or (m, 3)."""

    def __init__(self, offsets: np.ndarray):
        self.offsets = np.asarray(offsets, dtype=float)

    def to_chained(self, pose: np.ndarray) -> np.ndarray:
        return poses_to_chained(pose, self.offsets)

    def to_command(self, u: np.ndarray, q: np.ndarray) -> np.ndarray:
        """(v1, v2) = (u2 + q3 u1, -u1), the inverse of the input map in (58)."""
        return robot_inputs(u, q)

    def to_inputs(self, cmd: np.ndarray, q: np.ndarray) -> np.ndarray:
        """(u1, u2) = (-v2, v1 + q3 v2), the input map of (58)."""
        return chained_inputs(cmd, q)


class ChainedAgents:
    """Chained-form agents (1): the plant state is q itself."""

    def to_chained(self, state: np.ndarray) -> np.ndarray:
        return state

    def to_command(self, u: np.ndarray, q: np.ndarray) -> np.ndarray:
        return u

    def to_inputs(self, cmd: np.ndarray, q: np.ndarray) -> np.ndarray:
        return cmd
