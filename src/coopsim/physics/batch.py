"""The batched dynamic plant: B runs of m MuJoCo robots each, stepped together.

    plant = BatchDynamicPlant(builts, rngs)          # B Built runs, one Generator each
    y = plant.state()                                # (B, m, 3) measured poses
    diverged = plant.step(cmd, active)               # cmd (B, m, 2), active (B,) bool
    plant.failures                                   # {run: (cause, robot or None)}

Each run is its own MuJoCo simulation of exactly the model its :class:`DynamicPlant`
would step (its world from :func:`coopsim.physics.from_scenario.scenario_world`, its
drive), so every world's trajectory is bit-identical to that run alone, with the same
seed, at any thread count. The B simulations are held by :class:`mujoco.batch.Batch`
(mujoco >= 3.17): their integration states are the rows of one array, so reading the
poses and writing the wheel commands of all B runs are a few numpy operations on
(B, m, k) arrays, and one ``step(nstep)`` call per control period runs the B x nstep
``mj_step`` calls on its thread pool with the GIL released.

DESIGN (see "Numbers" below; benchmarks/bench_batch_physics.py measures them)

* Chosen: B simulations of the m-robot model in one ``mujoco.batch.Batch``.
  Per-run parameters (robot mass, friction, torque and wheel-speed limits, kv, wheel
  radius and track, physics.scale, collide_robots, initial poses, physics.timestep) may
  differ between the B runs: each run compiles its own model (identical runs share one)
  and ``Batch.set_models`` steps run i on model i; the pose noise lives outside the
  model (one Generator per run, drawn as DynamicPlant draws it). Allowed rather than
  refused because a refusal would split a sweep over robot parameters (the common
  dynamic sweep) into B batches of one, and it costs nothing. What cannot share
  one MjData layout is split, not refused: runs with different drives (the torque drive
  adds 2m activations) or different substep counts (one ``step(nstep)`` per call) form
  separate groups, each its own Batch, stepped one after the other. Refused, with the
  key named: a different number of robots (``agents.initial_poses``: the arrays are
  (B, m, .)) or control step (``control_step``: the loop has one tick).
* Health and isolation come free with separate simulations: each has its own warning
  counters (``Batch.warning``), so a BADQACC reset (MuJoCo's reset of the whole mjData)
  touches that run's state row only; it is attributed to the run by its row and to a
  robot by the warning's ``lastinfo`` (as DynamicPlant does), the run is recorded in
  ``failures`` and frozen, and the other runs are unchanged bit for bit.
* Rejected: one compiled model with B x m robots (copies spaced apart) and one
  ``mj_step(nstep)``. Its physics step costs the same per robot as B small models, but
  it (a) is not bit-identical to a run alone: after 3 s of random wheel commands, a
  copy at the run's own coordinates was 6e-16 m off (the shared floor's centre moved)
  and a copy 100 m away 3e-13 m (its coordinates round differently), and contacts
  amplify such differences; (b) shares one MjData: a
  BADQACC in one copy resets all B copies, so isolating it means saving all states
  before every step and re-stepping the others, and a warning's ``lastinfo`` names only
  the first offender, (c) runs on one core unless MuJoCo's engine thread pool splits
  each physics step (a sync per physics step, not per control period; not measured),
  and (d) is compiled anew for each batch: its B x m robots at ~35 ms each (22 s at
  B = 128) instead of one world per distinct run.
  ``mujoco.rollout`` (persistent ``Rollout`` pool) is stateless: every control step
  copies the full physics state in and nstep states out (cheap, as it turns out), but
  it returns no actuator forces (extras would need sensors added to the model) and no
  warning of its own per run, only a time that stops advancing. A Python thread pool
  over B MjData releases the GIL in ``mj_step`` but pays a GIL handoff per chunk and
  per-world Python copies; the same per-world loop on one thread is kept as the
  fallback engine (``engine="serial"``, mujoco < 3.17, bit-identical, one thread).
* Two cores: processes, not threads. Both split the physics, but in the batched loop
  (coopsim.batch: controller, comms, governor, safety filter) the physics is only about
  half of a dynamic tick's CPU time (46-53 % below), and threads leave everything else
  on one core: at most 1.3-1.4x on two cores. Worker processes (the sweep's local
  backend, one batch per worker) split all of it: the plant alone measured 1.96x on
  two processes (1.84-1.96x projected), and nothing in the loop is shared between
  workers. So sweeps run one
  batch of >= 8 runs per worker process with ``threads=1`` (the default, which never
  oversubscribes a pool of workers); ``threads=<cores>`` is for a single process that
  holds all B runs and has nothing else to run in parallel.

Numbers (benchmarks/bench_batch_physics.py --alternatives --loop, mujoco 4.0.1: fig05
dynamic, m = 5, dt = 10 ms = 5 physics steps, 2 s simulated, 8 robot masses cycled over
the B runs; CPU us per robot and control step, best of 3, one run on one machine: 2
cores shared with other jobs, load average 3-6):

                                         of the     2-core speedup (projected)
    B     raw  plant  plant/raw   loop  loop: physics  threads: plant, loop  processes
    1    29.1   42.0    1.44        -         -              1.54      -          -
    8    28.6   30.9    1.08      66.1      46 %             1.75    1.30       1.84
    32   28.0   29.3    1.05      56.9      51 %             1.88    1.34       1.84
    128  28.3   28.9    1.02      53.4      53 %             1.94    1.36       1.96

raw = ``Batch.step(nstep)`` over the same models after writing the same wheel targets,
no other Python work; plant = ``state()`` + ``step()`` + ``extras()``; loop = the whole
batched loop per robot-step; DynamicPlant at B = 1: 38.0 (1.31 of raw). (Since then the
safety filters' fast path runs for the whole batch at once, control/safety_batch.py: the
loop is 36.0, 31.3 and 29.7 us at B = 8, 32 and 128 against raw 27.3, 26.4 and 27.6, i.e.
1.32, 1.19 and 1.08 x raw, and physics is 79, 90 and 94 % of it; processes remain the
choice for two cores, threads now reach up to 1.65-1.89x.) The speedups are
projected from CPU times for idle cores (threads: plant1 / (plant1 - raw1 + raw2 / 2);
processes: plant1 / (their CPU / 2)), because the other jobs mostly held the second
core; in one quiet window (2-thread CPU / wall = 1.94) B = 32 measured, wall clock,
plant/raw 1.045, 2 threads 1.91x (projected 1.85), 2 processes 1.96x (projected 1.97).
The rejected designs cost the same per robot-step (raw, B = 8 / 32): one B x m model
28.7 / 30.6, a Python loop over B MjData 28.8 / 30.9, that loop on 2 Python threads
33.1 / 33.2, ``Rollout`` on 1 thread 29.1 / 29.4 and on 2 threads 31.5 / 29.7; so the
choice rests on isolation, exactness and per-run models, not on speed. Setup: each
distinct world costs ~0.2 s to build (dm_control parses robot.xml per robot), as a
DynamicPlant's does; runs with equal worlds share one.

GPU backend (MuJoCo Warp; nothing here imports it). A group's engine is the only part
that knows where the G states live: it exposes (G, nq) qpos, (G, nv) qvel, (G, nu) ctrl,
(G, na) act, (G, nu) actuator_force and (G, nwarning, 2) warning arrays and
``step(ids, nstep)``; a ``_WarpEngine`` with the same members would slot in beside
_BatchEngine and _SerialEngine (``engine="warp"``). It would compile the base model
once, ``mjw.put_model(model, batch_sizes={field: G})`` for the fields in which the
runs' models differ (``body_mass``, ``geom_friction``, ``actuator_forcerange``, ...: the
same per-run models set_models gets, compared field by field) and ``mjw.make_data(model,
nworld=G, nconmax=..., njmax=...)``; per control period copy ctrl (and act) to the
device, launch ``mjw.step`` nstep times as one captured CUDA graph, and copy qpos, qvel
and actuator_force back (a few hundred numbers per world; the pose arithmetic here stays
on the host). Frozen worlds: Warp steps all worlds, so the engine writes their saved
state back after the step. Health: no warning counters per world; its ``d.overflow``
bitmask (per world) fills the warning array, and the non-finite and runaway checks here
stay as they are. Its float32 physics is not bit-identical to a DynamicPlant run: a GPU
batch would be tested for statistical agreement instead.

Faults (coopsim.sim.faults, docs/FAULTS.md): a run with wheel, torque or friction faults
steps a model of its own (never shared with another run), changed at its fault ticks by
coopsim.physics.faults.ModelFaults as DynamicPlant changes its own, then handed to its
Batch again (``set_models``); sensor faults are drawn from each run's generator after its
pose noise, as DynamicPlant draws them.

Units and conventions are DynamicPlant's (:mod:`coopsim.physics.plant`): poses in
scenario units with unwrapped headings, commands (v1 [units/s], v2 [rad/s]).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, fields

import mujoco
import numpy as np

from coopsim.errors import ConfigError
from coopsim.physics.drive import (
    TorqueLaw,
    WheelDynamics,
    check_drive,
    torque_model,
    wheel_dynamics,
)
from coopsim.physics.from_scenario import robot_params, scenario_world
from coopsim.physics.plant import (
    FLY_HEIGHT,
    TILT_MAX,
    check_divisible,
    check_noise,
    describe_drive,
    runaway_cause,
    warning_cause,
    warning_robot,
)
from coopsim.physics.robot import RobotParams
from coopsim.physics.world import World
from coopsim.sim.plants import Plant

ENGINES = ("auto", "batch", "serial")
_TWO_PI = 2.0 * math.pi


class BatchDynamicPlant(Plant):
    """B runs' robots in MuJoCo: ``state()`` -> (B, m, 3), ``step(cmd, active)``.

    builts   the B runs (:class:`coopsim.build.Built`), unicycle robots, all with the
             same number of robots m and the same control step.
    rngs     one numpy Generator per run for its pose noise (what
             :func:`coopsim.physics.from_scenario.dynamic_plant` gets).
    drive    None: each run's ``robot.drive``; a name for all runs; or one per run.
    threads  threads of each group's ``mujoco.batch.Batch`` (the caller's included);
             results do not depend on it.
    engine   "batch" (mujoco.batch, mujoco >= 3.17), "serial" (a loop over one MjData
             per run, the fallback; one thread), or "auto" (batch where available).

    A run that diverges is recorded in ``failures`` (run -> (cause, robot)), with the
    causes and 1-based robots DynamicPlant raises, and is frozen: never stepped again,
    its state and poses as DynamicPlant leaves them when it raises (the last good pose
    after a MuJoCo warning). A run that fails already at construction (a warning of the
    initial forward pass, a tipped robot) is in ``failures`` from the start, and its
    first ``step`` in which it is active returns it as diverged (DynamicPlant raises
    from its constructor).
    """

    def __init__(
        self,
        builts: list,
        rngs: list[np.random.Generator],
        *,
        drive: str | list[str] | None = None,
        threads: int = 1,
        engine: str = "auto",
    ):
        builts, rngs = list(builts), list(rngs)
        drives = _check_runs(builts, rngs, drive)
        if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
            raise ConfigError("threads", "must be an integer >= 1", value=threads)
        self.engine = _engine(engine, threads)
        self.B, self.m = len(builts), builts[0].m
        self.control_step = float(builts[0].dt)
        self.threads = threads
        self.drives = drives
        self._failures: dict[int, tuple[str, int | None]] = {}
        self._failed = np.zeros(self.B, dtype=bool)
        self._unreported = np.zeros(self.B, dtype=bool)  # failed before their first step
        self._steps = np.zeros(self.B, dtype=np.int64)

        runs = _prepare(builts, drives)
        self._runs = runs
        self._rngs = rngs
        self._sensor = None  # the FaultState of sensor faults, or None
        self._model_faults: dict = {}  # run -> coopsim.physics.faults.ModelFaults
        self._physics_runs = [
            b for b, built in enumerate(builts) if built.faults is not None and built.faults.physics
        ]
        self._noise = []  # (run, std (3,), rng) of the runs with pose noise
        for b, (built, rng) in enumerate(zip(builts, rngs, strict=True)):
            phys = built.scenario.physics
            std, gen = check_noise((phys.pose_noise, phys.heading_noise), rng)
            if std is not None:
                self._noise.append((b, std, gen))
        keys: dict[tuple[str, int], list[int]] = {}
        for b, run in enumerate(runs):
            keys.setdefault((run.drive, run.nsub), []).append(b)
        engine_cls = _BatchEngine if self.engine == "batch" else _SerialEngine
        self._groups = [
            _Group(np.array(idx), [runs[b] for b in idx], self.control_step, engine_cls, threads)
            for idx in keys.values()
        ]
        self._whole = len(self._groups) == 1  # one group, runs in order: no scatter
        for g in self._groups:
            g.start(self)
        self._unreported = self._failed.copy()

    # -- the Plant interface with a leading batch axis ----------------------------------

    @property
    def time(self) -> np.ndarray:
        """(B,) simulated time of each run in s (control steps taken times dt)."""
        return self._steps * self.control_step

    @property
    def failures(self) -> dict[int, tuple[str, int | None]]:
        """run -> (cause, robot 1..m or None) of each run that diverged (DynamicPlant's
        causes: a MuJoCo warning, non-finite state, a runaway robot; and "MuJoCo error:
        ..." where MuJoCo raised, which DynamicPlant would propagate)."""
        return self._failures

    @property
    def failed(self) -> np.ndarray:
        """(B,) bool: the runs in ``failures`` (a copy)."""
        return self._failed.copy()

    def state(self) -> np.ndarray:
        """(B, m, 3) poses: x, y in scenario units, unwrapped heading in rad; with each
        run's pose noise drawn from its generator (not for failed runs), as DynamicPlant
        draws it: one (m, 3) draw per call."""
        out = self.true_state()
        for b, std, rng in self._noise:
            if not self._failed[b]:
                out[b] += rng.normal(0.0, std, size=(self.m, 3))
        st = self._sensor
        if st is not None:
            if st.bias is not None:
                out += st.bias
            if st.noise is not None:
                for b in np.flatnonzero(st.noise.any(axis=(1, 2)) & ~self._failed):
                    out[b] += self._rngs[b].standard_normal((self.m, 3)) * st.noise[b]
        return out

    def set_faults(self, state) -> None:
        """The faults from now on (a coopsim.sim.faults.FaultState, (B, ...) arrays): the
        sensor faults on ``state()``, the wheel, torque and friction faults in the models
        of the runs that have them (each its own model)."""
        self._sensor = state if state.has_sensor else None
        if not self._physics_runs:
            if state.has_physics:
                raise ConfigError("faults", "robot faults in runs built without them")
            return
        from coopsim.physics.faults import ModelFaults

        touched = set()
        for b in self._physics_runs:
            mf = self._model_faults.get(b)
            if mf is None:
                g, _ = self._where(b)
                mf = self._model_faults[b] = ModelFaults(self._runs[b].model, g.act, g.wheel_v)
            faults = state.robot_faults(b)
            mf.apply(faults["wheel"], faults["torque"], faults["friction"])
            touched.add(id(self._where(b)[0]))
        for g in self._groups:
            if id(g) in touched:
                g.sims.refresh([run.model for run in g.runs])

    def true_state(self) -> np.ndarray:
        """(B, m, 3) poses without measurement noise (what the record keeps)."""
        if self._whole:
            return self._groups[0].pose.copy()
        out = np.empty((self.B, self.m, 3))
        for g in self._groups:
            out[g.idx] = g.pose
        return out

    def step(self, cmd, active) -> np.ndarray:
        """Hold ``cmd`` (B, m, 2) = (v1 [units/s], v2 [rad/s]) for one control step in
        the runs where ``active`` (B,) is True and that have not failed; the others are
        not advanced (state, poses and extras stay as they were). Returns the (B,) bool
        mask of the runs that diverged in this step (their causes: ``failures``); never
        raises for a divergence."""
        cmd = np.asarray(cmd, dtype=float)
        if cmd.shape != (self.B, self.m, 2):
            raise ValueError(
                f"command must have shape ({self.B}, {self.m}, 2), got {cmd.shape}"
            )  # fmt: skip
        active = np.asarray(active)
        if active.shape != (self.B,) or active.dtype != bool:
            raise ValueError(
                f"active must be a ({self.B},) bool array, got {active.shape} {active.dtype}"
            )
        live = active & ~self._failed if self._failures else active
        diverged = np.zeros(self.B, dtype=bool)
        if self._unreported.any():  # failed at construction: reported once, when active
            diverged |= active & self._unreported
            self._unreported &= ~active
        for g in self._groups:
            sel = live if self._whole else live[g.idx]
            if sel.any():
                g.step(self, cmd if self._whole else cmd[g.idx], sel, diverged)
        return diverged

    def extras(self) -> dict[str, np.ndarray]:
        """DynamicPlant.extras() of every run with a leading B axis (fresh arrays):
        wheel_torque, wheel_speed, torque_saturated, speed_saturated (B, m, 2) and
        lateral_slip (B, m). A run not stepped in the last call keeps the values of the
        last step it took."""
        if self._whole:
            return self._groups[0].extras()
        parts = [(g.idx, g.extras()) for g in self._groups]
        out = {}
        for key, value in parts[0][1].items():
            full = np.empty((self.B, *value.shape[1:]), dtype=value.dtype)
            for idx, ex in parts:
                full[idx] = ex[key]
            out[key] = full
        return out

    def describe(self, b: int | None = None) -> list[dict] | dict:
        """:meth:`DynamicPlant.describe` of run ``b`` (the same keys and values), or the
        list of every run's when ``b`` is None."""
        if b is None:
            return [self.describe(i) for i in range(self.B)]
        run = self._runs[b]
        kd = None if run.kd is None else float(run.kd[0])
        args = (run.params, run.wheels, kd, self.control_step, run.physics_step)
        return describe_drive(*args, run.nsub, run.scale)

    # -- inspection ---------------------------------------------------------------------

    def model(self, b: int) -> mujoco.MjModel:
        """The MjModel run ``b`` steps (shared with the runs of the same world; read only)."""
        return self._runs[b].model

    def qpos(self, b: int) -> np.ndarray:
        """Run ``b``'s qpos (MuJoCo units), a live view: a write is its state at the next
        step (tests use it to force a divergence)."""
        g, i = self._where(b)
        return g.sims.qpos[i]

    def qvel(self, b: int) -> np.ndarray:
        """Run ``b``'s qvel, a live view (see :meth:`qpos`)."""
        g, i = self._where(b)
        return g.sims.qvel[i]

    # -- internals ----------------------------------------------------------------------

    def _where(self, b: int):
        for g in self._groups:
            hits = np.flatnonzero(g.idx == b)
            if len(hits):
                return g, int(hits[0])
        raise IndexError(f"run {b} is not in the batch (runs are 0..{self.B - 1})")

    def _fail(self, b: int, cause: str, robot: int | None, diverged=None) -> None:
        self._failed[b] = True
        self._failures[b] = (cause, robot)
        if diverged is not None:
            diverged[b] = True


@dataclass(frozen=True)
class _Run:
    """What one run steps: its world, its compiled model and drive data."""

    world: World
    model: mujoco.MjModel
    wheels: WheelDynamics
    kd: np.ndarray | None  # (m,) torque-drive feedback gains, None for the servo
    params: RobotParams
    drive: str
    nsub: int
    physics_step: float
    scale: float


def _check_runs(builts: list, rngs: list, drive) -> list[str]:
    """The runs' drives, after checking that the runs can share one batch."""
    if not builts:
        raise ConfigError("builts", "a batch needs at least one run")
    if len(rngs) != len(builts):
        raise ConfigError(
            "rngs", f"needs one Generator per run: {len(builts)} runs, {len(rngs)} generators"
        )
    first = builts[0]
    for b, built in enumerate(builts):
        if built.scenario.agents.model != "unicycle":
            raise ConfigError(
                "agents.model", f"run {b}: dynamic mode needs wheeled robots (unicycle)",
                value=built.scenario.agents.model, hint="run chained scenarios kinematic",
            )  # fmt: skip
        if built.m != first.m:
            raise ConfigError(
                "agents.initial_poses",
                f"run {b} has {built.m} robots and run 0 has {first.m}; a batch steps "
                "(B, m) arrays of one robot count",
                hint="batch the runs by their number of robots",
            )
        if built.dt != first.dt:
            raise ConfigError(
                "control_step",
                f"run {b} has control_step={built.dt:g} and run 0 {first.dt:g}; a batch "
                "ticks all its runs at one control step",
                hint="batch the runs by control_step",
            )
    if drive is None:
        drives = [built.scenario.robot.drive for built in builts]
    elif isinstance(drive, str):
        drives = [drive] * len(builts)
    else:
        drives = list(drive)
        if len(drives) != len(builts):
            raise ConfigError(
                "drive", f"one drive per run: {len(builts)} runs, {len(drives)} drives"
            )
    return [check_drive(d) for d in drives]


def _prepare(builts: list, drives: list[str]) -> list[_Run]:
    """Each run's world and model; runs with the same world and drive share them."""
    worlds: dict = {}
    models: dict = {}
    runs = []
    for b, (built, drive) in enumerate(zip(builts, drives, strict=True)):
        key = _world_key(built)
        if key not in worlds:
            worlds[key] = scenario_world(built, draw_path=False)
        world = worlds[key]
        phys = built.scenario.physics
        nsub = check_divisible(built.dt, phys.timestep)
        own = built.faults is not None and built.faults.physics  # its faults edit its model
        mkey = (key, drive, b) if own else (key, drive)
        if mkey not in models:
            models[mkey] = _compile(world, drive, float(phys.timestep))
        model, wheels, kd = models[mkey]
        runs.append(
            _Run(world, model, wheels, kd, world.params, drive, nsub, float(phys.timestep),
                 float(world.scale))
        )  # fmt: skip
    return runs


def _world_key(built) -> tuple:
    """What ``scenario_world(built, draw_path=False)`` builds the world from (equal keys:
    equal worlds); of the path, only its bounds size the floor."""
    scn = built.scenario
    phys = scn.physics
    tab = built.reference_table
    path = None
    if tab is not None and tab.pose is not None:
        path = np.concatenate([tab.pose[:, :2].min(axis=0), tab.pose[:, :2].max(axis=0)])
        path = path.tobytes()
    initial = np.ascontiguousarray(built.initial, dtype=float)
    return (initial.shape, initial.tobytes(), robot_params(scn), float(phys.scale),
            float(phys.timestep), bool(phys.collide_robots), path)  # fmt: skip


def _compile(world: World, drive: str, physics_step: float):
    """(model, wheels, kd) as DynamicPlant makes them for ``world`` and ``drive``."""
    p, h = world.params, world.handles
    if drive == "torque":
        model = torque_model(world.xml, h, limit=p.torque_limit)
    else:
        model = copy.deepcopy(world.model)
    model.opt.timestep = physics_step
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    wheels = wheel_dynamics(model, data, h)
    kd = None
    if drive == "torque":
        kd = wheels.translation_inertia * p.wheel_bandwidth
        act = np.stack([h.left_act, h.right_act], axis=1)
        model.actuator_biasprm[act, 2] = -kd[:, None]
    return model, wheels, kd


def _engine(engine: str, threads: int) -> str:
    if engine not in ENGINES:
        raise ConfigError("engine", f"must be one of {', '.join(ENGINES)}", value=engine)
    if engine == "serial":
        if threads != 1:
            raise ConfigError("threads", "the serial engine runs on one thread", value=threads)
        return engine
    try:
        from mujoco import batch  # noqa: F401
    except ImportError:
        if engine == "batch" or threads != 1:
            raise ConfigError(
                "engine", "needs mujoco >= 3.17 (mujoco.batch) for engine='batch' or "
                "threads > 1", value=mujoco.__version__,
                hint="pip install -U mujoco, or engine='serial' with threads=1",
            ) from None  # fmt: skip
        return "serial"
    return "batch"


def _concat_wheels(parts: list[WheelDynamics]) -> WheelDynamics:
    """One WheelDynamics over the robots of several runs (stacked along the robot axis)."""
    w = parts[0]
    stacked = {f.name: np.concatenate([getattr(w, f.name) for w in parts]) for f in fields(w)}
    return WheelDynamics(**stacked)


class _Group:
    """The runs of one drive and substep count: one engine, (G, m, .) arrays."""

    def __init__(self, idx: np.ndarray, runs: list[_Run], dt: float, engine_cls, threads: int):
        self.idx = idx  # (G,) the runs' positions in the batch
        self.runs = runs
        self.G = G = len(runs)
        r0 = runs[0]
        self.drive, self.nsub = r0.drive, r0.nsub
        h = self.handles = r0.world.handles
        m = h.m
        self.free_q = h.free_qpos[:, None] + np.arange(7)  # (m, 7)
        self.free_v = h.free_qvel[:, None] + np.arange(3)  # (m, 3)
        self.wheel_v = np.stack([h.left_qvel, h.right_qvel], axis=1)  # (m, 2)
        self.act = np.stack([h.left_act, h.right_act], axis=1)  # (m, 2) actuator ids
        self.ctrl_cols = self.act.ravel()  # ctrl columns in (robot, side) order
        if np.array_equal(self.ctrl_cols, np.arange(2 * m)):  # as build_world orders them
            self.ctrl_cols = slice(0, 2 * m)  # a slice writes faster than an index array
        self.act_cols = r0.model.actuator_actadr[self.act].ravel()  # activation columns
        if np.array_equal(self.act_cols, np.arange(2 * m)):
            self.act_cols = slice(0, 2 * m)
        self.sims = engine_cls([run.model for run in runs], threads)

        params = [run.params for run in runs]
        scale = np.array([run.scale for run in runs])
        r = np.array([p.wheel_radius for p in params])
        half_track = np.array([p.track / 2 for p in params])

        def col(values):  # (G,) -> (G, 1, 1)
            return np.asarray(values, dtype=float)[:, None, None]

        # DynamicPlant's constants, per run, in the same arithmetic (bit-identical).
        self.ik_v1 = np.stack([scale / r, scale / r], axis=1)[:, None, :]  # (G, 1, 2)
        self.ik_v2 = np.stack([-half_track / r, half_track / r], axis=1)[:, None, :]
        self.inv_scale = col(1.0 / scale)
        self.limit = col([p.wheel_speed_limit for p in params])
        self.torque_limit = col([p.torque_limit for p in params])
        self.kv = col([p.wheel_kv for p in params])
        self.z_lo = -r[:, None]  # (G, 1)
        self.z_hi = (r + FLY_HEIGHT)[:, None]
        # the headings unwrap from the initial ones (x, y: until the first pose update)
        self.pose = np.stack([run.world.initial_poses for run in runs]).astype(float)
        self.targets = np.zeros((G, m, 2))
        self.w_start = self.sims.qvel[:, self.wheel_v]
        self.q = np.zeros((G, m, 7))
        self.sq = np.zeros((G, m, 4))
        self.law = None
        if self.drive == "torque":
            self.act_in = np.zeros((G * m, 2))
            self.ctrl_in = np.zeros((G * m, 2))
            w0 = self.w_start.reshape(G * m, 2)
            self.law = TorqueLaw(
                _concat_wheels([run.wheels for run in runs]),
                np.concatenate([run.kd for run in runs]),
                dt, r0.physics_step, self.limit.repeat(m, axis=1).ravel(), w0,
            )  # fmt: skip
            self.law.reference(w0, self.act_in, self.ctrl_in)  # hold the start: no torque
            self.sims.ctrl[:, self.ctrl_cols] = self.ctrl_in.reshape(G, 2 * m)
            self.sims.act[:, self.act_cols] = self.act_in.reshape(G, 2 * m)

    def start(self, plant: BatchDynamicPlant) -> None:
        """The checks DynamicPlant's constructor makes, failing runs instead of raising."""
        every = np.ones(self.G, dtype=bool)
        ok = self._warnings(plant, every, None)
        self._update_pose(ok)
        self._health(plant, ok, None)

    def step(self, plant: BatchDynamicPlant, cmd, sel: np.ndarray, diverged) -> None:
        whole = bool(sel.all())
        targets = np.multiply(cmd[:, :, :1], self.ik_v1)
        targets += cmd[:, :, 1:] * self.ik_v2
        w_start = self.sims.qvel[:, self.wheel_v]
        if whole:
            self.targets, self.w_start = targets, w_start
        else:
            mask = sel[:, None, None]
            np.copyto(self.targets, targets, where=mask)
            np.copyto(self.w_start, w_start, where=mask)
        if self.law is None:
            values = targets.reshape(self.G, -1)
        else:
            sel = self._torque_inputs(plant, targets, sel, whole, diverged)
            whole = whole and bool(sel.all())
            values = self.ctrl_in.reshape(self.G, -1)
        if whole:
            self.sims.ctrl[:, self.ctrl_cols] = values
        else:
            rows = np.flatnonzero(sel)
            if not len(rows):
                return
            _set_rows(self.sims.ctrl, rows, self.ctrl_cols, values[rows])
        errors = self.sims.step(None if whole else sel, self.nsub)
        for i, message in errors.items():  # MuJoCo raised: that run kept its state
            plant._fail(int(self.idx[i]), f"MuJoCo error: {message}", None, diverged)
            sel[i] = whole = False
        if whole and plant._whole:
            plant._steps += 1
        else:
            plant._steps[self.idx[sel]] += 1
        ok = self._warnings(plant, sel, diverged)
        self._update_pose(ok)
        self._health(plant, ok, diverged)

    def extras(self) -> dict[str, np.ndarray]:
        """DynamicPlant.extras() with a leading G axis."""
        sims = self.sims
        torque = sims.actuator_force[:, self.act]  # (G, m, 2)
        q, sq = self.q, self.sq
        left_x = 2.0 * (q[..., 4] * q[..., 5] - q[..., 3] * q[..., 6])
        left_y = 1.0 - 2.0 * (sq[..., 1] + sq[..., 3])
        vel = sims.qvel[:, self.free_v]
        limit = self.torque_limit
        if self.law is None:
            w_ref = np.maximum(np.minimum(self.targets, self.limit), -self.limit)
            demand = self.kv * (w_ref - self.w_start)
        else:
            # the activation as the step started (as DynamicPlant keeps it)
            act = self.act_in
            w_start = self.w_start.reshape(-1, 2)
            demand = self.law.demand(act, self.ctrl_in, w_start).reshape(self.G, -1, 2)
        return {
            "wheel_torque": torque,
            "wheel_speed": sims.qvel[:, self.wheel_v],
            "torque_saturated": (np.abs(demand) >= limit) | (np.abs(torque) >= limit * (1 - 1e-9)),
            "speed_saturated": np.abs(self.targets) > self.limit,
            "lateral_slip": vel[..., 0] * left_x + vel[..., 1] * left_y,
        }

    # -- internals ----------------------------------------------------------------------

    def _torque_inputs(self, plant, targets, sel, whole, diverged) -> np.ndarray:
        """The torque law's inputs for the selected runs; the runs whose wheel command is
        not finite fail (DynamicPlant raises before stepping). Returns the runs to step."""
        law, m = self.law, self.handles.m
        if not whole:
            saved = (law.w_prev, law.feedforward, self.act_in.copy(), self.ctrl_in.copy())
        w_new = law.reference(targets.reshape(-1, 2), self.act_in, self.ctrl_in)
        if not whole:  # the runs not stepped keep their law's state and inputs
            keep = np.repeat(~sel, m)[:, None]
            for now, before in zip((law.w_prev, law.feedforward, self.act_in, self.ctrl_in),
                                   saved, strict=True):  # fmt: skip
                np.copyto(now, before, where=keep)
        bad = sel & ~np.isfinite(w_new.reshape(self.G, -1).sum(axis=1))
        if bad.any():  # NaN survives the clamp (inf does not)
            sel = sel & ~bad
            for i in np.flatnonzero(bad):
                rows = ~np.isfinite(w_new.reshape(self.G, m, 2)[i]).all(axis=1)
                plant._fail(int(self.idx[i]), "non-finite wheel command", _first(rows), diverged)
        acts = self.act_in.reshape(self.G, -1)
        if sel.all():
            self.sims.act[:, self.act_cols] = acts
        else:
            rows = np.flatnonzero(sel)
            _set_rows(self.sims.act, rows, self.act_cols, acts[rows])
        return sel

    def _warnings(self, plant, sel: np.ndarray, diverged) -> np.ndarray:
        """The selected runs without a MuJoCo warning; the others fail (their pose stays
        the last good one: MuJoCo has reset their state)."""
        number = self.sims.warning[:, :, 1]
        if not number.any():
            return sel
        warned = sel & number.any(axis=1)
        for i in np.flatnonzero(warned):
            kind = int(np.flatnonzero(number[i])[0])
            info = int(self.sims.warning[i, kind, 0])
            robot = warning_robot(self.runs[i].model, self.handles, self.act, kind, info)
            plant._fail(int(self.idx[i]), warning_cause(kind, info), robot, diverged)
        return sel & ~warned

    def _update_pose(self, ok: np.ndarray) -> None:
        """DynamicPlant._update_pose for the runs ``ok``, in the same arithmetic."""
        q = self.sims.qpos[:, self.free_q]  # (G, m, 7)
        xy = q[..., :2] * self.inv_scale
        sq = q[..., 3:] * q[..., 3:]  # w^2, x^2, y^2, z^2
        half_xx = 0.5 - (sq[..., 2] + sq[..., 3])
        half_xy = q[..., 4] * q[..., 5] + q[..., 3] * q[..., 6]
        theta = self.pose[..., 2]
        change = np.arctan2(half_xy, half_xx) - theta
        change += math.pi
        theta = theta + (np.remainder(change, _TWO_PI, out=change) - math.pi)
        if ok.all():
            self.pose[..., :2] = xy
            self.pose[..., 2] = theta
            self.q, self.sq = q, sq
            return
        rows = ok[:, None]
        np.copyto(self.pose[..., :2], xy, where=rows[:, :, None])
        np.copyto(self.pose[..., 2], theta, where=rows)
        np.copyto(self.q, q, where=rows[:, :, None])
        np.copyto(self.sq, sq, where=rows[:, :, None])

    def _health(self, plant, ok: np.ndarray, diverged) -> None:
        """DynamicPlant._check_health for the runs ``ok``: finite state, no runaway."""
        sims = self.sims
        tilt = self.sq[..., 1] + self.sq[..., 2]  # (G, m)
        z = self.q[..., 2]
        if (
            math.isfinite(sims.qpos.sum() + sims.qvel.sum())
            and tilt.max() <= TILT_MAX
            and (self.z_lo <= z).all()
            and (z <= self.z_hi).all()
        ):
            return  # every run healthy (frozen ones included): the common case
        finite = np.isfinite(sims.qpos.sum(axis=1) + sims.qvel.sum(axis=1))
        for i in np.flatnonzero(ok & ~finite):
            bad = ~np.isfinite(sims.qpos[i, self.free_q]).all(axis=1)
            plant._fail(int(self.idx[i]), "non-finite qpos/qvel", _first(bad), diverged)
        ok = ok & finite
        good = ((tilt <= TILT_MAX) & (self.z_lo <= z) & (z <= self.z_hi)).all(axis=1)
        for i in np.flatnonzero(ok & ~good):
            tipped = ~(tilt[i] <= TILT_MAX)
            low, high = z[i] < self.z_lo[i], z[i] > self.z_hi[i]
            cause = runaway_cause(tipped, low, high)
            plant._fail(int(self.idx[i]), cause, _first(tipped | low | high), diverged)


def _set_rows(array: np.ndarray, rows: np.ndarray, cols, values: np.ndarray) -> None:
    """array[rows, cols] = values, ``cols`` a slice or an index array."""
    if isinstance(cols, slice):
        array[rows, cols] = values
    else:
        array[np.ix_(rows, cols)] = values


def _first(bad: np.ndarray) -> int | None:
    """The first robot (1-based) flagged in ``bad`` (m,), or None."""
    idx = np.flatnonzero(bad)
    return int(idx[0]) + 1 if len(idx) else None


class _BatchEngine:
    """The group's runs in one mujoco.batch.Batch: live (G, .) views of their states."""

    def __init__(self, models: list[mujoco.MjModel], threads: int):
        from mujoco import batch

        self._b = b = batch.Batch(models[0], len(models), nthread=threads)
        if any(model is not models[0] for model in models[1:]):
            b.set_models(models)
        self._error = batch.SimulationError
        self.actuator_force = b.bind("actuator_force")  # copied out after every call
        b.reset()  # mj_resetData and mj_forward: DynamicPlant's MjData and mj_forward
        self.qpos, self.qvel = b.bind("qpos"), b.bind("qvel")
        self.ctrl, self.act = b.bind("ctrl"), b.bind("act")
        self.warning = b.warning  # (G, mjNWARNING, 2): lastinfo, number

    def refresh(self, models: list[mujoco.MjModel]) -> None:
        """The runs' models after one was edited (a fault): the Batch reads them again."""
        self._b.set_models(list(models))

    def step(self, ids, nstep: int) -> dict[int, str]:
        """``nstep`` mj_step of the runs ``ids`` (a (G,) mask, or None for all); returns
        the messages of the runs in which MuJoCo raised (they kept their state)."""
        try:
            self._b.step(ids, nstep)
        except self._error as exc:
            return {int(i): self._b.error(int(i)) for i in exc.ids}
        return {}


class _SerialEngine:
    """The fallback: one MjData per run, stepped in a Python loop; the same (G, .)
    arrays as _BatchEngine, loaded into each MjData before its step and saved after."""

    def __init__(self, models: list[mujoco.MjModel], threads: int):
        self._models = models
        self._datas = [mujoco.MjData(model) for model in models]
        for model, data in zip(models, self._datas, strict=True):
            mujoco.mj_forward(model, data)
        d = self._datas
        self.qpos = np.stack([x.qpos for x in d])
        self.qvel = np.stack([x.qvel for x in d])
        self.ctrl = np.stack([x.ctrl for x in d])
        self.act = np.stack([x.act for x in d])
        self.actuator_force = np.stack([x.actuator_force for x in d])
        self.warning = np.zeros((len(d), d[0].warning.number.shape[0], 2), dtype=np.int32)
        for i in range(len(d)):
            self._save(i)

    def refresh(self, models: list[mujoco.MjModel]) -> None:
        """Nothing to do: each MjData steps its run's model itself."""

    def step(self, ids, nstep: int) -> dict[int, str]:
        errors = {}
        todo = range(len(self._datas)) if ids is None else np.flatnonzero(ids)
        for i in todo:
            data = self._datas[i]
            data.qpos[:], data.qvel[:] = self.qpos[i], self.qvel[i]
            data.ctrl[:], data.act[:] = self.ctrl[i], self.act[i]
            try:
                mujoco.mj_step(self._models[i], data, nstep=nstep)
            except mujoco.FatalError as exc:
                errors[int(i)] = str(exc)
                continue
            self._save(i)
        return errors

    def _save(self, i: int) -> None:
        data = self._datas[i]
        self.qpos[i], self.qvel[i] = data.qpos, data.qvel
        self.ctrl[i], self.act[i] = data.ctrl, data.act
        self.actuator_force[i] = data.actuator_force
        self.warning[i, :, 0] = data.warning.lastinfo
        self.warning[i, :, 1] = data.warning.number
