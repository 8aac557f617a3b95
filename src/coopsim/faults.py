"""The scenario's ``faults:`` compiled once (:func:`plan_of`, called by coopsim.build), and
what the theory says of each interval between fault ticks (:func:`theory_of_faults`,
called by coopsim.theory): whether the remaining graph, with the virtual agent, keeps a
spanning tree, i.e. whether the theorem still predicts agreement (docs/FAULTS.md).

Cross-field checks here name the field: a robot out of range (``faults[2].robots[0]:
robot 7 is not a robot; robots are 1..5``), a link that is not one of the graph's, a
time off the control grid, a rejoin with no leave to end. Mode checks (a wheel fault in
kinematic mode) are made where the mode is known: coopsim.sim.faults.FaultPlan.check_mode.
"""

from __future__ import annotations

import numpy as np

from coopsim.config import MAX_HELD_AGENT_TICKS
from coopsim.errors import ConfigError
from coopsim.sim.faults import (
    CHANNEL_KINDS,
    PHYSICS_KINDS,
    SENSOR_KINDS,
    FaultEvent,
    FaultPlan,
)
from coopsim.sim.topology import steps_of

_ENDS = {"rejoin": "leave", "link_up": "link_down"}
_INSTANT = {v: k for k, v in _ENDS.items()}  # the instant that ends a leave / link_down


def plan_of(scn, topology) -> FaultPlan | None:
    """The run's faults in ticks of ``control_step``, or None without faults; checked
    against the scenario (robots 1..m, links of ``topology``, the control grid)."""
    if not scn.faults:
        return None
    m, dt = scn.m, scn.control_step
    offset = 1 if scn.virtual_agent is not None else 0
    n_nodes = m + offset
    src, dst = topology.links()
    known = {(int(a), int(b)) for a, b in zip(src, dst, strict=True)}
    events: list[FaultEvent] = []
    open_: dict[tuple[str, object], int] = {}  # (kind, robot or link) -> event without end
    order = sorted(range(len(scn.faults)), key=lambda i: (scn.faults[i].at, i))
    for i in order:
        f = scn.faults[i]
        where = f"faults[{i}]"
        start = steps_of(f.at, dt, f"{where}.at")
        end = None if f.until is None else steps_of(f.until, dt, f"{where}.until")
        robots = _robots(f.robots, m, where)
        links = _links(f.links, m, offset, known, where)
        wheel = None if f.wheel is None else ("left", "right").index(f.wheel)
        value = tuple(f.value) if isinstance(f.value, list) else f.value
        steps = 0
        if f.kind == "delay_spike":
            steps = steps_of(f.value, dt, f"{where}.value")
            held = (max([scn.comms.delay] + [d.delay for d in scn.comms.link_delays])
                    + scn.comms.jitter + f.value) / dt  # fmt: skip
            if held * m > MAX_HELD_AGENT_TICKS:
                raise ConfigError(
                    f"{where}.value",
                    f"a delay of {held:.3g} control ticks for {m} agents keeps more than "
                    f"{MAX_HELD_AGENT_TICKS:.0e} agent-ticks of messages in flight",
                    value=f.value,
                )
        base = dict(index=i, kind=f.kind, at=f.at, start=start, end=end, wheel=wheel,
                    value=value, steps=steps, offset=offset)  # fmt: skip
        if f.kind in _ENDS:  # an instant ending the open leave / link_down of each item
            items = [(r,) for r in robots] if robots else [(ln,) for ln in links]
            for j, item in enumerate(items):
                key = (_ENDS[f.kind], item[0])
                if key not in open_:
                    what = f"robot {item[0] + 1}" if robots else f"link {f.links[j]}"
                    state = "in the network" if robots else "up"
                    raise ConfigError(
                        f"{where}.{'robots' if robots else 'links'}[{j}]",
                        f"{what} is {state} at {f.at:g} s: {f.kind} ends an earlier "
                        f"{_ENDS[f.kind]} that has no until, and there is none",
                        hint=f"add a {_ENDS[f.kind]} before it, or give that one an until",
                    )
                k = open_.pop(key)
                if events[k].start >= start:
                    raise ConfigError(
                        f"{where}.at",
                        f"{f.kind} at {f.at:g} s ends faults[{events[k].index}] "
                        f"({events[k].kind} at {events[k].at:g} s) before it starts",
                        value=f.at,
                        hint=f"put the {f.kind} after the {_ENDS[f.kind]}",
                    )
                events[k] = _replace(events[k], end=start)
            events.append(FaultEvent(**base, robots=robots, links=links))
        elif f.kind in _ENDS.values() and end is None:  # split: a later instant may end it
            for j, item in enumerate(robots or links):
                key = (f.kind, item)
                if key in open_:
                    first = events[open_[key]]
                    what = f"robot {item + 1}" if robots else f"link {f.links[j]}"
                    raise ConfigError(
                        f"{where}.{'robots' if robots else 'links'}[{j}]",
                        f"{what} is already {'out of the network' if robots else 'down'} "
                        f"(faults[{first.index}], from {first.at:g} s, no until)",
                        hint=f"end faults[{first.index}] first ({_INSTANT[f.kind]}), or "
                        "give it an until",
                    )
                open_[key] = len(events)
                one = {"robots": (item,)} if robots else {"links": (item,)}
                events.append(FaultEvent(**base, **one))
        else:
            events.append(FaultEvent(**base, robots=robots, links=links))
    return FaultPlan(tuple(events), m, n_nodes, dt)


