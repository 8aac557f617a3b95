"""Batched physics benchmark: B dynamic fig05 runs stepped together, against raw MuJoCo.

The runs are fig05 (scenarios/paper/fig05_delay.yaml, m = 5, dt = 10 ms, 5 substeps) with
``--distinct`` robot masses cycled over the B runs (so the batch steps per-run models),
driven open-loop by a smooth command table in the robots' range (the controller is not
timed here). For each B it times, on the same per-run models, substeps and wheel targets:

  raw      ``mujoco.batch.Batch.step(nstep)`` once per control step after writing the
           wheel targets, no other Python work: the floor for this design;
  plant    BatchDynamicPlant: ``state()`` + ``step(cmd, active)`` + ``extras()`` per
           control step, as the batched simulation loop calls it;
  1T / 2T  both with 1 and 2 threads (``threads=``);
  2 procs  the plant with B/2 runs in each of 2 worker processes (1 thread each), started
           together (a barrier), as the sweep's local backend runs two chunks;
  DynamicPlant (B = 1 only): the single-run plant, for reference.

``--loop`` also runs the whole batched simulation loop (coopsim.batch: controller, comms,
governor, safety filter) and reports the plant's share of its CPU time, which bounds what
threads can gain (they split only the physics). ``--alternatives`` times the rejected
designs, raw (no Python work but the targets), for B <= 32: ``big`` one compiled model
with B x m robots (copies 100 m apart) and one ``mj_step(nstep)``; ``loop`` B MjData
stepped by a Python loop of ``mj_step(nstep)`` (the serial fallback's core); ``pool2``
that loop split over 2 Python threads (MuJoCo releases the GIL); ``rollout1/2``
``mujoco.rollout.Rollout`` with the full physics state in and out every control step.

Costs are per robot and control step (us; a control step is 5 physics steps), wall clock
and process CPU time (all threads). The machine may be shared: CPU time per robot-step
does not depend on the load, wall-clock ratios between 1 and 2 threads do, so the table
gives ``util`` (CPU / wall of the 2-thread plant: 2.0 means it had both cores) and the
2-core speedups the CPU times predict for idle cores (``proj``): threads plant1 /
(plant1 - raw1 + raw2 / 2) (the plant's Python is serial, its physics splits), processes
plant1 / (their CPU / 2). Every time is the best of ``--repeats``. Run:

    .venv/bin/python benchmarks/bench_batch_physics.py [--seconds 2] [--sizes 1 8 32 128]
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import os
import time
from concurrent.futures import ThreadPoolExecutor

import mujoco
import numpy as np

import coopsim.physics.batch as batch_module
from coopsim.build import build
from coopsim.config import load_scenario
from coopsim.physics.batch import BatchDynamicPlant
from coopsim.physics.from_scenario import dynamic_plant, robot_params, scenario_world

SCENARIO = "scenarios/paper/fig05_delay.yaml"
SIZES = (1, 8, 32, 128)
TARGET_RATIO, TARGET_SPEEDUP = 1.2, 1.8


_WORLDS: dict = {}


def memoize_worlds() -> None:
    """Build each distinct world once per process: every variant below constructs fresh
    plants, and a world costs ~0.2 s to build (the ``setup`` column times it once)."""

    def world(built, *, draw_path=True):
        key = (batch_module._world_key(built), draw_path)
        if key not in _WORLDS:
            _WORLDS[key] = scenario_world(built, draw_path=draw_path)
        return _WORLDS[key]

    batch_module.scenario_world = world


def builts_for(B: int, distinct: int, seconds: float) -> list:
    """B fig05 runs of ``seconds``, robot masses cycling over ``distinct`` values around
    the nominal."""
    n = min(B, distinct)
    masses = 0.945 * (1.0 + 0.2 * np.arange(n) / max(n - 1, 1) - 0.1)
    sets = [[f"robot.mass={mass:.6f}", f"duration={seconds:g}"] for mass in masses]
    distinct_builts = [build(load_scenario(SCENARIO, s)) for s in sets]
    return [distinct_builts[b % n] for b in range(B)]


def commands(ticks: int, m: int, dt: float) -> np.ndarray:
    """(ticks, m, 2) (v1 [units/s], v2 [rad/s]): speeds and turns that vary smoothly."""
    t = np.arange(ticks)[:, None] * dt
    phase = np.arange(m)[None, :]
    v1 = 5.0 + 3.0 * np.sin(0.7 * t + phase)
    v2 = 0.8 * np.sin(0.5 * t + 2.0 * phase)
    return np.stack([v1, v2], axis=-1)


def wheel_table(builts, cmds) -> np.ndarray:
    """(ticks, B, 2m) the wheel-rate targets (rad/s) the plant writes for ``cmds``: the
    raw loops hold the same targets, so they step the same trajectories."""
    rows = []
    for built in builts:
        p, scale = robot_params(built.scenario), built.scenario.physics.scale
        ik_v1 = np.array([scale / p.wheel_radius] * 2)
        half = p.track / 2
        ik_v2 = np.array([-half / p.wheel_radius, half / p.wheel_radius])
        rows.append(cmds[:, :, :1] * ik_v1 + cmds[:, :, 1:] * ik_v2)  # (ticks, m, 2)
    return np.stack(rows, axis=1).reshape(len(cmds), len(builts), -1)


def clock():
    return time.perf_counter(), time.process_time()


def since(start) -> tuple[float, float]:
    wall, cpu = clock()
    return wall - start[0], cpu - start[1]


def time_plant(builts, cmds, threads: int) -> tuple[float, float]:
    plant = BatchDynamicPlant(builts, [np.random.default_rng(b) for b in range(len(builts))],
                              threads=threads)  # fmt: skip
    active = np.ones(plant.B, dtype=bool)
    B = plant.B
    start = clock()
    for c in cmds:
        plant.state()
        plant.step(np.broadcast_to(c, (B, *c.shape)), active)
        plant.extras()
    out = since(start)
    assert not plant.failures, plant.failures
    return out


def models_of(builts) -> tuple[list, int]:
    """The plant's per-run models (what it steps) and its substeps per control step."""
    plant = BatchDynamicPlant(builts, [None] * len(builts))
    return [plant.model(b) for b in range(plant.B)], plant.describe(0)["substeps"]


