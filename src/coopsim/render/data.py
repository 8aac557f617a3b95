"""A finished run, as the renderer needs it, and its state sampled at video frame times.

Pure numpy (no mujoco, no OpenGL): :func:`load_run` reads an output folder
(``summary.json`` + ``trajectory.npz``, see :mod:`coopsim.runner`), rebuilds the
communication graphs from the resolved scenario, and :class:`Sampler` gives the state
shown in each frame. Positions are scenario units here; the scene multiplies them by
``SavedRun.scale`` (metres per unit).

Sampling. Frame i of a video at ``fps`` frames per second and playback ``speed``
(simulated seconds per video second) shows simulated time ``t_i = i * speed / fps``,
for i = 0 .. N-1 with ``N = max(1, round(t_end * fps / speed))``: a video of duration
t_end / speed holds exactly that many frames, and frame i is the state at the start of
its display interval. Poses (heading unwrapped) are interpolated linearly between the
recorded ticks; per-step quantities (active graph, message ages) are held from the
tick at or before ``t_i`` (zero-order hold, as the controller holds them).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from coopsim.constants import robot_colors as palette
from coopsim.errors import ConfigError, RenderError

MAX_TRAIL_GEOMS = 3000  # trail segments over all robots (software rendering budget)
MIN_TRAIL_SEGMENTS = 20  # per robot, whatever the number of robots


@dataclass(frozen=True)
class SavedRun:
    """One finished run (scenario units, radians, seconds)."""

    out_dir: Path
    name: str
    mode: str
    status: str
    problem: str  # "stationary" (Problem 1) or "tracking" (Problem 2)
    dt: float
    t: np.ndarray  # (K+1,)
    poses: np.ndarray  # (K+1, m, 3) x, y, theta (unwrapped)
    graph: np.ndarray  # (K,) active graph index, -1 = proximity graph
    formation: np.ndarray | None  # (m, 2) offsets as given
    ref_pose: np.ndarray | None  # (K+1, 3) desired centre pose (tracking runs)
    formation_error: np.ndarray | None  # (K+1,)
    delay: float  # comms.delay, s
    channel: str  # the comms channel in words: delay, jitter, loss (channel_label)
    scale: float  # metres per scenario unit
    robot: dict  # robot parameter overrides (RobotParams fields)
    edge_sets: list[tuple[np.ndarray, np.ndarray]]  # per graph index: (src, dst) nodes
    node_offset: int  # 1 when node 0 is the virtual agent, else 0
    proximity: object | None  # coopsim.sim.comms.ProximityTopology, for proximity runs
    n_graphs: int
    faults: object | None = None  # coopsim.sim.faults.FaultPlan of the run, or None

    @property
    def m(self) -> int:
        return int(self.poses.shape[1])

    @property
    def t_end(self) -> float:
        return float(self.t[-1])


def load_run(out_dir: str | Path) -> SavedRun:
    """Read a run's output folder; RenderError if it cannot be shown (chained, broken)."""
    out = Path(out_dir)
    summary_path, traj_path = out / "summary.json", out / "trajectory.npz"
    for p in (summary_path, traj_path):
        if not p.is_file():
            raise ConfigError(
                "OUTPUT_DIR",
                f"{out} is not a finished coopsim run: {p.name} is missing",
                hint="give the folder that `coopsim run` wrote (it holds summary.json and "
                "trajectory.npz)",
            )
    try:
        summary = json.loads(summary_path.read_text())
        scn_dict = summary["resolved_scenario"]
    except (json.JSONDecodeError, KeyError, TypeError) as exc:
        raise ConfigError(
            "OUTPUT_DIR", f"{summary_path} is not a coopsim summary ({exc})"
        ) from None
    if scn_dict.get("agents", {}).get("model") == "chained":
        raise RenderError(
            f"{out}: run {scn_dict.get('name')!r} has chained-form agents (agents.model: "
            "chained), which have no robots and no poses to show; only wheeled-robot "
            "(unicycle) runs can be rendered. Its states are plotted in states.png"
        )
    from coopsim.build import topology_of
    from coopsim.config import parse_scenario

    scn = parse_scenario(scn_dict, source=str(summary_path))
    with np.load(traj_path) as npz:
        arrays = {k: npz[k] for k in npz.files}
    t, poses = arrays["t"], arrays["state"]
    if poses.ndim != 3 or poses.shape[2] != 3 or len(t) < 1:
        raise RenderError(f"{traj_path}: expected state of shape (K+1, m, 3), got {poses.shape}")
    k_ok = _finite_prefix(poses)
    if k_ok == 0:
        raise RenderError(f"{traj_path}: the first recorded pose is not finite; nothing to show")
    graphs, topology = topology_of(scn)
    from coopsim.faults import plan_of

    return SavedRun(
        out_dir=out,
        name=scn.name,
        mode=str(summary.get("mode", "?")),
        status=str(summary.get("status", "?")),
        problem=scn.problem,
        dt=float(scn.control_step),
        t=t[:k_ok],
        poses=poses[:k_ok],
        graph=arrays["graph"][: max(k_ok - 1, 0)].astype(int),
        formation=arrays.get("formation"),
        ref_pose=arrays["ref_pose"][:k_ok] if "ref_pose" in arrays else None,
        formation_error=(
            arrays["metric_formation_error"][:k_ok] if "metric_formation_error" in arrays else None
        ),
        delay=float(scn.comms.delay),
        channel=channel_label(scn.comms),
        scale=float(scn.physics.scale),
        robot=scn.robot.model_dump(exclude={"drive"}, exclude_none=True),
        edge_sets=[g.edge_arrays()[:2] for g in graphs],
        node_offset=1 if scn.virtual_agent is not None else 0,
        proximity=topology if scn.proximity is not None else None,
        n_graphs=len(graphs),
        faults=plan_of(scn, topology),
    )