def _replace(e: FaultEvent, **changes) -> FaultEvent:
    from dataclasses import replace

    return replace(e, **changes)


def _robots(robots: list[int], m: int, where: str) -> tuple[int, ...]:
    for j, r in enumerate(robots):
        if r == 0:
            raise ConfigError(
                f"{where}.robots[{j}]",
                f"0 is the virtual agent, which never fails; robots are 1..{m}",
                value=r,
                hint="cut the virtual agent off with links: [[0, j], ...] and kind link_down",
            )
        if not 1 <= r <= m:
            raise ConfigError(
                f"{where}.robots[{j}]", f"robot {r} is not a robot; robots are 1..{m}", value=r
            )
    if len(set(robots)) != len(robots):
        raise ConfigError(f"{where}.robots", "lists a robot twice", value=robots)
    return tuple(r - 1 for r in robots)


def _links(links, m: int, offset: int, known: set, where: str) -> tuple[tuple[int, int], ...]:
    out = []
    lo = 0 if offset else 1
    for j, (a, b) in enumerate(links):
        for node in (a, b):
            if not lo <= node <= m:
                nodes = f"0..{m} (0 is the virtual agent)" if offset else f"1..{m}"
                raise ConfigError(
                    f"{where}.links[{j}]", f"node {node} is not a node; nodes are {nodes}",
                    value=[a, b],
                )  # fmt: skip
        pair = (a - 1 + offset, b - 1 + offset)
        if pair not in known:
            raise ConfigError(
                f"{where}.links[{j}]",
                f"[{a}, {b}] is not a link of the graph (sender {a}, receiver {b})",
                value=[a, b],
                hint="links are [sender, receiver] pairs of the graph (or of virtual_agent.to)",
            )
        out.append(pair)
    if len(set(out)) != len(out):
        raise ConfigError(f"{where}.links", "lists a link twice", value=links)
    return tuple(out)


# --- theory per interval ----------------------------------------------------------------


