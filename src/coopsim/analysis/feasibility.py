"""Can the robots do what the law asks? The kinematic solution's commands against the
wheels' limits, said before a run (``coopsim check``).

The kinematic run gives the law's command (v1, v2) per robot and tick: v1 in scenario
units/s, v2 in rad/s. At ``physics.scale`` s (metres per unit) the differential-drive
inverse kinematics asks the wheel rates (rad/s)

    w_L = (v1 s - v2 b/2) / r,    w_R = (v1 s + v2 b/2) / r                     (1)

(r the wheel radius, b the track; physics/plant.py uses the same map). With
M = ``governor.margin`` x ``robot.wheel_speed_limit`` the targets fit when
max(|w_L|, |w_R|) = (|v1| s + |v2| b/2) / r <= M at every tick.

- Time scale: kappa = ``physics.time_scale`` >= 1 runs the controller's clock at 1/kappa,
  which divides every command, hence every wheel rate, by kappa (the same paths, slower):
  the smallest kappa that fits is max(1, max |w| / M).
- Length scale: per tick, (1) is affine in s and the fit condition is
  |v1| s <= M r - |v2| b/2: s <= (M r - |v2| b/2) / |v1|. Intersecting the ticks gives
  0 < s <= s_max. The turn-rate part does not scale: where |v2| b / (2 r) >= M no scale
  fits (the robot turns too fast for its wheels whatever the size of the formation), and
  only a time scale helps.
- Steps: a velocity servo (robot.drive velocity_servo, torque = kv (w_ref - w)) asks
  kv |dw| right after a step dw of its target from a settled wheel; the first tick's step
  is from rest. Reported beside the torque limit.

:func:`feasibility` is a pure function of the built scenario, the kinematic record's
arrays and the robot's parameters; :func:`kinematic_feasibility` runs the kinematic loop
(without time governor, safety filter or time scale: the law's own commands) and calls it.
"""

from __future__ import annotations

import numpy as np

from coopsim.errors import ConfigError

__all__ = ["feasibility", "format_feasibility", "kinematic_feasibility"]


def _peak(values: np.ndarray, t: np.ndarray) -> tuple[float, float, int, int]:
    """(max |values|, time, robot 1..m, trailing index) over a (K, m[, w]) array."""
    a = np.abs(values)
    k = np.unravel_index(int(np.argmax(a)), a.shape)
    return float(a[k]), float(t[k[0]]), int(k[1]) + 1, int(k[2]) if len(k) > 2 else 0