def _finite_prefix(poses: np.ndarray) -> int:
    """Number of leading ticks whose poses are all finite (a diverged run may end badly)."""
    bad = np.flatnonzero(~np.isfinite(poses).all(axis=(1, 2)))
    return int(bad[0]) if bad.size else len(poses)


def frame_count(t_end: float, fps: float, speed: float = 1.0) -> int:
    """N = max(1, round(t_end * fps / speed)) frames (see the module docstring)."""
    return max(1, round(t_end * fps / speed))


def frame_times(t_end: float, fps: float, speed: float = 1.0) -> np.ndarray:
    """Simulated time shown by each frame: i * speed / fps, clipped to [0, t_end]."""
    n = frame_count(t_end, fps, speed)
    return np.minimum(np.arange(n) * (speed / fps), t_end)


def robot_colors(m: int) -> np.ndarray:
    """(m, 3) RGB colours in [0, 1], robot j at row j - 1: the palette of every plot and
    video (:func:`coopsim.constants.robot_colors`)."""
    return np.array(palette(m), dtype=float).reshape(m, 3)


def channel_label(comms) -> str:
    """The comms channel in a few words, for the status line: the delay (and jitter),
    and the loss model with its mean loss rate: "loss 5%" (Bernoulli) or "bursty loss
    9.1%" (Gilbert-Elliott: the stationary rate pi_good loss_good + pi_bad loss_bad, with
    pi_bad = p_gb / (p_gb + p_bg))."""
    text = f"delay {comms.delay:g} s" if comms.delay > 0 else "no delay"
    if comms.jitter > 0:
        text += f" + jitter {comms.jitter:g} s"
    loss = comms.loss
    if loss is None:
        return text
    if loss.model == "bernoulli":
        return text + (f" | loss {100 * loss.p:.2g}%" if loss.p > 0 else " | no loss")
    flow = loss.p_good_to_bad + loss.p_bad_to_good
    bad = loss.p_good_to_bad / flow if flow > 0 else 0.0
    rate = (1 - bad) * loss.loss_good + bad * loss.loss_bad
    return text + f" | bursty loss {100 * rate:.2g}%"


@dataclass(frozen=True)
class FrameState:
    """What one frame shows (scenario units and radians; wheel angles in rad)."""

    t: float
    poses: np.ndarray  # (m, 3)
    wheels: np.ndarray  # (m, 2) left, right wheel angles
    graph: int  # active graph index, -1 = proximity
    edges: tuple[np.ndarray, np.ndarray]  # (src, dst) node indices (virtual agent = 0)
    ghosts: np.ndarray | None  # (m, 3) where each robot should be, or None
    centre: np.ndarray | None  # (3,) desired centre pose (tracking), or None
    formation_error: float | None
    trail: list[np.ndarray]  # per robot, (k, 2) trail points ending at its position
    faults: tuple[str, ...] = ()  # the faults active now, in words (status line)
    robot_tags: tuple[str, ...] = ()  # per robot, what is wrong with it now ("" if nothing)