def _groups(n: int, src: np.ndarray, dst: np.ndarray) -> list[list[int]]:
    """The source components of a digraph on n nodes (edges src -> dst): the groups of
    nodes that nothing outside reaches. One group: a spanning tree exists, rooted there."""
    reach = np.eye(n, dtype=bool)
    adj = np.zeros((n, n), dtype=bool)
    adj[src, dst] = True
    for _ in range(max(n - 1, 1)):
        nxt = reach | ((reach.astype(np.int64) @ adj.astype(np.int64)) > 0)
        if (nxt == reach).all():
            break
        reach = nxt
    sources = [u for u in range(n) if not (reach[:, u] & ~reach[u, :]).any()]
    groups: list[list[int]] = []
    for u in sources:
        for g in groups:
            if reach[u, g[0]] and reach[g[0], u]:
                g.append(u)
                break
        else:
            groups.append([u])
    return groups


def _node_name(node: int, offset: int) -> str:
    if offset and node == 0:
        return "the virtual agent 0"
    return f"robot {node + 1 - offset}"


def remaining_graph(graph, node_up: np.ndarray, down: set) -> dict:
    """The graph (a Digraph over the network's nodes) without the nodes not ``node_up``
    and the links ``down``: whether it has a spanning tree, its leading groups, whether
    its agents' part is balanced (Theorems 3, 4)."""
    src, dst, w = graph.edge_arrays()
    keep = node_up[src] & node_up[dst]
    keep &= np.array([(int(a), int(b)) not in down for a, b in zip(src, dst, strict=True)],
                     dtype=bool)  # fmt: skip
    nodes = np.flatnonzero(node_up)
    local = np.full(graph.n_nodes, -1, dtype=np.int64)
    local[nodes] = np.arange(nodes.size)
    groups = _groups(nodes.size, local[src[keep]], local[dst[keep]])
    offset = int(graph.has_virtual)
    agents = keep & (src >= offset) & (dst >= offset)
    into = np.bincount(dst[agents], weights=w[agents], minlength=graph.n_nodes)
    out_ = np.bincount(src[agents], weights=w[agents], minlength=graph.n_nodes)
    balanced = bool(np.allclose(into[nodes], out_[nodes], rtol=1e-12, atol=1e-12))
    return {
        "spanning_tree": len(groups) == 1,
        "leaders": [[_node_name(int(nodes[u]), offset) for u in g] for g in groups],
        "balanced": balanced,
    }