def feasibility(built, arrays: dict, params) -> dict:
    """The wheel-rate feasibility of the kinematic commands (module docstring), as plain data.

    built   the Built scenario (``physics.scale``, ``governor.margin``, ``physics.time_scale``,
            ``robot.drive``)
    arrays  the kinematic record's arrays: ``t`` (K+1,) s and ``cmd`` (K, m, 2) =
            (v1 [units/s], v2 [rad/s]) at time scale 1
    params  :class:`coopsim.physics.robot.RobotParams` (SI units)

    Keys: ``peak_v1`` {units_per_s, m_per_s, t, robot}, ``peak_v2`` {rad_per_s, t, robot},
    ``peak_wheel_rate`` {rad_per_s, t, robot, wheel, over_limit}, ``fits``,
    ``time_scale_needed``, ``scale_max`` (None when no scale fits) with ``scale_fits`` and
    ``turn_limited`` (the tick whose turn rate alone exceeds the bound, or None),
    ``wheel_rate_step`` {rad_per_s, t, robot, wheel, servo_torque_nm}.
    """
    scn = built.scenario
    if scn.agents.model != "unicycle":
        raise ConfigError("agents.model", "wheel feasibility needs robots", value=scn.agents.model)
    cmd = np.asarray(arrays["cmd"], dtype=float)
    t = np.asarray(arrays["t"], dtype=float)[: cmd.shape[0]]
    if cmd.ndim != 3 or cmd.shape[1:] != (built.m, 2) or cmd.shape[0] == 0:
        raise ConfigError(
            "cmd", f"expected the record's commands (K >= 1, {built.m}, 2)", value=cmd.shape
        )
    if not np.all(np.isfinite(cmd)):
        raise ConfigError("cmd", "the kinematic commands are not finite", value="nan/inf")
    scale, margin = float(scn.physics.scale), float(scn.governor.margin)
    r, half = float(params.wheel_radius), 0.5 * float(params.track)
    w_max = float(params.wheel_speed_limit)
    bound = margin * w_max  # rad/s
    v1, v2 = cmd[..., 0], cmd[..., 1]
    wheels = np.stack([(v1 * scale - v2 * half) / r, (v1 * scale + v2 * half) / r], axis=-1)
    pv1, tv1, jv1, _ = _peak(v1, t)
    pv2, tv2, jv2, _ = _peak(v2, t)
    pw, tw, jw, side = _peak(wheels, t)
    out: dict = {
        "scale": scale,
        "margin": margin,
        "wheel_speed_limit": w_max,
        "bound": bound,
        "wheel_radius": r,
        "track": 2 * half,
        "t_end": float(arrays["t"][-1]),
        "peak_v1": {"units_per_s": pv1, "m_per_s": pv1 * scale, "t": tv1, "robot": jv1},
        "peak_v2": {"rad_per_s": pv2, "t": tv2, "robot": jv2},
        "peak_wheel_rate": {
            "rad_per_s": pw,
            "t": tw,
            "robot": jw,
            "wheel": ("left", "right")[side],
            "over_limit": pw / w_max,
        },
        "fits": bool(pw <= bound),
        "time_scale_needed": max(1.0, pw / bound),
    }
    # length scale: |v1| s + |v2| b/2 <= M r at every tick (s > 0)
    turn = np.abs(v2) * half  # m/s of wheel rim speed from turning alone
    room = bound * r - turn
    bad = room <= 0
    if bad.any():
        k = np.unravel_index(int(np.argmax(np.where(bad, turn, -np.inf))), turn.shape)
        out["scale_max"] = None
        out["scale_fits"] = False
        out["turn_limited"] = {
            "t": float(t[k[0]]),
            "robot": int(k[1]) + 1,
            "v2_rad_per_s": float(v2[k]),
            "wheel_rate": float(turn[k] / r),
        }
    else:
        moving = np.abs(v1) > 0
        s_max = float(np.min(room[moving] / np.abs(v1[moving]))) if moving.any() else np.inf
        out["scale_max"] = s_max if np.isfinite(s_max) else None
        out["scale_fits"] = bool(scale <= s_max)
        out["turn_limited"] = None
    # steps of the wheel-rate targets (the first from rest)
    prev = np.concatenate([np.zeros((1, *wheels.shape[1:])), wheels[:-1]])
    dw, tdw, jdw, sdw = _peak(wheels - prev, t)
    step = {"rad_per_s": dw, "t": tdw, "robot": jdw, "wheel": ("left", "right")[sdw]}
    if scn.robot.drive == "velocity_servo":
        step["servo_torque_nm"] = float(params.wheel_kv) * dw
        step["torque_limit_nm"] = float(params.torque_limit)
    out["wheel_rate_step"] = step
    kappa = float(scn.physics.time_scale)
    out["time_scale"] = kappa
    out["fits_at_time_scale"] = bool(pw / kappa <= bound)
    return out


