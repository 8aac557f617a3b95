"""The theory report: which theorem covers a scenario, whether its assumptions hold, and
what it predicts (the limit c of eqs. 9 and 18, the delay bound tau*).

Theorem selection (Problem 1 / Problem 2):

    fixed graph, no delay          Theorem 1 / 7
    ... with the virtual agent     Theorem 2 / 8
    switching, no delay            Theorem 3 / 9
    ... with the virtual agent     Theorem 4 / 10   (virtual agent known to every agent)
    fixed graph, delay tau > 0     Theorem 5 / 11
    ... with the virtual agent     Theorem 6 / 12

Switching with delay, jitter and message loss are beyond the paper (it omits them);
the report says so and the run goes ahead.
"""

from __future__ import annotations

import numpy as np

from coopsim.build import Built
from coopsim.errors import AssumptionError
from coopsim.model.theory_math import (
    omega_matrix,
    predicted_limit_theorem1,
    tau_star,
    tau_star_linear,
)

THEOREMS = {
    ("stationary", "fixed", False, False): "Theorem 1",
    ("stationary", "fixed", True, False): "Theorem 2",
    ("stationary", "switching", False, False): "Theorem 3",
    ("stationary", "switching", True, False): "Theorem 4",
    ("stationary", "fixed", False, True): "Theorem 5",
    ("stationary", "fixed", True, True): "Theorem 6",
    ("tracking", "fixed", False, False): "Theorem 7",
    ("tracking", "fixed", True, False): "Theorem 8",
    ("tracking", "switching", False, False): "Theorem 9",
    ("tracking", "switching", True, False): "Theorem 10",
    ("tracking", "fixed", False, True): "Theorem 11",
    ("tracking", "fixed", True, True): "Theorem 12",
}


def worst_delay(scn) -> float:
    """The oldest a message can be when it is used, s: base or per-link delay plus jitter
    (loss makes it older still, without bound, and no theorem covers it)."""
    c = scn.comms
    return max([c.delay] + [d.delay for d in c.link_delays]) + c.jitter


def _item(name: str, holds: bool | None, detail: str) -> dict:
    return {"name": name, "holds": holds, "detail": detail}


def _agents_only(g):
    return g.without_virtual() if g.has_virtual else g


def report(built: Built) -> dict:
    """The theory report as plain data (printed by ``coopsim check``, in summary.json)."""
    scn = built.scenario
    kind = "fixed" if scn.graph is not None else "switching"
    virtual = built.virtual is not None
    delayed = worst_delay(scn) > 0
    key = (scn.problem, kind, virtual, delayed)
    theorem = THEOREMS.get(key)
    notes = []
    if scn.proximity is not None:
        notes.append(
            "proximity graph: symmetric and equal-weight, hence balanced at every instant "
            "(Theorem 3/4 or 9/10 setting); a spanning tree at every instant is not "
            "guaranteed and cannot be checked before the run"
        )
        theorem = THEOREMS.get((scn.problem, "switching", virtual, False))
    if delayed and kind == "switching":
        theorem = None
        notes.append("switching with delay: the paper omits this case (end of Section III-C)")
    if scn.comms.link_delays:
        notes.append("per-link delays: beyond the paper, which assumes one delay for all links")
    if scn.comms.jitter > 0 or scn.comms.loss is not None:
        notes.append("jitter / message loss: beyond the paper; no theorem covers them")
    out: dict = {"theorem": theorem, "problem": scn.problem, "assumptions": [], "notes": notes}
    items = out["assumptions"]
    graphs = built.graphs

    if graphs:
        lam2 = [g.lambda2() for g in graphs]
        lmax = [g.lambda_max() for g in graphs]
        out["lambda2"] = float(min(lam2))
        out["lambda_max"] = float(max(lmax))
        out["eigenvalues"] = [
            [[float(z.real), float(z.imag)] for z in g.eigenvalues()] for g in graphs
        ]
    if kind == "fixed" and graphs:
        g = graphs[0]
        items.append(
            _item(
                "spanning tree (Assumption 1)",
                g.has_spanning_tree(),
                "the (augmented) digraph has a spanning tree",
            )
        )
        if virtual:
            items.append(
                _item(
                    "virtual agent has no neighbours (Assumption 2)",
                    True,
                    "by construction: node 0 only sends",
                )
            )
        if delayed:
            ok = g.eigenvalues_distinct_real()
            items.append(
                _item(
                    "Laplacian eigenvalues distinct and real (Assumption 4)",
                    ok,
                    f"eigenvalues {np.round(g.eigenvalues(), 6).tolist()}",
                )
            )
    elif kind == "switching" and graphs:
        for i, g in enumerate(graphs):
            a = _agents_only(g)
            items.append(
                _item(f"graph {i + 1} balanced", a.is_balanced(), "Assumption 3 (among the agents)")
            )
            if not virtual:
                items.append(
                    _item(f"graph {i + 1} spanning tree", a.has_spanning_tree(), "Assumption 3")
                )
        out["lambda2_sym"] = float(min(_agents_only(g).lambda2_sym() for g in graphs))
        if virtual:
            to = built.scenario.virtual_agent.to
            every = to == "all" or sorted(set(to)) == list(range(1, built.m + 1))
            items.append(
                _item(
                    "virtual agent available to every agent",
                    every,
                    "Theorems 4 and 10 need virtual_agent.to: all",
                )
            )

    if scn.problem == "stationary":
        _problem1(built, out, items, kind, virtual, delayed)
    else:
        _problem2(built, out, items, delayed)
    return out


