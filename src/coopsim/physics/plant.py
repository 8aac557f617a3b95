"""The dynamic plant: m differential-drive robots on MuJoCo, behind the Plant interface.

Time model (docs/ARCHITECTURE.md): ``step(v)`` holds the command for one control step
and runs ``control_step / physics_step`` MuJoCo steps in a single ``mj_step(nstep=k)``
call. The wheel loop runs inside MuJoCo (see Drive below), so no Python runs per physics
step.

Units. The controller works in scenario units; MuJoCo in metres. The closed loop of the
paper is equivariant under a scaling of positions by s: with x, y -> s x, s y the chained
state maps as q1 -> q1, q2 -> s q2, q3 -> s q3 and the inputs as v1 -> s v1, v2 -> v2
(eqs. (56), (58)). So a scenario written in the paper's units (speeds up to ~50 units/s)
runs at a physical size by choosing ``scale`` = metres per unit; the plant converts at its
boundary: ``state()`` returns x, y / scale, ``step`` multiplies v1 by scale. Headings and
turn rates are never scaled. Note that the turn rate is bounded by the robot itself
(2 r w_max / track = 2.75 rad/s for the default robot), whatever the scale.

Heading. ``state()[:, 2]`` is unwrapped: it changes continuously through +-pi (the previous
heading plus the wrapped change over the step), because q1 = -theta (eq. (58)) converges
to values outside (-pi, pi]. Steps must be short enough that a robot turns less than pi
per control step (true for any physical turn rate and control step below ~1 s).

Health. After every control step: MuJoCo's warning counters (any new BADQACC, BADQVEL,
BADQPOS, CONTACTFULL, ... count; MuJoCo would otherwise reset the state and go on), the
finiteness of qpos/qvel, and runaway robots (axle below the floor or high above it, or
tipped: chassis up-axis z-component < 0.5) raise :class:`DivergedError`.

Drive (``drive=``, :mod:`coopsim.physics.drive`): ``velocity_servo``, MuJoCo velocity
actuators torque = kv (w_ref - w) clamped to the torque limit, w_ref the held wheel-rate
target; or ``torque``, the model-based law tau = M_w dw_r/dt + c(w_r) + kd (w_r - w) on
a first-order-hold reference w_r (a ramp from the last target to the new one over the
step), run by MuJoCo ``general`` actuators with an integrator activation on a recompiled
copy of the world's model. Either way the plant writes the actuators' inputs once per
control step and MuJoCo runs the wheel loop. Both drives on the paper scenarios:
models/diffdrive/README.md, "The torque drive".

Saturation in ``extras()``: the wheel loop runs inside MuJoCo, so ``torque_saturated`` is
counted at the two instants the plant sees: the torque the drive asks for in the first
physics step of the control step (before MuJoCo's clamp) and the actuator force at its
end. Between them the wheel-rate error of either drive decays (its model), so the count
misses only a saturation that starts and ends inside one step. ``speed_saturated`` says
the wheel-rate target exceeded the wheel speed limit (and was clamped to it).
"""

from __future__ import annotations

import copy
import math

import mujoco
import numpy as np

from coopsim.errors import ConfigError, DivergedError
from coopsim.physics.drive import TorqueLaw, check_drive, torque_model, wheel_dynamics
from coopsim.physics.robot import RobotParams
from coopsim.physics.world import World
from coopsim.sim.plants import Plant

TIPPED_UP_Z = 0.5  # chassis up-axis z-component below this: tipped over
FLY_HEIGHT = 0.5  # m above the axle height: the robot has left the floor
_TWO_PI = 2.0 * math.pi
TILT_MAX = (1.0 - TIPPED_UP_Z) / 2.0  # on x^2 + y^2 of the chassis quaternion


def check_divisible(control_step: float, physics_step: float) -> int:
    """Number of physics steps per control step; ConfigError unless it is an integer."""
    for field, value in (("control_step", control_step), ("physics.timestep", physics_step)):
        if isinstance(value, bool) or not isinstance(value, int | float) or not value > 0:
            raise ConfigError(field, "must be a positive number of seconds", value=value)
    ratio = control_step / physics_step
    k = round(ratio)
    if k < 1 or abs(k * physics_step - control_step) > 1e-9 * control_step:
        divisors = [control_step / n for n in range(max(1, math.ceil(ratio)), 1000)]
        nice = [d for d in divisors if abs(round(d, 6) - d) < 1e-12][:2]
        suggestion = " or ".join(f"{d:g}" for d in nice) or f"{control_step / 10:g}"
        raise ConfigError(
            "physics.timestep",
            f"physics.timestep={physics_step:g} does not divide control_step={control_step:g}",
            hint=f"choose a divisor such as {suggestion}",
        )
    return k


