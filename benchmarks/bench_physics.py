"""Physics benchmark: what the DynamicPlant costs on top of bare MuJoCo stepping, and what
the wheel layer (time governor + safety filter) costs on top of the closed loop.

For m robots (on a 1 m grid, driving circles that never touch) and ``--seconds`` of
simulated time it times, on the same compiled world and the same physics steps:

  raw      bare MuJoCo: ``mj_step(model, data)`` once per physics step, fixed wheel targets
           (also ``raw1``: one ``mj_step(nstep=N)`` call for everything, the floor);
  plant    DynamicPlant closed loop: ``state()`` + a one-op stand-in command + ``step()``
           per control step (the wheel-velocity servo runs inside MuJoCo);
  +extras  the same, also calling ``extras()`` every step as the simulation loop does;
  pyloop   the rejected alternative: a vectorised Python PI + feed-forward wheel loop on
           torque actuators, one ``mj_step`` per physics step (``py err``: its final RMS
           wheel-rate error in rad/s, to show it does track).

and prints overhead = plant / raw (against the faster raw variant), the real-time factor
(simulated / wall seconds) and the plant's cost per robot and control step.

``--wheel-layer`` times instead the whole dynamic closed loop (coopsim.Simulation: law,
comms, governor, filter, plant) of m robots converging to a formation from a grid, with
the governor and the safety filter on, per control tick, against two loops with both off:

  path     the same path: the commands the governed run's plant held, replayed through
           ``Simulation.step(command)`` with both off, retrace its path bit for bit, so
           MuJoCo steps the same states; the law runs each tick too, its result unused
           (the loops differ by the layer alone). The targets are taken here.
  off      the plain run of the scenario: its own, shorter path, on which the robots do
           not jam. MuJoCo steps the jam's states more slowly (at 50 robots 1-17 % a
           tick over four runs in wall time on 2026-12-22, 0-9 % in CPU time on
           2026-12-24, with the same 150 wheel-ground contacts and none
           between robots; the cause is not traced), so on / off holds that physics
           besides the layer.

Targets: at most 1.5x at 5 robots, 1.2x at 50; cost per robot at 200 within 1.3x of that
at 5. Also the QP solve time and the whole filter's time per tick. The wheel-layer times
are the process's CPU time (``time.process_time``), not wall time: on this shared machine
the wall time of the same loop moved by up to 2x between runs (another guest's load),
which CPU time does not count. Every time is the best of ``--repeats`` runs; the plain
run, short without a governor, the best of max(5, 3 repeats). The first filtered run of a
process also loads the filter's compiled kernels (~0.3 s; control/safety_kernels.py),
which the best of two or more repeats leaves out, as a long run amortises it. Run:

    .venv/bin/python benchmarks/bench_physics.py [--seconds 10] [--repeats 3] [--wheel-layer]
"""

from __future__ import annotations

import argparse
import copy
import math
import time

import mujoco
import numpy as np

from coopsim.physics.plant import DynamicPlant
from coopsim.physics.robot import RobotParams
from coopsim.physics.world import build_world

SIZES = (1, 5, 20, 50, 200)
V1, V2 = 0.10, 0.5  # m/s and rad/s: circles of 0.2 m radius
TARGETS = {5: 1.3, 50: 1.15}  # overhead ratio targets; and cost(200) <= 1.3 cost(5)