def kinematic_feasibility(built) -> dict:
    """Run ``built``'s scenario kinematically with the law's own commands (no governor,
    safety filter or time scale) and report :func:`feasibility`, plus the run's status
    (a diverged run's peaks are those up to the divergence). For chained agents:
    ``{"applicable": False, "reason": ...}``."""
    scn = built.scenario
    if scn.agents.model != "unicycle":
        return {"applicable": False, "reason": "chained agents have no wheels"}
    from coopsim.build import build
    from coopsim.physics.from_scenario import robot_params
    from coopsim.runner import simulate_built

    raw = scn.model_copy(
        update={
            "physics": scn.physics.model_copy(update={"time_scale": 1.0}),
            "governor": scn.governor.model_copy(update={"enabled": False}),
            "safety": scn.safety.model_copy(update={"enabled": False}),
        }
    )
    outcome, _ = simulate_built(build(raw), "kinematic")
    arrays = outcome.record.arrays()
    if arrays["cmd"].shape[0] == 0:
        return {
            "applicable": False,
            "reason": f"the kinematic run stopped at once: {outcome.cause}",
        }
    res = feasibility(built, arrays, robot_params(scn))
    res["applicable"] = True
    res["status"] = outcome.status
    if outcome.status != "completed":
        res["cause"] = outcome.cause
    return res


def format_feasibility(f: dict) -> str:
    """The feasibility lines of ``coopsim check``."""
    if not f.get("applicable", True):
        return f"feasibility: not applicable: {f['reason']}"
    v1, v2, w = f["peak_v1"], f["peak_v2"], f["peak_wheel_rate"]
    lines = [
        f"feasibility at physics.scale = {f['scale']:g} m/unit (kinematic solution over "
        f"{f['t_end']:g} s; wheel radius {f['wheel_radius']:g} m, track {f['track']:g} m, "
        f"wheel speed limit {f['wheel_speed_limit']:.4g} rad/s, governor.margin {f['margin']:g}):"
    ]
    if f.get("status", "completed") != "completed":
        lines.append(
            f"  note: the kinematic run {f['status']} ({f.get('cause', '')}): peaks so far"
        )
    lines.append(
        f"  peak v1 {v1['units_per_s']:.4g} units/s = {v1['m_per_s']:.4g} m/s "
        f"(robot {v1['robot']}, t = {v1['t']:.4g} s); peak v2 {v2['rad_per_s']:.4g} rad/s "
        f"(robot {v2['robot']}, t = {v2['t']:.4g} s)"
    )
    lines.append(
        f"  peak wheel rate {w['rad_per_s']:.4g} rad/s (robot {w['robot']}, {w['wheel']} wheel, "
        f"t = {w['t']:.4g} s) = {w['over_limit']:.3g} x the limit"
    )
    mark = "ok  " if f["fits"] else "FAIL"
    text = f"  [{mark}] wheel rates within {f['margin']:g} of the limit ({f['bound']:.4g} rad/s)"
    if not f["fits"]:
        text += f": needs physics.time_scale >= {f['time_scale_needed']:.4g}"
        if f["time_scale"] > 1:
            ok = "fits" if f["fits_at_time_scale"] else "does not fit"
            text += f" (the scenario's {f['time_scale']:g} {ok})"
    lines.append(text)
    if f["scale_max"] is not None:
        lines.append(
            f"  physics.scale that fits without slowing down: up to {f['scale_max']:.4g} m/unit "
            "(v1 scales with it, v2 does not)"
        )
    elif f["turn_limited"] is not None:
        tl = f["turn_limited"]
        lines.append(
            f"  no physics.scale fits: robot {tl['robot']} turns at {tl['v2_rad_per_s']:.4g} rad/s "
            f"at t = {tl['t']:.4g} s, which alone asks {tl['wheel_rate']:.4g} rad/s of a wheel "
            "whatever the scale (the turn rate does not scale); only a time scale helps"
        )
    st = f["wheel_rate_step"]
    text = (
        f"  largest step of a wheel-rate target {st['rad_per_s']:.4g} rad/s (robot {st['robot']}, "
        f"{st['wheel']} wheel, t = {st['t']:.4g} s)"
    )
    if "servo_torque_nm" in st:
        text += (
            f": the velocity servo asks {st['servo_torque_nm']:.3g} N m from a settled wheel "
            f"(torque limit {st['torque_limit_nm']:.3g} N m)"
        )
    lines.append(text)
    return "\n".join(lines)
