"""Robot faults in a MuJoCo model: a wheel stuck or at zero torque, a lower torque limit, a
slippery patch under a robot (docs/FAULTS.md). They change the model's parameters at the
fault's tick and put them back when it ends; nothing runs per physics step.

Both drives' wheel actuators give force = gain * input + b0 + b1 q + b2 w (MuJoCo's
``fixed`` gain, ``affine`` bias; w the wheel rate), clamped to ``forcerange``: the
velocity servo gain kv on the rate target with b2 = -kv, the torque drive gain 1 on its
activation with b2 = -kd (coopsim.physics.drive).

- stuck: gain 0 and bias 0 (the command no longer reaches the wheel) and the wheel
  hinge's viscous damping raised to ``STUCK_DAMPING``: a jammed gearbox. Joint damping,
  unlike an actuator's velocity bias, is integrated implicitly by ``implicitfast`` even
  where a force would be clamped, so the wheel stops within a physics step (a brake
  through the actuator, clamped to its 1.4 N m, chatters between the limits). 1 N m s/rad
  holds the wheel below ~0.2 rad/s against the tyre's grip (~0.2 N m on a Burger wheel),
  so the tyre skids; 10 N m s/rad locks it outright and tips a Burger at 0.22 m/s over;
- zero torque: gain 0, bias 0: the wheel spins freely (a cut motor lead);
- torque limit: forcerange +-value on the wheel(s);
- friction: the sliding friction of the robot's two tyres (the robot geoms' friction
  wins over the floor's by their priority, models/diffdrive/robot.xml).
"""

from __future__ import annotations

import numpy as np

from coopsim.physics import names
from coopsim.sim.faults import WHEEL_FREE, WHEEL_STUCK

STUCK_DAMPING = 1.0  # N m s/rad: the stuck wheel hinge's damping (integrated implicitly)


def tyre_geoms(model, m: int) -> np.ndarray:
    """(m, 2) ids of each robot's left and right tyre geoms (the collision ellipsoids)."""
    tyres = (names.LEFT_TYRE, names.RIGHT_TYRE)
    ids = [[model.geom(names.robot_name(j, t)).id for t in tyres] for j in range(1, m + 1)]
    return np.array(ids, dtype=np.intp)


class ModelFaults:
    """The robot faults of one run on its own MjModel (never one shared with other runs);
    the model's own values, read at construction, are what a fault's end restores.

    act  (m, 2) actuator ids of the robots' wheels (left, right)
    dof  (m, 2) dof (qvel) addresses of the wheel hinges (left, right)
    """

    def __init__(self, model, act: np.ndarray, dof: np.ndarray):
        self.model = model
        self.act = np.asarray(act)
        self.dof = np.asarray(dof)
        m = self.act.shape[0]
        self.tyres = tyre_geoms(model, m)
        self.gain0 = model.actuator_gainprm[self.act, 0].copy()  # (m, 2)
        self.bias0 = model.actuator_biasprm[self.act, :3].copy()  # (m, 2, 3)
        self.force0 = model.actuator_forcerange[self.act].copy()  # (m, 2, 2)
        self.friction0 = model.geom_friction[self.tyres, 0].copy()  # (m, 2)
        self.damping0 = model.dof_damping[self.dof].copy()  # (m, 2)
        self.applied = False  # the model differs from its own values

    def apply(self, wheel=None, torque=None, friction=None) -> None:
        """Set the faults from now on: ``wheel`` (m, 2) int codes (coopsim.sim.faults),
        ``torque`` (m, 2) N m (NaN: the model's), ``friction`` (m,) (NaN: the model's);
        None for none of a kind. Writes every wheel's parameters (a few numbers)."""
        if wheel is None and torque is None and friction is None and not self.applied:
            return
        gain, bias = self.gain0.copy(), self.bias0.copy()
        force = self.force0.copy()
        fric = self.friction0.copy()
        damping = self.damping0.copy()
        if wheel is not None:
            stuck, free = wheel == WHEEL_STUCK, wheel == WHEEL_FREE
            gain[stuck | free] = 0.0
            bias[stuck | free] = 0.0
            damping[stuck] = STUCK_DAMPING
        if torque is not None:
            limit = np.where(np.isnan(torque), np.inf, torque)
            force[..., 0] = np.maximum(force[..., 0], -limit)
            force[..., 1] = np.minimum(force[..., 1], limit)
        if friction is not None:
            fric = np.where(np.isnan(friction)[:, None], fric, friction[:, None])
        model = self.model
        model.actuator_gainprm[self.act, 0] = gain
        model.actuator_biasprm[self.act, :3] = bias
        model.actuator_forcerange[self.act] = force
        model.geom_friction[self.tyres, 0] = fric
        model.dof_damping[self.dof] = damping
        self.applied = wheel is not None or torque is not None or friction is not None