def theory_of_faults(built, out: dict) -> None:
    """Add to the theory report ``out``: ``faults`` (the compiled events) and
    ``fault_intervals``, one entry per interval between fault ticks (module docstring);
    drop ``c_predicted`` (a limit of the fault-free run) with a note."""
    plan = built.faults
    scn = built.scenario
    steps, dt = built.steps, built.dt
    out["faults"] = plan.summary()
    if "c_predicted" in out:
        del out["c_predicted"]
        out["notes"].append(
            "faults: c_predicted (the limit of the fault-free run) is not given; the limit "
            "depends on the state when the graph changes"
        )
    if any(e.start >= steps for e in plan.events):
        late = [f"faults[{e.index}]" for e in plan.events if e.start >= steps]
        out["notes"].append(f"{', '.join(late)} start at or after the end of the run")
    intervals = []
    for k0, k1 in plan.intervals(steps):
        active = plan.active(k0)
        node_up, down = plan.node_up(k0), plan.links_down(k0)
        entry = {
            "t_start": k0 * dt,
            "t_end": k1 * dt,
            "ticks": [k0, k1],
            "active": [f"faults[{e.index}]: {e.label()}" for e in active],
            "in_network": [int(j) + 1 for j in np.flatnonzero(node_up[plan.offset :])],
        }
        caveats = []
        if scn.proximity is not None or not built.graphs:
            entry.update(spanning_tree=None, agreement_predicted=None)
            entry["verdict"] = "proximity graph: depends on the positions, not checked"
            intervals.append(entry)
            continue
        graphs = [remaining_graph(g, node_up, down) for g in built.graphs]
        tree = all(g["spanning_tree"] for g in graphs)
        entry["spanning_tree"] = tree
        entry["graphs"] = graphs
        if len(graphs) > 1 and not all(g["balanced"] for g in graphs):
            caveats.append("a remaining graph is not balanced (Theorems 3, 4 assume it)")
        for e in active:
            hit = [r for r in e.robots if node_up[r + plan.offset]]
            names = ", ".join(str(r + 1) for r in hit)
            if e.kind in ("stop", "wheel_stuck", "wheel_zero_torque") and hit:
                caveats.append(f"robot {names} does not follow the law ({e.kind})")
            elif e.kind in CHANNEL_KINDS:
                caveats.append(f"{e.kind}: beyond the paper's channel")
            elif e.kind in PHYSICS_KINDS:
                caveats.append(f"{e.kind} on robot {names}: the dynamics may not keep up")
            elif e.kind in ("pose_bias", "heading_bias"):
                caveats.append(
                    f"{e.kind} on robot {names}: agreement is of the measured poses, so the "
                    "true pose is off by minus the bias"
                )
            elif e.kind in SENSOR_KINDS:
                caveats.append(f"{e.kind} on robot {names}: the law runs on noisy poses")
        lawless = any(
            e.kind in ("stop", "wheel_stuck", "wheel_zero_torque")
            and any(node_up[r + plan.offset] for r in e.robots)
            for e in active
        )
        if not tree:
            split = "; ".join(
                f"graph {i + 1}: " * (len(graphs) > 1)
                + " | ".join(", ".join(g) for g in gr["leaders"])
                for i, gr in enumerate(graphs)
                if not gr["spanning_tree"]
            )
            entry["agreement_predicted"] = False
            entry["verdict"] = (
                f"no spanning tree: the group splits (independent leaders: {split}); "
                "no agreement predicted"
            )
        elif lawless:
            entry["agreement_predicted"] = None
            entry["verdict"] = "spanning tree, but a robot in the network does not follow the law"
        else:
            roots = " | ".join(", ".join(g["leaders"][0]) for g in graphs)
            entry["agreement_predicted"] = True
            entry["verdict"] = f"spanning tree (root: {roots}): agreement predicted"
        entry["caveats"] = caveats
        intervals.append(entry)
    out["fault_intervals"] = intervals


def format_intervals(rep: dict) -> list[str]:
    """The lines ``coopsim check`` prints for the fault intervals."""
    if "fault_intervals" not in rep:
        return []
    lines = ["faults, per interval between fault ticks (robots still working in the graph):"]
    mark = {True: "ok  ", False: "FAIL", None: "?   "}
    for it in rep["fault_intervals"]:
        active = "; ".join(it["active"]) or "no fault"
        lines.append(
            f"  [{mark[it['agreement_predicted']]}] t = {it['t_start']:g}..{it['t_end']:g} s "
            f"({active}): {it['verdict']}"
        )
        for c in it.get("caveats", []):
            lines.append(f"         caveat: {c}")
    return lines


def plot_events(plan: FaultPlan | None, t_end: float) -> list[tuple[float, str, tuple]]:
    """(time s, label, robots 0-based) of each fault start and end up to ``t_end``, for the
    plots: ``faults[0]: robot 3 leaves the network`` and ``end of faults[0]``."""
    if plan is None:
        return []
    out = []
    for e in plan.events:
        if e.start * plan.dt <= t_end + 1e-12:
            out.append((e.start * plan.dt, f"faults[{e.index}]: {e.label()}", e.robots))
        if e.end is not None and e.end * plan.dt <= t_end + 1e-12 and e.kind not in _ENDS:
            ended = [x for x in plan.events if x.kind in _ENDS and x.start == e.end]
            if not any(
                (e.robots and set(e.robots) <= set(x.robots))
                or (e.links and set(e.links) <= set(x.links))
                for x in ended
            ):
                out.append((e.end * plan.dt, f"end of faults[{e.index}]", e.robots))
    return out