def _problem1(built, out, items, kind, virtual, delayed):
    scn, c = built.scenario, built.scenario.controller
    om = omega_matrix(c.gamma, c.beta, built.mu)
    eig = np.linalg.eigvals(om)
    out["omega_eigenvalues"] = [[float(z.real), float(z.imag)] for z in eig]
    out["mu"] = built.mu.tolist()
    items.append(
        _item(
            "Omega Hurwitz",
            bool((eig.real < 0).all()),
            f"eigenvalues of Omega: {np.round(eig, 6).tolist()}",
        )
    )
    # The sigma-process (11) multiplies q_k by e^{(k-2) gamma t}: float64 rounding of
    # q_k (relative 2.2e-16 of the state's size R) is amplified past O(1) after
    # ln(1 / (eps R)) / ((n-2) gamma) seconds. Beyond that the law runs on noise.
    size = max(1.0, float(np.abs(built.initial).max()) * 4)
    horizon = float(np.log(1 / (np.finfo(float).eps * size)) / ((built.n - 2) * c.gamma))
    out["sigma_horizon_s"] = horizon
    if scn.duration > horizon:
        out["notes"].append(
            f"duration {scn.duration} s exceeds the sigma-process' numerical horizon "
            f"~{horizon:.0f} s: x_k = q_k e^((k-2) gamma t) amplifies float64 rounding of q_k "
            "towards O(1): the run loses accuracy and may diverge; shorten it or lower gamma"
        )
    if kind == "fixed" and built.graphs:
        lam2 = out["lambda2"]
        items.append(
            _item(
                "gamma in (0, Re lambda2(L))",
                0 < c.gamma < lam2,
                f"gamma = {c.gamma}, Re lambda2 = {lam2:.6g}",
            )
        )
    elif kind == "switching" and built.graphs and not virtual:
        ls = out["lambda2_sym"]
        items.append(
            _item(
                "gamma below every lambda2((L+L^T)/2)",
                0 < c.gamma < ls,
                f"gamma = {c.gamma}, min lambda2((L+L^T)/2) = {ls:.6g}",
            )
        )
    if virtual and kind == "switching" and built.virtual.kind == "fixed":
        a1 = scn.virtual_agent.weight
        # xi = q1 + (beta/gamma) e^{-gamma t} obeys xi' = -(L + alpha1 I) xi with L balanced,
        # so it decays at rate alpha1; Lemma 4 needs e^{gamma t} xi -> 0
        items.append(
            _item(
                "alpha1 = virtual_agent.weight > gamma",
                a1 > c.gamma,
                f"alpha1 = {a1}, gamma = {c.gamma}",
            )
        )
    if virtual and built.virtual.kind == "decaying":
        v, a1 = built.virtual, scn.virtual_agent.weight
        ok = a1 > v.alpha10 > c.gamma > 0 and 0 < v.alpha20 < a1
        items.append(
            _item(
                "alpha1 > alpha10 > gamma > 0, 0 < alpha20 < alpha1",
                ok,
                f"alpha1 = {a1}, alpha10 = {v.alpha10}, gamma = {c.gamma}, alpha20 = {v.alpha20}",
            )
        )
        # Lemma 4 needs beta u1/eta -> beta, i.e. e^{gamma t} (q1_j - q10) -> 0. With
        # q10 = q10(0) e^{-alpha10 t}, alpha10 != gamma, the eta-forced part of q1_j is
        # beta e^{-gamma t} / (alpha1 - gamma), so beta u1/eta -> beta' = -beta gamma /
        # (alpha1 - gamma) and the x-dynamics settle to Omega(gamma, beta', mu), which
        # must be Hurwitz too. Only alpha10 = gamma with q10(0) = -beta/gamma (the
        # virtual agent of eq. 19-20) gives beta' = beta. For n = 3, Omega and
        # Omega(beta') cannot both be Hurwitz (their mu_3 conditions have opposite
        # signs): the printed Theorem 4 fails there; see scenarios/theorem4_*.yaml.
        exact = np.isclose(v.alpha10, c.gamma) and np.isclose(v.q10_0, -c.beta / c.gamma)
        if not exact:
            b2 = -c.beta * c.gamma / (a1 - c.gamma)
            eig2 = np.linalg.eigvals(omega_matrix(c.gamma, b2, built.mu))
            out["omega_limit_eigenvalues"] = [[float(z.real), float(z.imag)] for z in eig2]
            items.append(
                _item(
                    "Omega(beta') Hurwitz, beta' = -beta gamma / (alpha1 - gamma) (Lemma 4)",
                    bool((eig2.real < 0).all()),
                    f"beta' = {b2:.6g}, eigenvalues {np.round(eig2, 6).tolist()}; needed because "
                    "alpha10 != gamma leaves e^(gamma t)(q1_j - q10) -> "
                    f"{a1 * c.beta / (a1 - c.gamma):.4g}, not 0",
                )
            )
    if delayed and built.graphs:
        lam = out["lambda_max"]
        try:
            ts = tau_star(c.gamma, lam)
        except ValueError as exc:
            ts = None
            items.append(_item("tau* defined", False, str(exc)))
        if ts is not None:
            out["tau_star"] = ts
            tau = worst_delay(scn)
            items.append(
                _item(
                    "tau < tau* (eq. 31)",
                    tau < ts,
                    f"tau = {tau}, tau* = {ts:.6g} (lambda_max = {lam:.6g})",
                )
            )
    if not (eig.real < 0).all():
        return  # no limit exists (Lemma 4); the failed check above says so
    if built.graphs and kind == "fixed" and built.graphs[0].has_spanning_tree():
        if virtual:
            out["c_predicted"] = [0.0] * built.n
        else:
            w = built.graphs[0].left_eigenvector()
            out["c_predicted"] = predicted_limit_theorem1(
                _chained0(built), w, c.gamma, c.beta, built.mu
            ).tolist()
    elif kind == "switching" and built.graphs:
        if virtual:
            out["c_predicted"] = [0.0] * built.n
        elif all(_agents_only(g).is_balanced() for g in built.graphs):
            w = np.full(built.m, 1.0 / built.m)
            out["c_predicted"] = predicted_limit_theorem1(
                _chained0(built), w, c.gamma, c.beta, built.mu
            ).tolist()