class DynamicPlant(Plant):
    """m robots in MuJoCo. ``state()`` -> (m, 3) poses, ``step(v)`` with v = (v1, v2).

    world         from :func:`coopsim.physics.world.build_world`; the plant works on its
                  own copy of the model, so one world can back several plants.
    control_step  s, the controller's period (the command is held over it).
    physics_step  s, MuJoCo's timestep; must divide control_step.
    params        the robot parameters; must be those the world was built with
                  (default: ``world.params``).
    pose_noise_std  Gaussian measurement noise of ``state()``: a scalar (scenario units
                  for x, y and rad for theta) or a pair (position std, heading std).
    rng           numpy Generator for the noise (required when the noise is nonzero).
    drive         ``velocity_servo`` (default) or ``torque``, the wheel drive
                  (:mod:`coopsim.physics.drive`); the torque drive's feedback bandwidth
                  is ``params.wheel_bandwidth``.
    """

    def __init__(
        self,
        world: World,
        control_step: float,
        physics_step: float | None = None,
        params: RobotParams | None = None,
        pose_noise_std: float | tuple[float, float] = 0.0,
        rng: np.random.Generator | None = None,
        *,
        drive: str = "velocity_servo",
    ):
        self.drive = check_drive(drive)
        if physics_step is None:
            physics_step = float(world.model.opt.timestep)
        self._nsub = check_divisible(control_step, physics_step)
        if params is not None and params != world.params:
            raise ConfigError(
                "robot", "differs from the parameters the world was built with",
                hint="build the world with these RobotParams (build_world(..., params))",
            )  # fmt: skip
        self.params = p = world.params
        self.control_step = float(control_step)
        self.physics_step = float(physics_step)
        self.scale = float(world.scale)
        self.m = world.m
        self.handles = h = world.handles
        self._noise, self._rng = check_noise(pose_noise_std, rng)
        self._fault_rng = rng  # sensor-fault noise (set_faults), the same stream
        self._bias = self._fault_noise = None  # (m, 3) sensor faults, or None
        self._model_faults = None  # coopsim.physics.faults.ModelFaults, once needed

        self.model = copy.deepcopy(world.model)
        self.model.opt.timestep = self.physics_step
        self.data = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, self.data)
        # The wheel-space model (both drives: describe() reports the loop's bandwidth).
        self.wheels = wheel_dynamics(self.model, self.data, h)

        # Index arrays and constants for the hot loop.
        self._free_q = h.free_qpos[:, None] + np.arange(7)  # (m, 7)
        self._free_v = h.free_qvel[:, None] + np.arange(3)  # (m, 3) linear velocity
        self._wheel_v = np.stack([h.left_qvel, h.right_qvel], axis=1)  # (m, 2)
        self._act = np.stack([h.left_act, h.right_act], axis=1)  # (m, 2)
        # build_world orders the actuators robot1 left, right, robot2 left, ...: then the
        # (m, 2) inputs below are views of data.ctrl (and data.act), else copied in actuate().
        self._direct = np.array_equal(self._act.ravel(), np.arange(2 * self.m))
        self._law = None
        if self.drive == "torque":
            self._setup_torque(world)
        elif self._direct:
            # Wheel-rate targets (m, 2), rad/s, unclipped: MuJoCo clamps them to the
            # actuator ctrlrange (= +-wheel_speed_limit).
            self._targets = self.data.ctrl[: 2 * self.m].reshape(self.m, 2)
        else:
            self._targets = np.zeros((self.m, 2))
        self._w_start = self.data.qvel[self._wheel_v]  # wheel rates when the step began
        r, half_track = p.wheel_radius, p.track / 2
        # Inverse kinematics: (w_L, w_R) = v1 * _ik_v1 + v2 * _ik_v2, i.e.
        # w = (v1 scale -+ v2 track/2) / r, v1 in scenario units/s.
        self._ik_v1 = np.array([self.scale / r, self.scale / r])
        self._ik_v2 = np.array([-half_track / r, half_track / r])
        self._inv_scale = 1.0 / self.scale
        self._limit = p.wheel_speed_limit
        self._z_lo, self._z_hi = -p.wheel_radius, p.wheel_radius + FLY_HEIGHT
        self._warnings = self.data.warning.number  # a view into mjData
        self._steps = 0

        self._pose = np.zeros((self.m, 3))
        theta0 = world.initial_poses[:, 2]  # unwrap relative to the given headings
        self._pose[:, 2] = theta0
        if self._warnings.any():
            self._raise_warning()
        self._update_pose()
        self._check_health()

    @property
    def time(self) -> float:
        """Simulated time in s (counted in control steps, so exact multiples of dt)."""
        return self._steps * self.control_step

    def state(self) -> np.ndarray:
        """(m, 3) poses: axle-midpoint x, y in scenario units, unwrapped heading in rad;
        with the pose noise, then the sensor faults' bias and noise (set_faults)."""
        if self._noise is None:
            out = self._pose.copy()
        else:
            out = self._pose + self._rng.normal(0.0, self._noise, size=(self.m, 3))
        if self._bias is not None:
            out += self._bias
        if self._fault_noise is not None:
            out += self._fault_rng.standard_normal((self.m, 3)) * self._fault_noise
        return out

    def set_faults(self, bias=None, noise=None, wheel=None, torque=None, friction=None):
        """The faults from now on (coopsim.sim.faults; None: none of that kind): sensor
        ``bias`` and ``noise`` std (m, 3) on ``state()``; ``wheel`` (m, 2) codes, ``torque``
        (m, 2) N m, ``friction`` (m,) in the model (coopsim.physics.faults). The plant's
        model is its own copy: changing it touches no other plant."""
        self._bias = bias
        self._fault_noise = noise if noise is not None and noise.any() else None
        if self._fault_noise is not None and not isinstance(self._fault_rng, np.random.Generator):
            raise ConfigError("faults", "sensor noise needs a numpy Generator (rng=...)")
        if self._model_faults is None:
            if wheel is None and torque is None and friction is None:
                return
            from coopsim.physics.faults import ModelFaults

            self._model_faults = ModelFaults(self.model, self._act, self._wheel_v)
        self._model_faults.apply(wheel, torque, friction)

    def true_state(self) -> np.ndarray:
        """(m, 3) poses without measurement noise (what the record keeps)."""
        return self._pose.copy()

    def step(self, cmd) -> None:
        """Hold ``cmd`` (m, 2) = (v1 [units/s], v2 [rad/s]) for one control step."""
        self.actuate(cmd)
        mujoco.mj_step(self.model, self.data, nstep=self._nsub)
        self._steps += 1
        if self._warnings.any():  # before the pose: MuJoCo has reset the state
            self._raise_warning()
        self._update_pose()
        self._check_health()

    def actuate(self, cmd) -> None:
        """Write the drive's actuator inputs for holding ``cmd`` over the next control
        step, without stepping. ``step`` is this, then ``control_step / physics_step``
        MuJoCo steps and the health checks; tests call it to watch the physics steps."""
        cmd = np.asarray(cmd, dtype=float)
        if cmd.shape != (self.m, 2):
            raise ValueError(f"command must have shape ({self.m}, 2), got {cmd.shape}")
        # Elementwise rather than a 2x2 matmul: after mj_step evicts the caches, BLAS and
        # the bigger numpy kernels cost several us each; multiply/add stay cheap.
        targets = np.multiply(cmd[:, :1], self._ik_v1, out=self._targets)
        targets += cmd[:, 1:] * self._ik_v2
        self._w_start = self.data.qvel[self._wheel_v]
        if self._law is not None:
            self._torque_inputs(targets)
        elif not self._direct:
            self.data.ctrl[self._act] = targets

    def describe(self) -> dict:
        """The drive's parameters and the wheel loop's bandwidth, for the run summary.

        The inertia each wheel sees when the robot rolls straight is I = e^T M_w e / 2,
        e = (1, 1), M_w the wheel-space inertia (:class:`coopsim.physics.drive.
        WheelDynamics`, robot 1, at the start); in rotation (spinning in place) the
        reflected inertia is smaller and the loop faster. Velocity servo: bandwidth kv / I,
        time constant I / kv. Torque drive: the feedback gain kd = I * wheel_bandwidth, so
        the bandwidth is kd / I = wheel_bandwidth; with its feedforward the wheel follows
        the reference ramp whatever the feedback's bandwidth (its lag is dt / 2).
        """
        kd = None if self._law is None else float(self._law.kd[0, 0])
        return describe_drive(
            self.params, self.wheels, kd, self.control_step, self.physics_step, self._nsub,
            self.scale,
        )  # fmt: skip

    def extras(self) -> dict[str, np.ndarray]:
        """Per-robot quantities of the step just taken (fresh arrays).

        wheel_torque (m, 2) N m and wheel_speed (m, 2) rad/s at the end of the step, left
        then right; torque_saturated (m, 2): the torque the drive asked for in the step's
        first physics step (velocity servo kv (w_ref - w); torque drive tau_ff + kd
        (w_r - w)) was beyond the torque limit, or the actuator force at the end of the
        step is at the limit (the module docstring says what this misses);
        speed_saturated (m, 2): the wheel-rate target exceeded the speed limit and was
        clamped to it; lateral_slip (m,): sideways speed of the axle midpoint in the
        chassis frame, m/s (zero for rolling without slip, the nonholonomic constraint of
        eq. (56)).
        """
        d = self.data
        torque = d.actuator_force[self._act]
        q, sq = self._q, self._sq
        # chassis y axis in the world: Yx = 2 (x y - w z), Yy = 1 - 2 (x^2 + z^2)
        left_x = 2.0 * (q[:, 4] * q[:, 5] - q[:, 3] * q[:, 6])
        left_y = 1.0 - 2.0 * (sq[:, 1] + sq[:, 3])
        vel = d.qvel[self._free_v]
        limit = self.params.torque_limit
        if self._law is None:
            w_ref = np.maximum(np.minimum(self._targets, self._limit), -self._limit)
            demand = self.params.wheel_kv * (w_ref - self._w_start)
        else:
            demand = self._law.demand(self._act_start, self._ctrl_in, self._w_start)
        return {
            "wheel_torque": torque,
            "wheel_speed": d.qvel[self._wheel_v],
            "torque_saturated": (np.abs(demand) >= limit) | (np.abs(torque) >= limit * (1 - 1e-9)),
            "speed_saturated": np.abs(self._targets) > self._limit,
            "lateral_slip": vel[:, 0] * left_x + vel[:, 1] * left_y,
        }

    def set_markers(self, poses) -> None:
        """Move the ghost markers to ``poses`` (m, 3) in scenario units (visual only)."""
        mocap = self.handles.ghost_mocap
        if mocap is None:
            raise ConfigError("markers", "this world was built without markers")
        poses = np.asarray(poses, dtype=float)
        self.data.mocap_pos[mocap, :2] = poses[:, :2] * self.scale
        half = poses[:, 2] / 2
        self.data.mocap_quat[mocap] = np.stack(
            [np.cos(half), np.zeros_like(half), np.zeros_like(half), np.sin(half)], axis=1
        )

    # -- internals ---------------------------------------------------------------------

    def _setup_torque(self, world: World) -> None:
        """Recompile the model with the torque law's actuators (drive.torque_model); the
        wheel-space model is read again from it, and kd written into it."""
        p, m = self.params, self.m
        self.model = torque_model(world.xml, self.handles, limit=p.torque_limit)
        self.model.opt.timestep = self.physics_step
        self.data = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, self.data)
        self.wheels = wheel_dynamics(self.model, self.data, self.handles)
        kd = self.wheels.translation_inertia * p.wheel_bandwidth
        self.model.actuator_biasprm[self._act, 2] = -kd[:, None]
        self._targets = np.zeros((m, 2))
        actadr = self.model.actuator_actadr[self._act]
        self._act_adr = actadr
        if self._direct and np.array_equal(actadr.ravel(), np.arange(2 * m)):
            self._ctrl_in = self.data.ctrl[: 2 * m].reshape(m, 2)
            self._act_in = self.data.act[: 2 * m].reshape(m, 2)
            self._views = True
        else:
            self._ctrl_in, self._act_in = np.zeros((m, 2)), np.zeros((m, 2))
            self._views = False
        w0 = self.data.qvel[self._wheel_v]
        self._law = TorqueLaw(
            self.wheels, kd, self.control_step, self.physics_step, p.wheel_speed_limit, w0
        )
        self._law.reference(w0, self._act_in, self._ctrl_in)  # hold the start: no torque
        self._act_start = self._act_in.copy()
        self._flush_torque_inputs()

    def _torque_inputs(self, targets: np.ndarray) -> None:
        """The torque law's actuator inputs for the next step, from the wheel targets."""
        w_new = self._law.reference(targets, self._act_in, self._ctrl_in)
        if not math.isfinite(w_new.sum()):  # NaN survives the clamp (inf does not)
            self._diverged("non-finite wheel command", ~np.isfinite(w_new).all(axis=1))
        # the activation as the step starts: _act_in may be a view MuJoCo integrates
        self._act_start = self._act_in.copy()
        self._flush_torque_inputs()

    def _flush_torque_inputs(self) -> None:
        if not self._views:
            self.data.ctrl[self._act] = self._ctrl_in
            self.data.act[self._act_adr] = self._act_in

    def _update_pose(self) -> None:
        """Pose from the free joint: x, y / scale and the unwrapped heading.

        The heading is the angle of the chassis x axis projected on the floor, from the
        quaternion (w, x, y, z): atan2(Xy, Xx) with Xy/2 = x y + w z and
        Xx/2 = 1/2 - (y^2 + z^2). Plain multiply/add on purpose (see step()).
        """
        q = self._q = self.data.qpos[self._free_q]
        np.multiply(q[:, :2], self._inv_scale, out=self._pose[:, :2])
        sq = self._sq = q[:, 3:] * q[:, 3:]  # w^2, x^2, y^2, z^2
        half_xx = 0.5 - (sq[:, 2] + sq[:, 3])
        half_xy = q[:, 4] * q[:, 5] + q[:, 3] * q[:, 6]
        theta = self._pose[:, 2]
        # Unwrap: add the change since the last step, wrapped into [-pi, pi).
        change = np.arctan2(half_xy, half_xx) - theta
        change += math.pi
        theta += np.remainder(change, _TWO_PI, out=change) - math.pi

    def _check_health(self) -> None:
        """Finite state and no runaway robot (the warning counters are checked first)."""
        d = self.data
        if not math.isfinite(d.qpos.sum() + d.qvel.sum()):
            bad = ~np.isfinite(d.qpos[self._free_q]).all(axis=1)
            self._diverged("non-finite qpos/qvel", bad)
        # tilt = x^2 + y^2 = (1 - Uz) / 2, Uz the z component of the chassis z axis
        tilt = self._sq[:, 1] + self._sq[:, 2]
        z = self._q[:, 2]
        if not (tilt.max() <= TILT_MAX and self._z_lo <= z.min() and z.max() <= self._z_hi):
            tipped, low, high = ~(tilt <= TILT_MAX), z < self._z_lo, z > self._z_hi
            self._diverged(runaway_cause(tipped, low, high), tipped | low | high)

    def _raise_warning(self) -> None:
        # The counters start at zero and the first nonzero one ends the run, so any
        # nonzero counter is a new warning. The pose is left at the last good step.
        kind = int(np.flatnonzero(self._warnings)[0])
        info = int(self.data.warning[kind].lastinfo)
        robot = self._robot_of_warning(kind, info)
        raise DivergedError(self.time, warning_cause(kind, info), robot)

    def _robot_of_warning(self, kind: int, info: int) -> int | None:
        return warning_robot(self.model, self.handles, self._act, kind, info)

    def _diverged(self, cause: str, bad: np.ndarray):
        idx = np.flatnonzero(bad)
        robot = int(idx[0]) + 1 if len(idx) else None
        raise DivergedError(self.time, cause, robot)