def time_raw(builts, table, threads: int) -> tuple[float, float]:
    """mujoco.batch.Batch over the same models: write the targets, step; nothing else."""
    from mujoco import batch

    models, nsub = models_of(builts)
    bat = batch.Batch(models[0], len(models), nthread=threads)
    bat.set_models(models)
    bat.bind("actuator_force")  # the output the plant reads
    bat.reset()
    ctrl = bat.bind("ctrl")
    start = clock()
    for row in table:
        ctrl[:] = row
        bat.step(None, nsub)
    return since(start)


def time_single(built, cmds) -> tuple[float, float]:
    plant = dynamic_plant(built, np.random.default_rng(0))
    start = clock()
    for c in cmds:
        plant.state()
        plant.step(c)
        plant.extras()
    return since(start)


def _proc_worker(builts, cmds, barrier, queue) -> None:
    memoize_worlds()
    plant = BatchDynamicPlant(builts, [np.random.default_rng(b) for b in range(len(builts))])
    active = np.ones(plant.B, dtype=bool)
    barrier.wait()
    start = clock()
    for c in cmds:
        plant.state()
        plant.step(np.broadcast_to(c, (plant.B, *c.shape)), active)
        plant.extras()
    queue.put(since(start))


def time_procs(builts, cmds, nproc: int = 2) -> tuple[float, float]:
    """Wall of the slowest of ``nproc`` workers (started together), summed CPU."""
    ctx = multiprocessing.get_context("spawn")
    barrier, queue = ctx.Barrier(nproc), ctx.Queue()
    chunks = [builts[i::nproc] for i in range(nproc)]
    procs = [ctx.Process(target=_proc_worker, args=(c, cmds, barrier, queue)) for c in chunks]
    for p in procs:
        p.start()
    results = [queue.get() for _ in procs]
    for p in procs:
        p.join()
    return max(r[0] for r in results), sum(r[1] for r in results)


# -- the rejected alternatives (raw, no Python work) ------------------------------------


def alt_big(builts, table) -> tuple[float, float]:
    from coopsim.physics.world import build_world

    scn = builts[0].scenario
    spacing = 100.0 / scn.physics.scale  # 100 m apart, in scenario units
    shift = np.array([spacing, 0.0, 0.0])
    poses = np.concatenate([b.initial + k * shift for k, b in enumerate(builts)])
    world = build_world(poses, robot_params(scn), scale=scn.physics.scale,
                        physics_step=scn.physics.timestep)  # fmt: skip
    data = mujoco.MjData(world.model)
    nsub = round(builts[0].dt / scn.physics.timestep)
    flat = table.reshape(len(table), -1)  # robots in order: run 0's, run 1's, ...
    start = clock()
    for row in flat:
        data.ctrl[:] = row
        mujoco.mj_step(world.model, data, nstep=nsub)
    return since(start)


def _datas(builts):
    models, nsub = models_of(builts)
    datas = [mujoco.MjData(m) for m in models]
    for m, d in zip(models, datas, strict=True):
        mujoco.mj_forward(m, d)
    return list(zip(models, datas, strict=True)), nsub