def grid(m: int, spacing: float = 1.0) -> np.ndarray:
    n = math.ceil(math.sqrt(m))
    k = np.arange(m)
    return np.c_[(k % n) * spacing, (k // n) * spacing, np.zeros(m)]


def time_raw(world, wheel_targets, nphys: int) -> tuple[float, float]:
    model = world.model
    data = mujoco.MjData(model)
    data.ctrl[:] = wheel_targets
    step = mujoco.mj_step
    t0 = time.perf_counter()
    for _ in range(nphys):
        step(model, data)
    loop = time.perf_counter() - t0
    data = mujoco.MjData(model)
    data.ctrl[:] = wheel_targets
    t0 = time.perf_counter()
    mujoco.mj_step(model, data, nstep=nphys)
    return loop, time.perf_counter() - t0


def time_plant(world, dt: float, h: float, nctl: int, with_extras: bool) -> float:
    plant = DynamicPlant(world, dt, h)
    base = np.tile([V1, V2], (plant.m, 1))
    cmd = np.empty_like(base)
    t0 = time.perf_counter()
    for k in range(nctl):
        plant.state()
        np.multiply(base, 1.0 + 0.1 * math.sin(0.5 * k * dt), out=cmd)  # the stand-in
        plant.step(cmd)
        if with_extras:
            plant.extras()
    return time.perf_counter() - t0


def time_python_loop(world, dt: float, h: float, nctl: int) -> tuple[float, float]:
    """Python PI + feed-forward wheel loop: torque actuators, one mj_step per physics step.

    Returns the wall time and the final RMS wheel-rate error (rad/s), to show it tracks.
    """
    p: RobotParams = world.params
    model = copy.deepcopy(world.model)
    model.opt.timestep = h
    model.actuator_gainprm[:, 0] = 1.0  # velocity servos -> plain torque motors
    model.actuator_biasprm[:, :3] = 0.0
    model.actuator_ctrlrange[:, 0] = -p.torque_limit
    model.actuator_ctrlrange[:, 1] = p.torque_limit
    data = mujoco.MjData(model)
    hd = world.handles
    m = hd.m
    wheel_v = np.stack([hd.left_qvel, hd.right_qvel], axis=1)
    free_q = hd.free_qpos[:, None] + np.arange(7)
    ctrl = data.ctrl[: 2 * m].reshape(m, 2)
    ik = np.array(
        [[1 / p.wheel_radius] * 2, [-p.track / 2 / p.wheel_radius, p.track / 2 / p.wheel_radius]]
    )
    kp, ki, kff = p.wheel_kv, 20 * p.wheel_kv, 1e-3
    integ = np.zeros((m, 2))
    base = np.tile([V1, V2], (m, 1))
    nsub = round(dt / h)
    t0 = time.perf_counter()
    for k in range(nctl):
        q = data.qpos[free_q]  # state(), as the plant does
        cmd = base * (1.0 + 0.1 * math.sin(0.5 * k * dt))
        ref = np.clip(cmd @ ik, -p.wheel_speed_limit, p.wheel_speed_limit)
        for _ in range(nsub):
            err = ref - data.qvel[wheel_v]
            integ += err * h
            np.clip(
                kp * err + ki * integ + kff * np.sign(ref),
                -p.torque_limit,
                p.torque_limit,
                out=ctrl,
            )
            mujoco.mj_step(model, data)
        del q
    elapsed = time.perf_counter() - t0
    return elapsed, float(np.sqrt(np.mean((ref - data.qvel[wheel_v]) ** 2)))


def formation_scenario(m: int, seconds: float) -> dict:
    """m robots on a grid 1.2 m apart (48 units at physics.scale 0.025, set here: the
    default 0.1 would spread them 4.8 m apart), asked into a formation on a grid 0.6 m
    apart: the law moves every robot and neighbours come within a few safety distances,
    so the filter checks real pairs."""
    n = math.ceil(math.sqrt(m))
    k = np.arange(m)
    start = np.c_[(k % n) * 48.0, (k // n) * 48.0, 0.3 * np.sin(k)]
    goal = np.c_[(k % n) * 24.0, (k // n) * 24.0]
    return {
        "name": f"bench_{m}",
        "problem": "stationary",
        "duration": seconds,
        "agents": {"initial_poses": start.tolist(), "formation": goal.tolist()},
        "graph": {"family": "cycle"},
        "controller": {"gamma": 0.05, "beta": 1.0, "eigenvalues": [-0.5]},
        "physics": {"scale": 0.025},
        "checks": {"enforce": False},
        "output": {"plots": False},
    }


def time_wheel_layer(m: int, seconds: float, on: bool):
    """(CPU s, summary, the Simulation) of one run, governor and filter on or off."""
    from coopsim.config import parse_scenario
    from coopsim.simulation import Simulation

    data = formation_scenario(m, seconds)
    data["governor"] = {"enabled": on}
    data["safety"] = {"enabled": on}
    sim = Simulation(parse_scenario(data), mode="dynamic", check=False)
    t0 = time.process_time()
    res = sim.run()
    return time.process_time() - t0, res.summary, sim


def time_same_path(m: int, governed) -> tuple[float, bool]:
    """(CPU s, same path) of the loop without governor and filter driven by the commands
    the ``governed`` run's plant held (``Simulation.step(command)``, tick by tick): the
    robots retrace that run's path, bit for bit (checked: the final states compared), so
    MuJoCo steps the same states. The law still runs each tick, on what the tick sensed,
    as ``Loop.act`` calls it (its result unused: the built-in laws keep no state); the
    command's map to the chained inputs (58) that ``act`` makes for a given command
    stands in for the law's map back to (v1, v2) (the same few operations), so that the
    two loops differ by the layer alone."""
    from coopsim.config import parse_scenario
    from coopsim.simulation import Simulation

    cmds = governed.trajectory()["cmd"]
    ticks = len(cmds)
    data = formation_scenario(m, (ticks + 1) * governed.built.dt)
    data["governor"] = {"enabled": False}
    data["safety"] = {"enabled": False}
    sim = Simulation(parse_scenario(data), mode="dynamic", check=False)
    step, loop = sim.step, sim._loop
    control = loop.controller.control
    t0 = time.process_time()
    for c in cmds:
        sensed = loop.sense()  # the tick's own sense (act reuses it)
        control(loop.s, sensed.q, sensed.r)
        step(c)
    cpu = time.process_time() - t0
    return cpu, bool(np.array_equal(sim.state, governed.state))


def wheel_layer(args) -> None:
    sizes = [m for m in args.sizes if m >= 5] or [5, 50, 200]
    print(f"dynamic closed loop, {args.seconds:g} s, governor + safety filter on vs off")
    print("per control tick (a governed run takes more ticks for the same controller time)")
    print(f"{'m':>4} {'on us':>8} {'path us':>8} {'ratio':>6} {'off us':>8} {'ratio':>6} "
          f"{'us/robot on':>12} {'QP us/tick':>10} {'filter us':>9} {'changed':>8} "
          f"{'status':>10}")  # fmt: skip
    per_robot, ratio = {}, {}
    for m in sizes:
        off_ticks = round(args.seconds / args.control_step)  # no governor: physical = controller
        # the plain run is short (no governor: seconds / control_step ticks), so its best
        # of few repeats is noisy; more repeats only lower it (a larger, safer ratio)
        off_repeats = max(5, 3 * args.repeats)
        off = min(time_wheel_layer(m, args.seconds, False)[0] for _ in range(off_repeats))
        off /= off_ticks  # s per tick
        best, summary, path, same = None, None, math.inf, True
        for _ in range(args.repeats):  # the governed run, then the same path without it
            wall, summ, sim = time_wheel_layer(m, args.seconds, True)
            if best is None or wall < best:
                best, summary = wall, summ
            t, ok = time_same_path(m, sim)
            path, same = min(path, t), same and ok
        ticks = round(summary["t_end"] / args.control_step)  # the governed run ticks more
        sf = summary.get("safety", {})
        qp = 1e6 * (sf.get("solve_time_total_s") or 0.0) / max(ticks, 1)
        filt = 1e6 * (sf.get("filter_time_total_s") or 0.0) / max(ticks, 1)
        best /= max(ticks, 1)
        path /= max(ticks, 1)
        ratio[m], per_robot[m] = best / path, 1e6 * best / m
        changed, status = sf.get("changed_fraction", 0), summary["status"]
        print(f"{m:>4} {1e6 * best:>8.0f} {1e6 * path:>8.0f} {best / path:>6.2f} "
              f"{1e6 * off:>8.0f} {best / off:>6.2f} {per_robot[m]:>12.1f} {qp:>10.1f} "
              f"{filt:>9.1f} {changed:>8.3f} {status:>10}"
              + ("" if same else "  (path differs!)"))  # fmt: skip
    print("path: the same path without governor and filter (the first ratio, on / path);")
    print("off: the plain run of the scenario, its own path (on / off)")
    for m, target in ((5, 1.5), (50, 1.2)):
        if m in ratio:
            print(f"target on/path <= {target} at m={m}: {ratio[m]:.2f} "
                  f"{'ok' if ratio[m] <= target else 'MISSED'}")  # fmt: skip
    if 5 in per_robot and 200 in per_robot:
        r = per_robot[200] / per_robot[5]
        print(f"target cost/robot(200) <= 1.3 cost/robot(5) with the layer on: {r:.2f} "
              f"{'ok' if r <= 1.3 else 'MISSED'}")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated time per run")
    ap.add_argument("--control-step", type=float, default=0.01)
    ap.add_argument("--physics-step", type=float, default=0.002)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--sizes", type=int, nargs="+", default=list(SIZES))
    ap.add_argument("--no-pyloop", action="store_true", help="skip the Python-loop variant")
    ap.add_argument("--wheel-layer", action="store_true", help="time governor + filter instead")
    args = ap.parse_args()
    if args.wheel_layer:
        wheel_layer(args)
        return
    dt, h = args.control_step, args.physics_step
    nctl = round(args.seconds / dt)
    nphys = nctl * round(dt / h)
    print(f"{args.seconds:g} s simulated, control step {dt:g} s, physics step {h:g} s "
          f"({nphys} physics steps), best of {args.repeats}")  # fmt: skip
    print(f"mujoco {mujoco.__version__}, numpy {np.__version__}")
    head = (f"{'m':>4} {'raw st/s':>10} {'raw s':>7} {'raw1 s':>7} {'plant s':>8} "
            f"{'overhead':>8} {'+extras':>8} {'RTF':>7} {'us/robot':>9} {'pyloop':>7} "
            f"{'py err':>7}")  # fmt: skip
    print(head)
    print("-" * len(head))
    cost = {}
    ratio = {}
    for m in args.sizes:
        world = build_world(grid(m), RobotParams(), markers=True)
        p = world.params
        w = np.array([V1 - V2 * p.track / 2, V1 + V2 * p.track / 2]) / p.wheel_radius
        runs: dict[str, list[float]] = {k: [] for k in ("raw", "raw1", "plant", "extras", "py")}
        py_err = math.nan
        for _ in range(args.repeats):
            loop, one = time_raw(world, np.tile(w, m), nphys)
            runs["raw"].append(loop)
            runs["raw1"].append(one)
            runs["plant"].append(time_plant(world, dt, h, nctl, with_extras=False))
            runs["extras"].append(time_plant(world, dt, h, nctl, with_extras=True))
            if not args.no_pyloop:
                elapsed, py_err = time_python_loop(world, dt, h, nctl)
                runs["py"].append(elapsed)
        best = {k: min(v) if v else math.nan for k, v in runs.items()}
        raw = min(best["raw"], best["raw1"])
        ratio[m] = best["plant"] / raw
        cost[m] = best["plant"] / (m * nctl) * 1e6
        print(f"{m:>4} {nphys / best['raw']:>10.0f} {best['raw']:>7.3f} {best['raw1']:>7.3f} "
              f"{best['plant']:>8.3f} {ratio[m]:>8.3f} {best['extras'] / raw:>8.3f} "
              f"{args.seconds / best['plant']:>7.1f} {cost[m]:>9.2f} "
              f"{best['py'] / raw:>7.2f} {py_err:>7.4f}")  # fmt: skip
    print("\noverhead = plant / min(raw, raw1); +extras and pyloop: also / min(raw, raw1)")
    print("RTF = simulated s / wall s (plant); us/robot = plant time per robot and control step")
    for m, target in TARGETS.items():
        if m in ratio:
            ok = "ok" if ratio[m] <= target else "MISSED"
            print(f"target overhead <= {target} at m={m}: {ratio[m]:.3f} {ok}")
    if 5 in cost and 200 in cost:
        r = cost[200] / cost[5]
        print(
            f"target cost/robot(200) <= 1.3 cost/robot(5): {r:.3f} {'ok' if r <= 1.3 else 'MISSED'}"
        )


if __name__ == "__main__":
    main()