def describe_drive(
    params: RobotParams,
    wheels,
    kd: float | None,
    control_step: float,
    physics_step: float,
    nsub: int,
    scale: float,
) -> dict:
    """:meth:`DynamicPlant.describe` of a run: ``wheels`` its WheelDynamics (robot 1 is
    reported), ``kd`` robot 1's torque-drive feedback gain, or None for the servo."""
    w = wheels
    inertia, rotation = float(w.translation_inertia[0]), float(w.rotation_inertia[0])
    if kd is None:
        gain = params.wheel_kv
        out = {
            "drive": "velocity_servo",
            "wheel_loop": "MuJoCo velocity actuator, torque = kv (w_ref - w), clamped",
            "wheel_kv": gain,
        }
    else:
        gain = kd
        out = {
            "drive": "torque",
            "wheel_loop": "tau = M_w dw_r/dt + c(w_r) + kd (w_r - w), clamped; w_r the "
            "first-order hold of the commands (a ramp over each control step)",
            "wheel_kd": gain,
            "wheel_bandwidth": params.wheel_bandwidth,
            "wheel_inertia_matrix_kg_m2": w.inertia[0].tolist(),
            "first_moment_kg_m": float(w.first_moment[0]),
            "caster_drag_n": float(w.caster_drag[0]),
            "reference_lag_s": control_step / 2,
        }
    out.update({
        "reflected_inertia_kg_m2": inertia,
        "rotation_inertia_kg_m2": rotation,
        "bandwidth_rad_s": gain / inertia,
        "bandwidth_rotation_rad_s": gain / rotation,
        "time_constant_s": inertia / gain,
        "torque_limit": params.torque_limit,
        "wheel_speed_limit": params.wheel_speed_limit,
        "physics_step": physics_step,
        "substeps": nsub,
        "scale_m_per_unit": scale,
    })  # fmt: skip
    return out