def _chained0(built) -> np.ndarray:
    if built.scenario.agents.model == "chained":
        return built.initial
    from coopsim.model.chained import poses_to_chained

    return poses_to_chained(built.initial, built.offsets)


def _problem2(built, out, items, delayed):
    _assumptions_5_6(built, out, items)
    if delayed and built.graphs:
        lam = out["lambda_max"]
        ts = tau_star_linear(lam)
        out["tau_star"] = ts
        tau = worst_delay(built.scenario)
        items.append(
            _item(
                "tau < tau* = pi / (2 lambda_max) (Theorem 11)",
                tau < ts,
                f"tau = {tau}, tau* = {ts:.6g}",
            )
        )


def _assumptions_5_6(built, out: dict, items: list) -> None:
    """Assumptions 5 and 6 over the horizon (Section IV), added to the report."""
    from coopsim.model.reference import assumption5, assumption6

    scn = built.scenario
    a5 = assumption5(built.reference_table.qd)
    out["assumption5_max_abs_qd"] = a5.max_abs.tolist()
    items.append(
        _item(
            "q^d bounded over the horizon (Assumption 5)",
            None,
            f"max |q_i^d|, i = 2..n-1: {np.round(a5.max_abs, 4).tolist()} (reported; "
            "Remark 17 relaxes it to sub-exponential growth)",
        )
    )
    T = scn.reference.window or 2 * np.pi
    w1 = built.reference.w1.derivatives(0)[0]
    a6 = assumption6(w1, built.n, scn.duration, T)
    out["assumption6"] = {"T": a6.T, "delta": a6.delta, "t_worst": a6.t_worst}
    field = "reference.v2d" if scn.agents.model == "unicycle" else "reference.w1"
    items.append(
        _item(
            "w1 persistently exciting (Assumption 6)",
            a6.holds,
            f"min over t of int_t^(t+T) w1^(2n-4) = {a6.delta:.4g} with T = {a6.T:.4g} s "
            f"(worst window at t = {a6.t_worst:.4g} s; set by {field}, window by reference.window)",
        )
    )


def failed(rep: dict) -> list[dict]:
    return [a for a in rep["assumptions"] if a["holds"] is False]


def enforce(rep: dict, enabled: bool) -> None:
    """Raise AssumptionError listing the failed assumptions, unless checks are off."""
    bad = failed(rep)
    if bad and enabled:
        lines = "; ".join(f"{a['name']}: {a['detail']}" for a in bad)
        raise AssumptionError(
            "checks",
            f"{rep['theorem'] or 'the scenario'}'s assumptions fail: {lines}",
            hint="fix the scenario, or run anyway with --set checks.enforce=false",
        )


def format_report(rep: dict) -> str:
    lines = [f"theorem: {rep['theorem'] or 'none (beyond the paper)'}"]
    for key in ("lambda2", "lambda_max", "lambda2_sym", "tau_star"):
        if key in rep:
            lines.append(f"{key}: {rep[key]:.6g}")
    if "c_predicted" in rep:
        lines.append("c_predicted: [" + ", ".join(f"{v:.6g}" for v in rep["c_predicted"]) + "]")
    for a in rep["assumptions"]:
        mark = {True: "ok  ", False: "FAIL", None: "?   "}[a["holds"]]
        lines.append(f"  [{mark}] {a['name']}: {a['detail']}")
    for n in rep["notes"]:
        lines.append(f"  note: {n}")
    return "\n".join(lines)