def alt_loop(builts, table) -> tuple[float, float]:
    pairs, nsub = _datas(builts)
    start = clock()
    for row in table:
        for (m, d), ctrl in zip(pairs, row, strict=True):
            d.ctrl[:] = ctrl
            mujoco.mj_step(m, d, nstep=nsub)
    return since(start)


def alt_pool(builts, table, threads: int = 2) -> tuple[float, float]:
    pairs, nsub = _datas(builts)
    chunks = [list(range(i, len(pairs), threads)) for i in range(threads)]

    def run(chunk, row):
        for i in chunk:
            m, d = pairs[i]
            d.ctrl[:] = row[i]
            mujoco.mj_step(m, d, nstep=nsub)

    with ThreadPoolExecutor(threads) as pool:
        start = clock()
        for row in table:
            list(pool.map(run, chunks, [row] * threads))
        return since(start)


def alt_rollout(builts, table, threads: int) -> tuple[float, float]:
    from mujoco import rollout

    pairs, nsub = _datas(builts)
    models = [m for m, _ in pairs]
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    nstate = mujoco.mj_stateSize(models[0], spec)
    state = np.empty((len(models), nstate))
    for i, (m, d) in enumerate(pairs):
        mujoco.mj_getState(m, d, state[i], spec)
    ctrl = np.empty((len(models), nsub, models[0].nu))
    out = np.empty((len(models), nsub, nstate))
    sens = np.empty((len(models), nsub, 0))
    scratch = [mujoco.MjData(models[0]) for _ in range(threads)]  # one per thread
    with rollout.Rollout(nthread=threads if threads > 1 else 0) as pool:
        start = clock()
        for row in table:
            ctrl[:] = row[:, None, :]
            pool.rollout(models, scratch, state, ctrl, state=out, sensordata=sens,
                         nstep=nsub, skip_checks=True)  # fmt: skip
            state[:] = out[:, -1]
        return since(start)


def loop_share(builts) -> tuple[int, float, float]:
    """The batched simulation loop (coopsim.batch, the scenario's own controller, comms,
    governor and safety filter) on ``builts``: ticks, loop CPU s, the plant's share of
    it. What threads cannot split (all but the plant's physics) bounds their speedup."""
    from coopsim.batch import parts_of

    parts = parts_of(builts, "dynamic")
    plant, spent = parts.plant, [0.0]
    for name in ("state", "true_state", "step", "extras"):
        method = getattr(plant, name)

        def timed(*a, _method=method, **kw):
            t0 = time.process_time()
            out = _method(*a, **kw)
            spent[0] += time.process_time() - t0
            return out

        setattr(plant, name, timed)
    loop = parts.loop()
    t0 = time.process_time()
    loop.run()
    cpu = time.process_time() - t0
    return loop.k, cpu, spent[0] / cpu