def warning_cause(kind: int, info: int) -> str:
    """The cause :class:`DynamicPlant` reports for MuJoCo warning ``kind`` (mjtWarning)."""
    return f"MuJoCo warning {mujoco.mjtWarning(kind).name} (index {info})"


def warning_robot(model, handles, act: np.ndarray, kind: int, info: int) -> int | None:
    """The robot (1-based) that MuJoCo warning ``kind`` with ``lastinfo`` ``info`` names,
    or None: a dof (BADQACC, BADQVEL), a qpos address (BADQPOS) or an actuator (BADCTRL;
    ``act`` (m, 2) the robots' actuator ids)."""
    if kind in (mujoco.mjtWarning.mjWARN_BADQACC, mujoco.mjtWarning.mjWARN_BADQVEL):
        body = model.dof_bodyid[info] if 0 <= info < model.nv else -1
    elif kind == mujoco.mjtWarning.mjWARN_BADQPOS:
        joints = np.flatnonzero(model.jnt_qposadr <= info)
        body = model.jnt_bodyid[joints[-1]] if len(joints) and info < model.nq else -1
    elif kind == mujoco.mjtWarning.mjWARN_BADCTRL:
        rows = np.flatnonzero((act == info).any(axis=1))
        return int(rows[0]) + 1 if len(rows) else None
    else:
        return None
    if body < 0:
        return None
    hits = np.flatnonzero(handles.free_body == model.body_rootid[body])
    return int(hits[0]) + 1 if len(hits) else None


def runaway_cause(tipped: np.ndarray, low: np.ndarray, high: np.ndarray) -> str:
    """The cause :class:`DynamicPlant` reports for runaway robots, from (m,) masks."""
    cause = "tipped over" if tipped.any() else "fell through the floor"
    if not tipped.any() and high.any():
        cause = "left the floor"
    return f"runaway robot: {cause}"


def check_noise(std, rng):
    """(3,) std of x, y, theta, and the generator; (None, None) without noise."""
    values = np.asarray(std, dtype=float)
    if values.ndim == 0:
        values = np.array([values, values])
    if values.shape != (2,) or not np.isfinite(values).all() or (values < 0).any():
        raise ConfigError(
            "pose_noise_std", "must be >= 0: a scalar or (position std, heading std)", value=std
        )
    if not values.any():
        return None, None
    if not isinstance(rng, np.random.Generator):
        raise ConfigError(
            "pose_noise_std", "nonzero pose noise needs a numpy Generator (rng=...)",
            hint="pass a child of the run's seeded numpy.random.Generator",
        )  # fmt: skip
    return np.array([values[0], values[0], values[1]]), rng
