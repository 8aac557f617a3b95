"""The wheel drives of the dynamic plant: how a held command (v1, v2) becomes wheel torques.

Both drives start from the same wheel-rate command w_k (m, 2) = inverse kinematics of the
command held over control step k, clamped to +-wheel_speed_limit.

``velocity_servo``: MuJoCo ``velocity`` actuators (models/diffdrive/robot.xml),
torque = kv (w_k - w), clamped to +-torque_limit. The wheel lags each step of w_k with the
time constant I / kv (~11 ms for the Burger).

``torque``: a model-based law of the dynamic-extension (backstepping) kind,

    tau = M_w dw_r/dt + c(w_r) + kd (w_r - w),      clamped to +-torque_limit    (1)

* w_r, the wheel-rate reference, is the **first-order hold** of the commands: over step k
  it ramps linearly from w_{k-1} to w_k, so dw_r/dt = (w_k - w_{k-1}) / dt is constant
  over the step and known exactly (no differentiation of noisy signals, no estimate).
  The wheel rate reaches each command at the end of its step instead of approaching it
  exponentially: as a position lag the ramp costs dt/2 (5 ms at dt = 10 ms) against the
  servo's I / kv (11 ms), and it asks for the smallest torque that gets there in one step
  (M_w (w_k - w_{k-1}) / dt, against kv (w_k - w_{k-1}) at the start of a servo step).
  Backward differences of a held reference (tau_ff = M_w (w_k - w_{k-1}) / dt with the
  feedback on the held w_k) were rejected: feedforward and feedback then both push
  towards w_k and the wheel overshoots each step by ~1 / (a dt) (25 % at a = kd / I =
  90 rad/s).
* M_w = J^T M J (kg m^2) is the wheel-space inertia: M the joint-space inertia matrix of
  the compiled model (:func:`mujoco.mj_mulM`: chassis mass and inertia, wheel inertia and
  armature) and J (nv x 2) the generalised velocities that wheel rates (w_L, w_R) give
  when the wheels roll without slip: axle speed v = r (w_L + w_R) / 2 along the heading,
  yaw rate omega = r (w_R - w_L) / b, the wheel hinges at w_L, w_R.
* c(w) (N m) compensates what the model has besides inertia, evaluated at the step's
  mid-point reference (w_{k-1} + w_k) / 2:
  - the velocity-product terms of a chassis whose centre of mass is a distance d ahead of
    the axle (negative: behind; m d read from M as the coupling of sideways axle velocity
    and yaw rate): forward force F = -m d omega^2 and yaw torque T = m d v omega, the
    constrained unicycle's Euler-Lagrange equations m (dv/dt - d omega^2) = F,
    (I_c + m d^2) domega/dt + m d v omega = T;
  - the rear caster's sliding friction (it stands for the rolling resistance of a ball
    caster, models/diffdrive/README.md): mu_c N_c opposite to the caster point's velocity
    (v, x_c omega), with N_c = m g d / x_c from the statics of the three supports (load
    transfer under acceleration is not modelled) and the direction smoothed over
    ``SMOOTH_SPEED`` so that it does not chatter at rest;
  - the wheel hinges' viscous damping and friction loss (zero in robot.xml; read from the
    model so an edited model stays compensated).
  Wheel torques from (F, T): tau_L = r F / 2 - r T / b, tau_R = r F / 2 + r T / b.
* kd (N m s/rad) = I_t * ``wheel_bandwidth``, I_t = e^T M_w e / 2 with e = (1, 1) the
  inertia each wheel sees when the robot rolls straight: the feedback's bandwidth in
  translation is ``wheel_bandwidth`` (rad/s), faster in rotation (smaller inertia). With
  the feedforward exact the error stays zero and the feedback does nothing; it rejects
  what the model leaves out (tyre creep and slip, load transfer, the soft contact's sink).
  The default, 100 rad/s (time constant 10 ms, one control step), is set by the wheel's
  fastest mode: while the tyre creeps (MuJoCo's soft contact, 10 ms time constant) the
  feedback drives the wheel's own inertia I_a = I_axle + armature (1.2e-4 kg m^2 against
  I_t = 6.7e-4), and kd h / I_a, the implicit step's damping of that mode, should stay
  near 1 or below (h = 2 ms: kd <~ 0.06 N m s/rad, 90-110 rad/s). Measured on the Burger
  (models/diffdrive/README.md): at 200 rad/s the chassis overshoots a 0.2 rad/s wheel
  step by ~50 % and the yaw rate of a sinusoidal command by ~7 % (gone at 0.5 ms steps);
  50-100 rad/s track best, 100 rad/s has the smallest heading error.
* Rolling without slip is assumed: a command beyond the tyres' grip (about 190 rad/s^2
  of wheel acceleration for the Burger at friction 1) spins the wheels, which then run
  ahead of the ramp until the feedback catches them (a 0 -> 6.7 rad/s step in one control
  step overshoots 78 % in wheel rate; the chassis follows at the friction limit either
  way). The time governor's ``accel`` keeps commands within it.

Implementation (no Python per physics step). Each wheel's actuator is MuJoCo's ``general``
with an integrator activation: gain 1, bias affine (0, 0, -kd), ``actearly``:

    force = act - kd w,    d(act)/dt = ctrl,    clamped by forcerange to +-torque_limit

At the start of step k the plant writes act = tau_ff + kd w_{k-1} (tau_ff = M_w dw_r/dt +
c, both constant over the step) and ctrl = kd (w_k - w_{k-1}) / dt, so over the step
act = tau_ff + kd w_r(t) and force = tau_ff + kd (w_r(t) - w), which is (1). The
activation ramp is integrated exactly (constant ctrl); ``actearly`` makes each physics
step use the reference at its end, consistent with the implicit integration of the
-kd w term (``implicitfast``), so the discrete loop keeps the exact-tracking property:
a wheel on its reference stays on it. A ``gaintype fixed``/``biastype affine`` actuator
without the activation can only hold ``ctrl`` = tau_ff + kd w_k, i.e. the rejected
backward difference above.

This module imports numpy at module level and mujoco only inside the functions that
call it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coopsim.errors import ConfigError
from coopsim.physics import names

DRIVES = ("velocity_servo", "torque")
SMOOTH_SPEED = 1e-3  # m/s: the caster drag's direction is u = v_c / sqrt(|v_c|^2 + this^2)


def check_drive(drive) -> str:
    """``drive`` if it is one of DRIVES, else a ConfigError naming ``robot.drive``."""
    if drive not in DRIVES:
        raise ConfigError(
            "robot.drive", f"must be one of {', '.join(DRIVES)}", value=drive,
            hint="velocity_servo: MuJoCo wheel-velocity servos; torque: the model-based law",
        )  # fmt: skip
    return drive


@dataclass(frozen=True)
class WheelDynamics:
    """Each robot's wheel-space model, read from the compiled model; arrays over robots.

    inertia       (m, 2, 2) kg m^2, M_w = J^T M J, wheels (left, right)
    mass          (m,) kg, the whole robot
    first_moment  (m,) kg m, m d: mass times the centre of mass's distance ahead of the
                  axle along the chassis x axis (negative: behind)
    radius        (m,) m, wheel radius r (the tyre's collision size)
    track         (m,) m, distance b between the wheel centres
    caster_x      (m,) m, the rear caster's position ahead of the axle (negative)
    caster_drag   (m,) N, mu_c N_c: the caster's sliding friction at the static load
    damping       (m, 2) N m s/rad, wheel hinge damping
    frictionloss  (m, 2) N m, wheel hinge friction loss
    """

    inertia: np.ndarray
    mass: np.ndarray
    first_moment: np.ndarray
    radius: np.ndarray
    track: np.ndarray
    caster_x: np.ndarray
    caster_drag: np.ndarray
    damping: np.ndarray
    frictionloss: np.ndarray

    @property
    def translation_inertia(self) -> np.ndarray:
        """(m,) kg m^2 per wheel when both turn alike (rolling straight): e^T M_w e / 2."""
        return self.inertia.sum(axis=(1, 2)) / 2

    @property
    def rotation_inertia(self) -> np.ndarray:
        """(m,) kg m^2 per wheel when they turn opposite (spinning in place)."""
        i = self.inertia
        return (i[:, 0, 0] + i[:, 1, 1] - i[:, 0, 1] - i[:, 1, 0]) / 2


def wheel_dynamics(model, data, handles: names.RobotHandles) -> WheelDynamics:
    """The wheel-space model of every robot from ``model`` in state ``data``.

    ``data`` must be after ``mj_forward`` with the robots level on the floor (as built).
    Robots are separate kinematic trees, so M is block diagonal over them and one
    ``mj_mulM`` per column of J serves all robots at once.
    """
    m = handles.m
    dofs = np.concatenate(
        [handles.free_qvel[:, None] + np.arange(6), handles.left_qvel[:, None],
         handles.right_qvel[:, None]], axis=1,
    )  # fmt: skip  # (m, 8): vx vy vz wx wy wz of the free joint, then w_L, w_R
    wheel_body = model.dof_bodyid[handles.left_qvel]
    radius = np.array([_tyre_radius(model, b) for b in wheel_body])
    left = data.xpos[model.dof_bodyid[handles.left_qvel]]
    right = data.xpos[model.dof_bodyid[handles.right_qvel]]
    track = np.linalg.norm(left - right, axis=1)
    frame = data.xmat[handles.free_body].reshape(m, 3, 3)
    fwd, lat = frame[:, :, 0], frame[:, :, 1]  # chassis x and y axes in the world

    jac = np.zeros((m, 8, 2))
    for side, sign in ((0, -1.0), (1, 1.0)):
        jac[:, 0:3, side] = fwd * (radius / 2)[:, None]  # free-joint linear velocity
        jac[:, 5, side] = sign * radius / track  # yaw rate (local z)
        jac[:, 6 + side, side] = 1.0
    extra = np.zeros((m, 8, 2))
    extra[:, 0:3, 0] = fwd  # forward axle velocity: mass
    extra[:, 0:3, 1] = lat  # sideways axle velocity: its coupling with yaw is m d
    mj = _mul_m(model, data, dofs, np.concatenate([jac, extra], axis=2))
    inertia = np.einsum("mia,mib->mab", jac, mj[:, :, :2])
    mass = np.einsum("mi,mi->m", extra[:, :, 0], mj[:, :, 2])
    first_moment = mj[:, 5, 3]  # yaw row of M times the sideways direction

    caster = np.array([model.geom(names.robot_name(j, names.CASTER_REAR)).id
                       for j in range(1, m + 1)])  # fmt: skip
    axle = data.xpos[handles.free_body]
    caster_x = np.einsum("mi,mi->m", data.geom_xpos[caster] - axle, fwd)
    gravity = float(-model.opt.gravity[2])
    load = gravity * first_moment / caster_x  # N_c: moments of the supports about the axle
    drag = model.geom_friction[caster, 0] * np.maximum(load, 0.0)
    wheels = np.stack([handles.left_qvel, handles.right_qvel], axis=1)
    return WheelDynamics(
        inertia=inertia,
        mass=mass,
        first_moment=first_moment,
        radius=radius,
        track=track,
        caster_x=caster_x,
        caster_drag=drag,
        damping=model.dof_damping[wheels].copy(),
        frictionloss=model.dof_frictionloss[wheels].copy(),
    )


def _mul_m(model, data, dofs: np.ndarray, vecs: np.ndarray) -> np.ndarray:
    """M times each of the k directions in ``vecs`` (m, 8, k), restricted to each robot."""
    import mujoco

    out = np.zeros_like(vecs)
    vec, res = np.zeros(model.nv), np.zeros(model.nv)
    for c in range(vecs.shape[2]):
        vec[:] = 0.0
        vec[dofs] = vecs[:, :, c]
        mujoco.mj_mulM(model, data, res, vec)
        out[:, :, c] = res[dofs]
    return out


def _tyre_radius(model, body: int) -> float:
    """The wheel radius: the size of the wheel body's collision ellipsoid."""
    geoms = np.flatnonzero(model.geom_bodyid == body)
    ellipsoid = 4  # mujoco.mjtGeom.mjGEOM_ELLIPSOID
    hits = [g for g in geoms if model.geom_type[g] == ellipsoid and model.geom_contype[g]]
    if not hits:
        raise KeyError(f"wheel body {body} has no collision ellipsoid (the tyre)")
    return float(model.geom_size[hits[0], 0])


def torque_model(xml: str, handles: names.RobotHandles, *, limit: float):
    """Compile ``xml`` (a World's) with every wheel actuator turned into the torque law's:
    ``general``, integrator activation, gain 1, bias (0, 0, -kd), ``actearly``, the
    force clamped to +-``limit``, the control unclamped. kd is 0 here: the caller writes
    it into ``actuator_biasprm[:, 2]`` once it has read the inertia from the model."""
    import mujoco

    if not hasattr(mujoco, "MjSpec"):
        raise ConfigError(
            "robot.drive", "the torque drive needs mujoco >= 3.2 (mujoco.MjSpec)",
            value=mujoco.__version__, hint="pip install -U mujoco, or drive: velocity_servo",
        )  # fmt: skip
    spec = mujoco.MjSpec.from_string(xml)
    actuators = {a.name: a for a in spec.actuators}
    for j in range(1, handles.m + 1):
        for motor in (names.LEFT_MOTOR, names.RIGHT_MOTOR):
            act = actuators[names.robot_name(j, motor)]
            act.dyntype = mujoco.mjtDyn.mjDYN_INTEGRATOR
            act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
            act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
            act.dynprm[:] = 0.0
            act.gainprm[:] = 0.0
            act.gainprm[0] = 1.0
            act.biasprm[:] = 0.0
            act.actearly = True
            act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
            act.actlimited = mujoco.mjtLimited.mjLIMITED_FALSE
            act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
            act.forcerange = [-limit, limit]
    return spec.compile()


class TorqueLaw:
    """Law (1) of the module docstring, computed once per control step for all robots.

    dyn         the robots' :class:`WheelDynamics`
    kd          (m,) N m s/rad, the wheel-rate feedback gain
    dt          s, the control step (the reference ramps over it)
    h           s, the physics step (``actearly``: the first physics step already uses
                the reference at its end)
    limit       rad/s, the wheel speed limit (the reference is clamped to it): a number,
                or (m,) per robot (the robots of several runs in one law,
                :mod:`coopsim.physics.batch`)
    w0          (m, 2) rad/s, the wheel rates at the start (the first ramp's origin)

    :meth:`reference` writes the actuators' activation and control for the next step.
    Plain elementwise operations on (m,) and (m, 2) arrays: after ``mj_step`` has evicted
    the caches each numpy call costs ~1 us, so the law is written in few of them.
    """

    def __init__(self, dyn: WheelDynamics, kd, dt: float, h: float, limit: float, w0):
        self.dyn = dyn
        self.kd = np.asarray(kd, dtype=float)[:, None]  # (m, 1)
        self._inv_dt = 1.0 / dt
        self._h = h
        limit = np.asarray(limit, dtype=float)
        self._limit = float(limit) if limit.ndim == 0 else limit.reshape(-1, 1)
        self.w_prev = np.array(w0, dtype=float)  # (m, 2): the end of the last ramp
        self.feedforward = np.zeros_like(self.w_prev)  # (m, 2) N m: tau_ff of the last step
        self._m0 = dyn.inertia[:, :, 0].copy()  # columns of M_w, (m, 2) each
        self._m1 = dyn.inertia[:, :, 1].copy()
        r, b, xc, md = dyn.radius, dyn.track, dyn.caster_x, dyn.first_moment
        # _bias gets both = w_prev + w_new = 2 w_m (m, 2): the mid-point reference's axle
        # speed is v = r (both_L + both_R) / 4 and its yaw rate omega = r (both_R -
        # both_L) / (2 b); v_c = (v, x_c omega) is the caster point's velocity.
        self._v_of_s = r / 4
        self._om_of_d = r / (2 * b)
        self._xc = xc
        self._md = md
        self._drag = dyn.caster_drag
        self._half_r = r / 2  # wheel torques from (F, T): r F / 2 -+ r T / b
        self._r_over_b = r / b
        self._has_hinge = bool(dyn.damping.any() or dyn.frictionloss.any())
        self._smooth_w2 = (SMOOTH_SPEED / r[:, None]) ** 2

    def reference(self, targets: np.ndarray, act: np.ndarray, ctrl: np.ndarray) -> np.ndarray:
        """Ramp from the last command to ``targets`` (m, 2) rad/s, clamped to the speed
        limit, over the next step: writes act = tau_ff + kd w_prev and ctrl = kd dw_r/dt
        in place ((m, 2) each); returns the clamped targets."""
        w_new = np.minimum(targets, self._limit)
        np.maximum(w_new, -self._limit, out=w_new)
        w_prev = self.w_prev
        rate = w_new - w_prev
        rate *= self._inv_dt
        both = w_new + w_prev  # 2 w_m
        tau = self._m0 * rate[:, :1]
        tau += self._m1 * rate[:, 1:]
        tau += self._bias(both)
        self.feedforward = tau
        np.multiply(self.kd, w_prev, out=act)
        act += tau
        np.multiply(self.kd, rate, out=ctrl)
        self.w_prev = w_new
        return w_new

    def demand(self, act: np.ndarray, ctrl: np.ndarray, w: np.ndarray) -> np.ndarray:
        """(m, 2) N m the law asks for in the first physics step (before the clamp), with
        the step's starting wheel rates ``w``."""
        return act + self._h * ctrl - self.kd * w

    def _bias(self, both: np.ndarray) -> np.ndarray:
        """c(w_m) of (1), (m, 2) N m, from ``both`` = 2 w_m (m, 2)."""
        v = (both[:, 0] + both[:, 1]) * self._v_of_s
        om = (both[:, 1] - both[:, 0]) * self._om_of_d
        vy = om * self._xc  # the caster's sideways speed
        k = self._drag / np.hypot(np.hypot(v, vy), SMOOTH_SPEED)  # mu_c N_c / |v_c|
        md_om = self._md * om
        force = k * v - md_om * om
        torque = (k * self._xc) * vy + md_om * v
        a = force * self._half_r
        c = torque * self._r_over_b
        out = np.empty_like(both)
        np.subtract(a, c, out=out[:, 0])
        np.add(a, c, out=out[:, 1])
        if self._has_hinge:
            w = both * 0.5
            out += self.dyn.damping * w
            out += self.dyn.frictionloss * w / np.sqrt(w * w + self._smooth_w2)
        return out
