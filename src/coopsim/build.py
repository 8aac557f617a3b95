"""From a validated :class:`~coopsim.config.Scenario` to the objects the loop runs.

Cross-field checks live here, each with the field path in its message: node numbers
in range, delays and switching instants on the control grid, the parameters each
controller needs. Nothing here simulates; :mod:`coopsim.runner` does.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from coopsim.config import GraphSpec, Scenario
from coopsim.control.base import Controller, VirtualLaw
from coopsim.errors import ConfigError
from coopsim.faults import plan_of
from coopsim.model.chained import centroid_offsets
from coopsim.model.graphs import Digraph
from coopsim.model.reference import ChainedReference, ReferenceTable, UnicycleReference
from coopsim.sim.comms import (
    ChannelSpec,
    FixedTopology,
    Network,
    ProximityTopology,
    SwitchingTopology,
    Topology,
    paper64_rule,
    periodic_rule,
    steps_of,
    times_rule,
)
from coopsim.sim.continuous import StreamChannel
from coopsim.sim.faults import FaultPlan
from coopsim.sim.governor import Clock, Governor, wheel_map


@dataclass(frozen=True)
class Built:
    """Everything a run needs, derived once from the scenario (never changed after).

    Shapes: m agents, chained order n, K = ``steps`` control ticks of ``dt`` seconds.
    ``initial`` is the plant's initial state, poses (m, 3) (x, y in scenario units, theta
    in rad) or chained states (m, n); ``offsets`` (m, 2) are those (58) or (62) uses,
    ``formation`` (m, 2) the formation as given. ``reference_table`` is the desired
    trajectory on the K + 1 ticks (tracking scenarios).
    """

    scenario: Scenario
    m: int
    n: int
    dt: float  # s
    steps: int
    graphs: list[Digraph]  # agent graphs (augmented with node 0 when virtual)
    topology: Topology
    channel: ChannelSpec | StreamChannel  # StreamChannel (s) for control_hold: continuous
    mu: np.ndarray | None  # [mu_3..mu_n] (Problem 1)
    alpha: list[float] | None  # [alpha_3..alpha_n] (Problem 2)
    virtual: VirtualLaw | None
    offsets: np.ndarray | None
    formation: np.ndarray | None
    initial: np.ndarray
    reference: ChainedReference | UnicycleReference | None = None
    reference_table: ReferenceTable | None = None
    faults: FaultPlan | None = None  # the scenario's faults in ticks (coopsim.faults)

    @property
    def n_nodes(self) -> int:
        """Nodes of the network: the agents, plus the virtual agent 0 when present."""
        return self.m + (self.virtual is not None)

    @property
    def controller_step(self) -> float:
        """The controller's clock advance per tick at full rate, s: dt / physics.time_scale
        (the grid of the reference table and of the sigma-process' hold)."""
        return self.dt / self.scenario.physics.time_scale

    def reference_at(self, s: np.ndarray) -> dict[str, np.ndarray]:
        """The reference at controller times ``s`` (K,): qd (K, n), w (K, n-1), w2 (K,) and,
        for robots, the desired pose (K, 3). Empty without a reference."""
        tab = self.reference_table
        if tab is None:
            return {}
        at = tab.at(s)
        out = {"qd": at.qd, "w": at.w, "w2": at.w2}
        if at.pose is not None:
            out["pose"] = at.pose
        return out


# --- graphs --------------------------------------------------------------------------


def agent_graph(spec: GraphSpec, m: int, where: str) -> Digraph:
    """A graph among the m agents (0-based), from a GraphSpec in user numbering.

    ``directed`` unset: an edge list is taken as given (each [l, j] one-way), a named
    family is undirected. ``directed: false`` on an edge list adds every reverse edge
    [j, l] with the weight of [l, j]. A reverse edge also listed explicitly is merged
    when its weight is the same (an undirected edge written from both ends is still one
    edge) and an error when it differs: an undirected graph has one weight per edge, so
    b_jl != b_lj contradicts ``directed: false``.
    """
    directed = spec.directed is not False if spec.family == "edges" else bool(spec.directed)
    w = spec.weights
    if spec.family != "edges" and isinstance(w, list):
        raise ConfigError(f"{where}.weights", "a named family takes a single weight", value=w)
    if spec.family == "star" and not 1 <= spec.center <= m:
        raise ConfigError(f"{where}.center", f"must be a robot 1..{m}", value=spec.center)
    if spec.family != "edges":
        center = spec.center if spec.family == "star" else None
        return _family_graph(spec.family, m, directed, float(w), center)
    edges = []
    for i, (a, b) in enumerate(spec.edges):
        for node in (a, b):
            if node == 0:
                raise ConfigError(
                    f"{where}.edges[{i}]",
                    "node 0 is the virtual agent; its links are declared under "
                    "virtual_agent.to (with virtual_agent.weight), not in the graph",
                    value=[a, b],
                )
            if not 1 <= node <= m:
                raise ConfigError(
                    f"{where}.edges[{i}]",
                    f"node {node} is not a robot; robots are 1..{m}",
                    value=[a, b],
                )
        edges.append((a - 1, b - 1))
    if not directed:  # add each reverse edge, merging those listed explicitly
        if isinstance(w, list) and len(w) != len(edges):
            raise ConfigError(
                f"{where}.weights",
                f"has {len(w)} weights for {len(edges)} edges; give one per edge as listed",
                value=w,
            )
        ws = w if isinstance(w, list) else [w] * len(edges)
        first: dict[tuple[int, int], int] = {}
        for i, e in enumerate(edges):
            first.setdefault(e, i)  # a plain duplicate is reported by Digraph.from_edges
        rev, rev_w = [], []
        for i, (a, b) in enumerate(edges):
            j = first.get((b, a))
            if j is None:
                rev.append((b, a))
                rev_w.append(ws[i])
            elif ws[j] != ws[i]:
                lo, hi = sorted((i, j))
                raise ConfigError(
                    f"{where}.edges[{hi}]",
                    f"is the reverse of edges[{lo}] with weight {ws[hi]:g} against "
                    f"{ws[lo]:g}; an undirected graph (directed: false) has one weight per edge",
                    hint="give both directions the same weight, or set directed: true",
                )
        edges = edges + rev
        w = ws + rev_w if isinstance(w, list) else w
    return Digraph.from_edges(m, edges, w, field=f"{where}.edges")


@functools.lru_cache(maxsize=256)
def _family_graph(family: str, m: int, directed: bool, w: float, center: int | None) -> Digraph:
    """A named family's graph, memoised by its parameters: a sweep's runs share it (a
    Digraph is immutable), and building one checks it twice (~40 us)."""
    if family == "path":
        return Digraph.path(m, directed, w)
    if family == "cycle":
        return Digraph.cycle(m, directed, w)
    if family == "complete":
        return Digraph.complete(m, w)
    return Digraph.star(m, center - 1, directed, w)


@functools.lru_cache(maxsize=256)
def _fixed_topology(g: Digraph) -> FixedTopology:
    """One fixed graph's topology, shared by the runs that have that graph (it is read
    only: edge arrays and the links, found once instead of once a run)."""
    return FixedTopology(g)


def virtual_targets(scn: Scenario) -> list[int] | None:
    va = scn.virtual_agent
    if va is None:
        return None
    if va.to == "all":
        return list(range(scn.m))
    for i, j in enumerate(va.to):
        if not 1 <= j <= scn.m:
            raise ConfigError(f"virtual_agent.to[{i}]", f"robots are 1..{scn.m}", value=j)
    if len(set(va.to)) != len(va.to):
        raise ConfigError("virtual_agent.to", "lists a robot twice", value=va.to)
    return [j - 1 for j in va.to]


def topology_of(scn: Scenario) -> tuple[list[Digraph], Topology]:
    """The agent graphs (augmented when a virtual agent exists) and the topology."""
    m, dt = scn.m, scn.control_step
    targets = virtual_targets(scn)

    def aug(g: Digraph) -> Digraph:
        if targets is None:
            return g
        return g.augment(targets, scn.virtual_agent.weight, field="virtual_agent.to")

    if scn.graph is not None:
        g = aug(agent_graph(scn.graph, m, "graph"))
        return [g], FixedTopology(g) if targets is not None else _fixed_topology(g)
    if scn.switching is not None:
        sw = scn.switching
        graphs = [aug(agent_graph(s, m, f"switching.graphs[{i}]")) for i, s in enumerate(sw.graphs)]
        if sw.rule == "paper64":
            rule = paper64_rule(dt)
        elif sw.rule == "periodic":
            rule = periodic_rule(sw.period, len(graphs), dt)
        else:
            rule = times_rule(sw.times, dt)
        return graphs, SwitchingTopology(graphs, rule)
    virtual = None
    if targets is not None:
        virtual = Digraph(m, np.zeros((0, 2), dtype=int), np.zeros(0)).augment(
            targets, scn.virtual_agent.weight, field="virtual_agent.to"
        )
    return [], ProximityTopology(m, scn.proximity.range, scn.proximity.weight, virtual)


# --- comms ---------------------------------------------------------------------------


def channel_of(scn: Scenario) -> ChannelSpec | StreamChannel:
    """The channel in whole control steps (delays, per-link delays, jitter, loss); with
    ``control_hold: continuous``, in seconds of any value (coopsim.sim.continuous)."""
    c, dt = scn.comms, scn.control_step
    continuous = scn.control_hold == "continuous"

    def steps(seconds: float, field: str):
        return float(seconds) if continuous else steps_of(seconds, dt, field)

    delay = steps(c.delay, "comms.delay")
    link = None
    if c.link_delays:
        off = 1 if scn.virtual_agent is not None else 0
        n = scn.m + off
        link = np.full((n, n), delay, dtype=float if continuous else np.int64)
        for i, ld in enumerate(c.link_delays):
            lo = 0 if off else 1
            for name, node in (("from", ld.sender), ("to", ld.receiver)):
                if not lo <= node <= scn.m:
                    raise ConfigError(
                        f"comms.link_delays[{i}].{name}", f"nodes are {lo}..{scn.m}", value=node
                    )
            link[ld.receiver - 1 + off, ld.sender - 1 + off] = steps(
                ld.delay, f"comms.link_delays[{i}].delay"
            )
    loss = {}
    if c.loss is not None:
        ls = c.loss
        loss = dict(
            loss=ls.model,
            p=ls.p,
            p_gb=ls.p_good_to_bad,
            p_bg=ls.p_bad_to_good,
            loss_good=ls.loss_good,
            loss_bad=ls.loss_bad,
        )
    kind = StreamChannel if continuous else ChannelSpec
    return kind(delay=delay, link_delay=link, jitter=steps(c.jitter, "comms.jitter"), **loss)


def network_of(built: Built | list[Built], rng) -> Network:
    """The comms layer of one run (``rng`` a Generator) or of a batch (lists of Builts and
    Generators, one per run): each run's random streams (jitter, loss) come from its own."""
    builts = built if isinstance(built, list) else [built]
    rngs = rng if isinstance(rng, Sequence) else [rng]  # a list or batch.Streams
    first = builts[0]
    return Network(
        [b.topology for b in builts],
        n_nodes=first.n_nodes,
        m=first.m,
        channels=[b.channel for b in builts],
        rngs=rngs,
        faults=[b.faults for b in builts],
    )


# --- controller parameters -----------------------------------------------------------


def mu_of(scn: Scenario) -> np.ndarray:
    """[mu_3..mu_n] of the sigma-process, given or placed from Omega's eigenvalues."""
    c, n = scn.controller, scn.n
    if c.mu is not None:
        if len(c.mu) != n - 2:
            raise ConfigError(
                "controller.mu", f"needs n - 2 = {n - 2} values [mu_3..mu_{n}]", value=c.mu
            )
        return np.array(c.mu, dtype=float)
    if c.eigenvalues is not None:
        from coopsim.model.theory_math import mu_from_eigenvalues  # scipy: imported when needed

        if len(c.eigenvalues) != n - 2:
            raise ConfigError(
                "controller.eigenvalues",
                f"needs n - 2 = {n - 2} eigenvalues of Omega",
                value=c.eigenvalues,
            )
        return mu_from_eigenvalues(c.gamma, c.beta, c.eigenvalues, n)
    raise ConfigError(
        "controller.mu",
        "the sigma-process controller needs mu = [mu_3..mu_n] or eigenvalues of Omega",
        hint="e.g. mu: [-0.325] (the paper's -1.3/4 for n = 3) or eigenvalues: [-0.5]",
    )


def alpha_of(scn: Scenario) -> list[float]:
    """[alpha_3..alpha_n] of the backstepping controllers (48)-(49)."""
    alpha, n = scn.controller.alpha, scn.n
    if alpha is None:
        raise ConfigError(
            "controller.alpha",
            f"tracking needs alpha = [alpha_3..alpha_{n}] (n - 2 values > 0)",
            hint="e.g. alpha: [5.0] for the robots (n = 3)",
        )
    if len(alpha) != n - 2:
        raise ConfigError("controller.alpha", f"needs n - 2 = {n - 2} values", value=alpha)
    return list(alpha)


def virtual_law(scn: Scenario) -> VirtualLaw | None:
    """The virtual agent's law, or None without one."""
    va = scn.virtual_agent
    if va is None:
        return None
    if scn.problem == "tracking":
        return VirtualLaw("tracking")
    if va.law == "fixed":
        return VirtualLaw("fixed")
    for key in ("alpha10", "alpha20"):
        if getattr(va, key) is None:
            raise ConfigError(
                f"virtual_agent.{key}",
                "the decaying virtual agent (eq. 25) needs it",
                hint="Theorem 4 asks alpha1 > alpha10 > gamma and 0 < alpha20 < alpha1",
            )
    q10 = va.q10_0 if va.q10_0 is not None else -scn.controller.beta / scn.controller.gamma
    return VirtualLaw("decaying", alpha10=va.alpha10, alpha20=va.alpha20, q10_0=q10, x20_0=va.x20_0)


# --- the reference (Problem 2) --------------------------------------------------------


def _need(ref, keys: tuple[str, ...], why: str) -> None:
    for key in keys:
        if getattr(ref, key) is None:
            raise ConfigError(f"reference.{key}", f"is required {why}")


def _refuse(ref, keys: tuple[str, ...], why: str) -> None:
    for key in keys:
        if getattr(ref, key) is not None:
            raise ConfigError(f"reference.{key}", why)


def reference_of(
    scn: Scenario, t: np.ndarray, formation: np.ndarray | None
) -> tuple[ChainedReference | UnicycleReference, ReferenceTable]:
    """The desired trajectory and its table on the tick times ``t`` (K+1,), integrated to
    1e-10 before the run so the loop only indexes arrays. Robots give v1d(t), v2d(t) and
    the desired pose at t = 0 for (59), seen in chained form through (63); chained agents
    give w1(t), w2(t) and q^d(0) for (3)."""
    ref = scn.reference
    if scn.agents.model == "unicycle":
        _need(ref, ("v1d", "v2d", "pose0"), "for robots: v1d(t), v2d(t) and pose0 of (59)")
        _refuse(ref, ("w1", "w2", "qd0"), "is for chained agents; robots take v1d, v2d, pose0")
        reference = UnicycleReference(str(ref.v1d), str(ref.v2d), ref.pose0, offsets=formation)
    else:
        _need(ref, ("w1", "w2"), "for chained agents: w1(t), w2(t) of (3)")
        _refuse(ref, ("v1d", "v2d", "pose0"), "is for robots; chained agents take w1, w2, qd0")
        qd0 = ref.qd0 if ref.qd0 is not None else [0.0] * scn.n
        reference = ChainedReference(scn.n, str(ref.w1), str(ref.w2), qd0)
    return reference, reference.tabulate(t)


# --- the whole build -----------------------------------------------------------------


def build(scn: Scenario) -> Built:
    """Everything a run of ``scn`` needs, checked across fields (ConfigError naming the
    field); nothing is simulated here."""
    dt = scn.control_step
    steps = steps_of(scn.duration, dt, "duration")
    h = dt / scn.physics.time_scale  # the controller's step at full rate
    ticks = steps_of(scn.duration, h, "physics.time_scale (duration * time_scale / control_step)")
    graphs, topo = topology_of(scn)
    a = scn.agents
    if a.model == "unicycle":
        initial = np.array(a.initial_poses, dtype=float)
        formation = np.array(
            a.formation if a.formation is not None else np.zeros((scn.m, 2)), dtype=float
        )
        # (58) uses the offsets as given; (62) (tracking) the centroid-relative ones
        offsets = centroid_offsets(formation) if scn.problem == "tracking" else formation
    else:
        initial = np.array(a.initial_states, dtype=float)
        formation = offsets = None
    reference = table = None
    if scn.problem == "tracking":
        if scn.controller.mu is not None:
            raise ConfigError("controller.mu", "mu is a Problem 1 parameter; tracking uses alpha")
        reference, table = reference_of(scn, np.arange(ticks + 1) * h, formation)
    return Built(
        scenario=scn,
        m=scn.m,
        n=scn.n,
        dt=dt,
        steps=steps,
        graphs=graphs,
        topology=topo,
        channel=channel_of(scn),
        mu=mu_of(scn) if scn.problem == "stationary" and _law_needs(scn, "mu") else None,
        alpha=alpha_of(scn) if scn.problem == "tracking" and _law_needs(scn, "alpha") else None,
        virtual=virtual_law(scn),
        offsets=offsets,
        formation=formation,
        initial=initial,
        reference=reference,
        reference_table=table,
        faults=plan_of(scn, topo),
    )


def _law_needs(scn: Scenario, key: str) -> bool:
    """The paper's law needs its gains; a user's controller (controller.custom) does not,
    unless they are given (then they are checked all the same)."""
    c = scn.controller
    if c.custom is None:
        return True
    return (c.mu is not None or c.eigenvalues is not None) if key == "mu" else c.alpha is not None


def controller_of(built: Built | list[Built], *, continuous: bool = False) -> Controller:
    """The scenario's built-in controller, for one run or a batch of runs (each with its
    own gains, clock and reference): the sigma-process (Problem 1, Theorems 1-6) or the
    backstepping tracking law (Problem 2, Theorems 7-12), sampled every control step; for
    ``control_hold: continuous`` the sigma-process with eta itself (hold 0) or
    :class:`coopsim.sim.continuous.SmoothTracking`."""
    builts = built if isinstance(built, list) else [built]
    first = builts[0]
    step = 0.0 if continuous else np.array([b.controller_step for b in builts])
    if continuous and first.scenario.problem != "stationary":
        from coopsim.sim.continuous import SmoothTracking

        return SmoothTracking(builts)
    if first.scenario.problem == "stationary":
        from coopsim.control.sigma import SigmaProcessController

        return SigmaProcessController(
            first.n,
            np.array([b.scenario.controller.gamma for b in builts]),
            np.array([b.scenario.controller.beta for b in builts]),
            np.stack([b.mu for b in builts]),
            [b.virtual for b in builts],
            step,
        )
    from coopsim.control.tracking import TrackingController

    tables = [b.reference_table for b in builts]
    if all(_same_reference(b, first) for b in builts):
        tables = [first.reference_table] * len(builts)  # one table, indexed per run
    return TrackingController(
        first.n,
        np.array([b.alpha for b in builts]),
        tables,
        first.virtual is not None,
        dt=step,
    )


def _same_reference(a: Built, b: Built) -> bool:
    """The two runs track the same tabulated reference."""
    ra, rb = a.scenario.reference, b.scenario.reference
    same_formation = a.formation is None or np.array_equal(a.formation, b.formation)
    return ra == rb and a.controller_step == b.controller_step and same_formation


# --- the wheel layer: clock, governor, safety filter ----------------------------------


def robot_params(scn: Scenario):
    """The robot's physical parameters (SI units): the MJCF defaults with the scenario's
    ``robot:`` overrides (coopsim.physics.robot.RobotParams; no mujoco import)."""
    from coopsim.physics.robot import RobotParams

    return RobotParams.from_mapping(scn.robot.model_dump(exclude={"drive"}, exclude_none=True))


def safety_on(scn: Scenario, mode: str) -> bool:
    """Whether the safety filter runs: ``safety.enabled``, or by default in dynamic mode
    when the robots can collide (with ``physics.collide_robots: false`` they pass through
    each other, and keeping them apart would only bend the law's paths)."""
    flag = scn.safety.enabled
    if flag is None:
        return mode == "dynamic" and scn.physics.collide_robots
    return flag


def governor_on(scn: Scenario, mode: str) -> bool:
    """Whether the time governor runs: ``governor.enabled``, or by default in dynamic mode."""
    return _on(scn.governor.enabled, mode)


def _on(flag: bool | None, mode: str) -> bool:
    """A governor or filter switch: null means on in dynamic mode, off in kinematic."""
    return (mode == "dynamic") if flag is None else flag


def clock_of(built: Built | list[Built], mode: str) -> Clock | None:
    """The controllers' clock of one run or a batch: the time governor where it is on
    (``governor.enabled``, default in dynamic mode; per-run margins, wheel limits, time
    scales), a constant 1 / ``physics.time_scale`` otherwise, or None (every run keeps
    physical time)."""
    builts = built if isinstance(built, list) else [built]
    scns = [b.scenario for b in builts]
    kappa = np.array([s.physics.time_scale for s in scns])
    if governor_on(scns[0], mode):
        if scns[0].agents.model == "chained":
            raise ConfigError(
                "governor.enabled",
                "the time governor keeps wheel speeds in limits; chained agents have no wheels",
                value=True,
                hint="use physics.time_scale for a constant slow-down",
            )
        params = [robot_params(s) for s in scns]
        ik = np.stack(
            [
                wheel_map(scale=s.physics.scale, wheel_radius=p.wheel_radius, track=p.track)
                for s, p in zip(scns, params, strict=True)
            ]
        )
        return Governor(
            ik=ik,
            limit=np.array([p.wheel_speed_limit for p in params]),
            margin=np.array([s.governor.margin for s in scns]),
            dt=builts[0].dt,
            kappa=kappa,
            accel=[s.governor.accel for s in scns],
            min_lambda=np.array([s.governor.min_lambda for s in scns]),
        )
    return Clock(kappa) if (kappa != 1.0).any() else None


def safety_of(built: Built, mode: str):
    """The collision-avoidance safety filter where it is on (``safety.enabled``, default in
    dynamic mode), or None. D and the safety point default to the robot's footprint
    (coopsim.physics.footprint: a covering circle on the heading axis, plus clearance)."""
    scn = built.scenario
    sp = scn.safety
    if not safety_on(scn, mode):
        return None
    if scn.agents.model == "chained":
        raise ConfigError(
            "safety.enabled",
            "the safety filter keeps robots apart; chained agents have no bodies",
            value=True,
        )
    from coopsim.control.safety import SafetyFilter
    from coopsim.physics.footprint import robot_footprint

    p = robot_params(scn)
    foot = robot_footprint(p)
    return SafetyFilter(
        built.m,
        distance=sp.distance if sp.distance is not None else foot.safety_distance(),
        projection=foot.centre,
        gain=sp.gain,
        neighbourhood=sp.neighbourhood,
        wheel_radius=p.wheel_radius,
        half_track=p.track / 2.0,
        scale=scn.physics.scale,
        wheel_speed_limit=p.wheel_speed_limit,
        arena=sp.arena,
    )