class Sampler:
    """Samples a :class:`SavedRun` at arbitrary times (see the module docstring)."""

    def __init__(self, run: SavedRun, wheel_radius: float, half_track: float, trail_segments=120):
        """``trail_segments``: at most this many line segments per robot's trail."""
        self.run = run
        self._wheels = wheel_angles(run.poses, run.scale, wheel_radius, half_track)
        n_seg = int(np.clip(MAX_TRAIL_GEOMS // max(run.m, 1), MIN_TRAIL_SEGMENTS, trail_segments))
        self._trail = [trail_ticks(run.poses[:, j, :2], n_seg) for j in range(run.m)]
        self._offsets = (
            None if run.formation is None else run.formation - run.formation.mean(axis=0)
        )

    def _index(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k_last = len(self.run.t) - 1
        x = np.clip(np.asarray(t, dtype=float) / self.run.dt, 0.0, k_last)
        i0 = np.minimum(np.floor(x + 1e-9).astype(int), max(k_last - 1, 0))
        return i0, np.clip(x - i0, 0.0, 1.0)

    def _lerp(self, a: np.ndarray, t) -> np.ndarray:
        if len(a) == 1:
            return np.broadcast_to(a[0], (*np.shape(t), *a.shape[1:])).copy()
        i0, f = self._index(t)
        f = f.reshape(f.shape + (1,) * (a.ndim - 1))
        return a[i0] * (1 - f) + a[i0 + 1] * f

    def poses_at(self, t) -> np.ndarray:
        return self._lerp(self.run.poses, t)

    def tick(self, t: float) -> int:
        """The control tick at or before t (for held quantities)."""
        return int(min(math.floor(t / self.run.dt + 1e-9), len(self.run.t) - 1))

    def at(self, t: float) -> FrameState:
        run = self.run
        poses = self.poses_at(t)
        k = self.tick(t)
        gi = int(run.graph[min(k, len(run.graph) - 1)]) if len(run.graph) else 0
        if gi < 0 and run.proximity is not None:
            es = run.proximity.at(k, run.poses[k])[1]
            edges = (es.src, es.dst)
        else:
            edges = run.edge_sets[gi] if run.edge_sets else (np.zeros(0, int),) * 2
        faults, tags = (), ()
        if run.faults is not None:
            edges, faults, tags = fault_view(run.faults, k, edges, run.m)
        centre = None if run.ref_pose is None else self._lerp(run.ref_pose, t)
        ghosts = None
        if self._offsets is not None:
            if centre is not None:  # tracking: around the desired centre, eq. (60)-(62)
                c, heading = centre[:2], centre[2]
            else:  # Problem 1: around the current centroid, eq. (57)
                c = poses[:, :2].mean(axis=0)
                heading = math.atan2(np.sin(poses[:, 2]).mean(), np.cos(poses[:, 2]).mean())
            ghosts = np.column_stack([c + self._offsets, np.full(run.m, heading)])
        err = None if run.formation_error is None else float(self._lerp(run.formation_error, t))
        k_now = t / run.dt + 1e-9
        trail = []
        for j, ticks in enumerate(self._trail):
            done = ticks[: int(np.searchsorted(ticks, k_now, side="right"))]
            trail.append(np.vstack([run.poses[done, j, :2], poses[j, :2]]))
        return FrameState(
            t=float(t),
            poses=poses,
            wheels=self._lerp(self._wheels, t),
            graph=gi,
            edges=edges,
            ghosts=ghosts,
            centre=centre,
            formation_error=err,
            trail=trail,
            faults=faults,
            robot_tags=tags,
        )


def fault_view(plan, k: int, edges, m: int):
    """At tick k: the links that still carry messages (not down, no robot that left),
    the active faults in words, and a tag per robot (coopsim.sim.faults.TAGS)."""
    from coopsim.sim.faults import TAGS

    active = plan.active(k)
    src, dst = edges
    up = plan.node_up(k)
    down = plan.links_down(k)
    keep = up[src] & up[dst]
    if down:
        keep &= np.array([(int(a), int(b)) not in down for a, b in zip(src, dst, strict=True)],
                         dtype=bool)  # fmt: skip
    tags = [""] * m
    for e in active:
        for r in e.robots:
            if e.kind in TAGS and not tags[r]:
                tags[r] = TAGS[e.kind]
    return (src[keep], dst[keep]), tuple(e.label() for e in active), tuple(tags)


def trail_ticks(xy: np.ndarray, n_seg: int) -> np.ndarray:
    """Ticks at which a path (K+1, 2) is sampled for its trail: equal arc lengths.

    The trail of frame t is the path at these ticks up to t, then the pose at t: a fixed
    set of points (it does not shimmer from frame to frame), dense where the robot moves
    fast and none where it stands still.
    """
    step = np.hypot(*np.diff(xy, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(step)])
    if s[-1] <= 0:
        return np.zeros(1, dtype=int)
    ticks = np.searchsorted(s, np.linspace(0.0, s[-1], n_seg + 1), side="left")
    return np.unique(np.concatenate([[0], np.minimum(ticks, len(xy) - 1)]))


def wheel_angles(poses: np.ndarray, scale: float, r: float, half_track: float) -> np.ndarray:
    """(K+1, m, 2) left/right wheel angles that roll without slip along the poses.

    Per tick the axle point moves ds (metres, along the mean heading) and turns dtheta;
    the wheels turn by (ds -+ dtheta * half_track) / r, the inverse of eq. (56).
    """
    d = np.diff(poses, axis=0)
    th = poses[:-1, :, 2] + d[..., 2] / 2
    ds = (d[..., 0] * np.cos(th) + d[..., 1] * np.sin(th)) * scale
    dl = (ds - d[..., 2] * half_track) / r
    dr = (ds + d[..., 2] * half_track) / r
    out = np.zeros((*poses.shape[:2], 2))
    out[1:, :, 0] = np.cumsum(dl, axis=0)
    out[1:, :, 1] = np.cumsum(dr, axis=0)
    return out