def best(runs: list[tuple[float, float]]) -> tuple[float, float]:
    """The run with the least wall time (the machine may be shared)."""
    return min(runs, key=lambda r: r[0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=2.0, help="simulated time per run")
    ap.add_argument("--sizes", type=int, nargs="+", default=list(SIZES))
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--distinct", type=int, default=8, help="distinct robot masses")
    ap.add_argument("--no-procs", action="store_true", help="skip the 2-process variant")
    ap.add_argument("--alternatives", action="store_true", help="time the rejected designs")
    ap.add_argument("--loop", action="store_true", help="the plant's share of the whole loop")
    args = ap.parse_args()
    memoize_worlds()
    probe = builts_for(1, 1, args.seconds)[0]
    dt, m = probe.dt, probe.m
    ticks = round(args.seconds / dt)
    cmds = commands(ticks, m, dt)
    nsub = round(dt / probe.scenario.physics.timestep)
    print(f"fig05 dynamic, m={m}, {args.seconds:g} s simulated = {ticks} control steps of "
          f"{nsub} physics steps; best of {args.repeats}; mujoco {mujoco.__version__}, "
          f"numpy {np.__version__}; {os.cpu_count()} CPUs, load average "
          f"{os.getloadavg()[0]:.2f}")  # fmt: skip
    print("us: per robot and control step, wall/cpu (cpu: process CPU time, all threads)")
    head = (f"{'B':>4} {'setup s':>7} {'s/run':>7} {'raw 1T':>11} {'plant 1T':>11} "
            f"{'ratio':>11} {'raw 2T':>11} {'plant 2T':>11} {'2T':>5} {'util':>5} "
            f"{'proj':>5} {'2 procs':>7} {'proj':>5}")  # fmt: skip
    print(head)
    print("-" * len(head))
    summary = {}
    for B in args.sizes:
        _WORLDS.clear()
        t0 = time.perf_counter()
        builts = builts_for(B, args.distinct, args.seconds)
        BatchDynamicPlant(builts, [None] * B)  # builds the distinct worlds (memoized)
        setup = time.perf_counter() - t0
        table = wheel_table(builts, cmds)
        runs: dict[str, list] = {k: [] for k in ("raw1", "plant1", "raw2", "plant2", "procs")}
        for _ in range(args.repeats):  # interleaved, so that a load spike hits all alike
            runs["raw1"].append(time_raw(builts, table, 1))
            runs["plant1"].append(time_plant(builts, cmds, 1))
            runs["raw2"].append(time_raw(builts, table, 2))
            runs["plant2"].append(time_plant(builts, cmds, 2))
            if B >= 2 and not args.no_procs:
                runs["procs"].append(time_procs(builts, cmds))
        r = {k: best(v) if v else (math.nan, math.nan) for k, v in runs.items()}
        per = 1e6 / (B * m * ticks)
        us = {k: f"{wall * per:5.1f}/{cpu * per:<5.1f}" for k, (wall, cpu) in r.items()}
        (w_p1, c_p1), (w_r1, c_r1) = r["plant1"], r["raw1"]
        (w_p2, c_p2), c_r2 = r["plant2"], r["raw2"][1]
        w_pr, c_pr = r["procs"]
        ratio = f"{w_p1 / w_r1:.3f}/{c_p1 / c_r1:.3f}"
        proj2 = c_p1 / (c_p1 - c_r1 + c_r2 / 2)  # the Python work serial, the physics split
        proj_procs = c_p1 / (c_pr / 2)  # two halves side by side, nothing serial
        summary[B] = (c_p1 / c_r1, w_p1 / w_p2, proj2, w_p1 / w_pr, proj_procs)
        print(f"{B:>4} {setup:>7.2f} {w_p1 / B:>7.4f} {us['raw1']:>11} {us['plant1']:>11} "
              f"{ratio:>11} {us['raw2']:>11} {us['plant2']:>11} {w_p1 / w_p2:>5.2f} "
              f"{c_p2 / w_p2:>5.2f} {proj2:>5.2f} {w_p1 / w_pr:>7.2f} "
              f"{proj_procs:>5.2f}")  # fmt: skip
        if B == 1:
            single = best([time_single(builts[0], cmds) for _ in range(args.repeats)])
            print(f"{'':>4} DynamicPlant (B=1): {single[0] * per:.1f}/{single[1] * per:.1f} us, "
                  f"ratio {single[0] / w_r1:.3f}/{single[1] / c_r1:.3f} to raw 1T")  # fmt: skip
        if args.alternatives and B <= 32:
            alts = {
                "big": (alt_big,),
                "loop": (alt_loop,),
                "pool2": (alt_pool,),
                "rollout1": (alt_rollout, 1),
                "rollout2": (alt_rollout, 2),
            }
            timed = {
                k: best([f(builts, table, *rest) for _ in range(args.repeats)])
                for k, (f, *rest) in alts.items()
            }
            print(f"{'':>4} alternatives, raw us wall/cpu: " + "  ".join(
                f"{k} {w * per:.1f}/{c * per:.1f}" for k, (w, c) in timed.items()))  # fmt: skip
        if args.loop and B > 1:
            k, cpu, share = loop_share(builts)
            physics = share * c_r1 / c_p1  # the part that threads split
            print(f"{'':>4} batched loop: {k} ticks, {cpu * 1e6 / (B * m * k):.1f} us CPU "
                  f"per robot-step, the plant {share:.0%} of it, its physics {physics:.0%}: "
                  f"2 threads at most {1 / (1 - physics / 2):.2f}x")  # fmt: skip
    print(f"""
setup: building the {args.distinct} distinct worlds and the plant; s/run: plant 1T wall per
run; ratio: plant / raw, wall/cpu (target <= {TARGET_RATIO}); 2T: plant 1T / plant 2T wall;
util: CPU / wall of plant 2T (2.00: it had both cores); proj: that speedup on two idle cores
from the CPU times; 2 procs: plant 1T / 2 processes, wall, and its proj (target >=
{TARGET_SPEEDUP}); load average now {os.getloadavg()[0]:.2f}""")
    for B, (ratio, two, proj2, procs, proj_procs) in summary.items():
        ok = "ok" if ratio <= TARGET_RATIO else "MISSED"
        print(f"B={B}: plant/raw {ratio:.3f} (cpu) {ok}; 2 threads {two:.2f}x wall, "
              f"{proj2:.2f}x projected; 2 processes {procs:.2f}x wall, {proj_procs:.2f}x "
              "projected")  # fmt: skip


if __name__ == "__main__":
    main()
