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

Delay bounds. ``tau_star`` (eq. 31 for Problem 1, pi / (2 lambda_max) for Problem 2) is
in the report only where its theorem's assumptions hold (one fixed graph, Assumption 4:
a spanning tree and distinct real Laplacian eigenvalues; Problem 1 also 0 < gamma <
Re lambda2); otherwise ``tau_star_not_applicable`` holds the reason. Beyond the paper,
``delay_margin`` is the margin of any fixed digraph, per eigenvalue (complex ones too),
in continuous time and for the sampled-data loop the simulator runs
(:mod:`coopsim.model.margins`); ``delay_margin_not_applicable`` says why it is missing.
Neither is ever a non-finite or non-positive number.

Faults (``faults:``, docs/FAULTS.md): ``fault_intervals`` says, per interval between fault
ticks, whether the remaining graph (with the virtual agent) keeps a spanning tree, i.e.
whether the theorem still predicts agreement (coopsim.faults.theory_of_faults).

Numerical horizon. ``sigma_horizon_s``: x_k = q_k e^{(k-2) gamma t} amplifies the float64
rounding of q_k; ``sigma_horizon_noise_s`` (with ``physics.pose_noise`` > 0) the same for
measurement noise, which is far larger than rounding.
"""

from __future__ import annotations

import sys
from functools import cached_property, lru_cache
from typing import NamedTuple

import numpy as np

from coopsim.build import Built
from coopsim.errors import AssumptionError, ConfigError
from coopsim.model.graphs import Digraph
from coopsim.model.margins import consensus_eigenvalues, delay_margin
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


class _Facts:
    """What the report asks of one graph, each asked once: a sweep's runs share their
    graph, and every answer is a function of the graph's weight matrix (Digraph hashes
    and compares by it), so :func:`_facts` keeps one of these per distinct graph. The
    answers are immutable (floats, bools, strings, tuples, read-only arrays)."""

    def __init__(self, g: Digraph):
        self.g = g

    @cached_property
    def eigenvalue_pairs(self) -> tuple[tuple[float, float], ...]:
        return tuple((float(z.real), float(z.imag)) for z in self.g.eigenvalues())

    @cached_property
    def lambda2(self) -> float:
        return self.g.lambda2()

    @cached_property
    def lambda_max(self) -> float:
        return self.g.lambda_max()

    @cached_property
    def spanning_tree(self) -> bool:
        return self.g.has_spanning_tree()

    @cached_property
    def distinct_real(self) -> bool:
        return self.g.eigenvalues_distinct_real()

    @cached_property
    def eigenvalues_text(self) -> str:
        return str(np.round(self.g.eigenvalues(), 6).tolist())

    @cached_property
    def not_distinct_real(self) -> str:
        """Why Assumption 4 fails, for a graph whose eigenvalues are not distinct and real."""
        lam = self.g.eigenvalues()
        scale = 1e-9 * max(1.0, float(np.abs(lam).max()))
        if np.any(np.abs(lam.imag) > scale):
            pairs = sorted(
                {(round(z.real, 4), round(abs(z.imag), 4)) for z in lam if z.imag > scale}
            )
            return "complex eigenvalues " + ", ".join(f"{a:g}+-{b:g}i" for a, b in pairs)
        return "repeated eigenvalues"

    @cached_property
    def left_eigenvector(self) -> np.ndarray:
        return self.g.left_eigenvector()

    @cached_property
    def consensus_eigenvalues(self) -> np.ndarray:
        """L's nonzero eigenvalues (read-only); ConfigError (not kept) without a spanning
        tree."""
        lam = consensus_eigenvalues(self.g.laplacian())
        lam.setflags(write=False)
        return lam

    @cached_property
    def agents(self) -> _Facts:
        """The facts of the graph among the agents (without the virtual agent)."""
        return _facts(_agents_only(self.g)) if self.g.has_virtual else self

    @cached_property
    def balanced(self) -> bool:
        return self.g.is_balanced()

    @cached_property
    def lambda2_sym(self) -> float:
        return self.g.lambda2_sym()


@lru_cache(maxsize=256)
def _facts(g: Digraph) -> _Facts:
    return _Facts(g)


def _bits(a: np.ndarray | None) -> tuple | None:
    """An array as a memo key that tells apart what == would not (-0.0 and 0.0)."""
    if a is None:
        return None
    a = np.ascontiguousarray(a)
    return a.dtype.str, a.shape, a.tobytes()


def _unbits(key: tuple | None) -> np.ndarray | None:
    """The read-only array of a :func:`_bits` key."""
    if key is None:
        return None
    dtype, shape, raw = key
    return np.frombuffer(raw, dtype=dtype).reshape(shape)


def report(built: Built) -> dict:
    """The theory report as plain data (printed by ``coopsim check``, in summary.json)."""
    scn = built.scenario
    if scn.controller.custom is not None:  # a user's controller: no theorem is claimed
        return {
            "theorem": None,
            "problem": scn.problem,
            "assumptions": [],
            "notes": [
                f"user controller {scn.controller.custom}: the paper's theorems are not "
                "claimed for it"
            ],
            "controller": scn.controller.custom,
        }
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

    facts = [_facts(g) for g in graphs]

    if graphs:
        out["lambda2"] = float(min(f.lambda2 for f in facts))
        out["lambda_max"] = float(max(f.lambda_max for f in facts))
        out["eigenvalues"] = [[list(z) for z in f.eigenvalue_pairs] for f in facts]
    if kind == "fixed" and graphs:
        f = facts[0]
        items.append(
            _item(
                "spanning tree (Assumption 1)",
                f.spanning_tree,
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
            items.append(
                _item(
                    "Laplacian eigenvalues distinct and real (Assumption 4)",
                    f.distinct_real,
                    f"eigenvalues {f.eigenvalues_text}",
                )
            )
    elif kind == "switching" and graphs:
        for i, f in enumerate(facts):
            a = f.agents
            items.append(
                _item(f"graph {i + 1} balanced", a.balanced, "Assumption 3 (among the agents)")
            )
            if not virtual:
                items.append(_item(f"graph {i + 1} spanning tree", a.spanning_tree, "Assumption 3"))
        out["lambda2_sym"] = float(min(f.agents.lambda2_sym for f in facts))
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

    shift = scn.controller.gamma if scn.problem == "stationary" else 0.0
    _margin(built, out, kind, delayed, shift, facts)
    if scn.problem == "stationary":
        _problem1(built, out, items, kind, virtual, delayed, facts)
    else:
        _problem2(built, out, items, delayed, facts)
    if built.faults is not None:  # per interval between fault ticks: the remaining graph
        from coopsim.faults import theory_of_faults

        theory_of_faults(built, out)
    return out


MARGIN_METHOD = (
    "per Laplacian eigenvalue lambda (complex too): continuous, the first imaginary-axis "
    "crossing of s - g + lambda e^(-tau (s - g)) (phase condition solved by brentq, checked "
    "against the Lambert W rightmost root); sampled, the first crossing of |z| = e^(-g dt) "
    "by z^(N+1) (z - 1) + lambda dt = 0 (zero-order hold, delay N whole ticks; "
    "tau = (N + delta) dt inside a step); g = gamma (Problem 1, q1 modes) or 0 (Problem 2)"
)


def _margin(built, out: dict, kind: str, delayed: bool, shift: float, facts: list) -> None:
    """``delay_margin`` of a fixed graph (module docstring), or, where it is missing and
    the scenario has a delay, ``delay_margin_not_applicable`` with the reason."""
    scn = built.scenario
    if kind != "fixed" or not built.graphs:
        if delayed:
            what = "a proximity graph" if scn.proximity is not None else "switching graphs"
            out["delay_margin_not_applicable"] = (
                f"{what}: the per-eigenvalue margin needs one fixed graph (the modes of a "
                "switched loop do not decouple)"
            )
        return
    key, value = _margin_entry(facts[0], shift, built.dt, scn.physics.time_scale, scn.control_hold)
    out[key] = value if isinstance(value, str) else {k: _thaw(v) for k, v in value}


def _thaw(v):
    return list(v) if isinstance(v, tuple) else v


@lru_cache(maxsize=256)
def _margin_entry(facts: _Facts, shift: float, dt: float, time_scale: float, hold: str):
    """("delay_margin", its entry as (key, value) pairs, lists as tuples) or
    ("delay_margin_not_applicable", the reason): a function of the graph, the shift and
    the clock, made once for the runs of a sweep that share them."""
    try:
        dm = delay_margin(
            facts.consensus_eigenvalues,
            shift=shift,
            dt=dt,
            time_scale=time_scale,
            sampled=hold == "zoh",
        )
    except ConfigError as exc:
        return "delay_margin_not_applicable", str(exc)
    if not (np.isfinite(dm.continuous) and dm.continuous > 0):
        return "delay_margin_not_applicable", f"no positive finite margin (got {dm.continuous!r})"
    sampled = dm.sampled if dm.sampled is not None and np.isfinite(dm.sampled) else None
    res = {
        "continuous_s": float(dm.continuous),
        "sampled_s": None if sampled is None or sampled <= 0 else float(sampled),
        "dt": float(dm.dt),
        "method": MARGIN_METHOD,
        "worst_eigenvalue": (float(dm.eigenvalue.real), float(dm.eigenvalue.imag)),
        "crossing_omega": float(dm.omega),
        "shift": float(dm.shift),
        "time_scale": float(dm.time_scale),
    }
    if res["sampled_s"] is not None:
        n = dm.first_unstable_steps
        res["sampled_last_stable_s"] = float(f"{(n - 1) * dm.dt:.12g}")
        res["sampled_first_unstable_s"] = float(f"{n * dm.dt:.12g}")
        z = dm.sampled_eigenvalue
        res["sampled_worst_eigenvalue"] = (float(z.real), float(z.imag))
    elif hold != "zoh":
        res["sampled_not_applicable"] = f"control_hold: {hold} (no zero-order hold)"
    elif sampled is not None and sampled <= 0:
        res["sampled_unstable"] = True
        res["sampled_not_applicable"] = (
            f"the sampled loop is unstable without delay at dt = {dm.dt:g} s "
            "(|1 - lambda dt| >= e^(-g dt)): shorten control_step"
        )
    else:
        res["sampled_not_applicable"] = "no crossing found within twice the continuous margin"
    return "delay_margin", tuple(res.items())


def _tau_star_reason(built, out: dict, kind: str, gamma: float | None, facts) -> str | None:
    """Why tau* does not apply (its theorem's assumptions fail), or None when it does.
    ``gamma`` None for Problem 2 (pi / (2 lambda_max), no gamma condition)."""
    scn = built.scenario
    if scn.proximity is not None or not built.graphs:
        return "proximity graph with delay: no theorem of the paper covers it"
    if kind != "fixed":
        return "switching with delay: the paper omits this case (end of Section III-C)"
    f = facts[0]
    if not f.spanning_tree:
        return "Assumption 4 fails: the graph has no spanning tree"
    if not f.distinct_real:
        return (
            f"Assumption 4 fails: the Laplacian has {f.not_distinct_real}; the bound assumes "
            "distinct real eigenvalues (see delay_margin for this graph)"
        )
    if gamma is not None and not 0 < gamma < out["lambda2"]:
        return (
            f"gamma = {gamma:g} is not in (0, Re lambda2 = {out['lambda2']:.6g}): "
            "eq. (31) needs 0 < gamma < lambda2"
        )
    return None


def _delay_items(built, out: dict, items: list, kind: str, gamma: float | None, facts) -> None:
    """tau* (where it applies) and the delay-margin check, for a delayed scenario."""
    scn = built.scenario
    tau = worst_delay(scn)
    reason = _tau_star_reason(built, out, kind, gamma, facts)
    if reason is not None:
        out["tau_star_not_applicable"] = reason
    else:
        lam = out["lambda_max"]
        if gamma is None:
            ts, name = tau_star_linear(lam), "tau < tau* = pi / (2 lambda_max) (Theorem 11)"
            detail = f"tau = {tau}, tau* = {ts:.6g}"
        else:
            ts, name = tau_star(gamma, lam), "tau < tau* (eq. 31)"
            detail = f"tau = {tau}, tau* = {ts:.6g} (lambda_max = {lam:.6g})"
        out["tau_star"] = ts
        items.append(_item(name, tau < ts, detail))
    dm = out.get("delay_margin")
    if dm is None:
        return
    sampled = dm["sampled_s"]
    bound = sampled if sampled is not None else dm["continuous_s"]
    re, im = dm["worst_eigenvalue"]
    detail = f"tau = {tau}, "
    if sampled is not None:
        detail += (
            f"sampled-data margin {sampled:.6g} s at dt = {dm['dt']:g} s (stable up to "
            f"{dm['sampled_last_stable_s']:.6g} s, unstable from "
            f"{dm['sampled_first_unstable_s']:.6g} s), "
        )
    detail += f"continuous {dm['continuous_s']:.6g} s (worst eigenvalue {re:.4g}{im:+.4g}i)"
    holds: bool | None = tau < bound and not dm.get("sampled_unstable", False)
    if dm.get("sampled_unstable"):
        detail += f"; {dm['sampled_not_applicable']}"
    elif not built.channel.ideal:
        holds = None
        detail += "; the margin is for one delay on every link: per-link delays, jitter and loss "
        detail += "are not covered"
    items.append(_item("tau below the delay margin (any digraph, sampled loop)", holds, detail))


def _problem1(built, out, items, kind, virtual, delayed, facts):
    scn, c = built.scenario, built.scenario.controller
    mu = _bits(built.mu)
    om = _omega(c.gamma, c.beta, mu)
    out["omega_eigenvalues"] = [list(z) for z in om.pairs]
    out["mu"] = built.mu.tolist()
    items.append(_item("Omega Hurwitz", om.hurwitz, f"eigenvalues of Omega: {om.text}"))
    _horizons(built, out)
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
            om2 = _omega(c.gamma, b2, mu)
            out["omega_limit_eigenvalues"] = [list(z) for z in om2.pairs]
            items.append(
                _item(
                    "Omega(beta') Hurwitz, beta' = -beta gamma / (alpha1 - gamma) (Lemma 4)",
                    om2.hurwitz,
                    f"beta' = {b2:.6g}, eigenvalues {om2.text}; needed because "
                    "alpha10 != gamma leaves e^(gamma t)(q1_j - q10) -> "
                    f"{a1 * c.beta / (a1 - c.gamma):.4g}, not 0",
                )
            )
    if delayed:
        _delay_items(built, out, items, kind, c.gamma, facts)
    if not om.hurwitz:
        return  # no limit exists (Lemma 4); the failed check above says so
    if built.graphs and kind == "fixed" and facts[0].spanning_tree:
        if virtual:
            out["c_predicted"] = [0.0] * built.n
        else:
            out["c_predicted"] = list(_limit(built, facts[0]))
    elif kind == "switching" and built.graphs:
        if virtual:
            out["c_predicted"] = [0.0] * built.n
        elif all(f.agents.balanced for f in facts):
            out["c_predicted"] = list(_limit(built, None))


class _Omega(NamedTuple):
    pairs: tuple[tuple[float, float], ...]  # (re, im) of each eigenvalue
    hurwitz: bool
    text: str  # rounded to 6 digits, as the report prints them


@lru_cache(maxsize=256)
def _omega(gamma: float, beta: float, mu: tuple) -> _Omega:
    """The eigenvalues of Omega(gamma, beta, mu) (mu a :func:`_bits` key), as the report
    gives them; gamma > 0 and beta != 0 (the scenario checks them), so float keys are
    exact."""
    eig = np.linalg.eigvals(omega_matrix(gamma, beta, _unbits(mu)))
    return _Omega(
        tuple((float(z.real), float(z.imag)) for z in eig),
        bool((eig.real < 0).all()),
        str(np.round(eig, 6).tolist()),
    )


def _limit(built, facts: _Facts | None) -> tuple[float, ...]:
    """Theorem 1's limit c at the run's initial state, with w the left eigenvector of the
    graph of ``facts`` or, for None, uniform (balanced switching graphs)."""
    scn, c = built.scenario, built.scenario.controller
    chained = scn.agents.model == "chained"
    offsets = None if chained else _bits(built.offsets)
    return _limit_of(
        facts, built.m, chained, _bits(built.initial), offsets, c.gamma, c.beta, _bits(built.mu)
    )


@lru_cache(maxsize=256)
def _limit_of(facts, m, chained, initial, offsets, gamma, beta, mu) -> tuple[float, ...]:
    q0 = _unbits(initial)
    if not chained:  # poses: the chained states of (58)
        from coopsim.model.chained import poses_to_chained

        q0 = poses_to_chained(q0, _unbits(offsets))
    w = np.full(m, 1.0 / m) if facts is None else facts.left_eigenvector
    return tuple(predicted_limit_theorem1(q0, w, gamma, beta, _unbits(mu)).tolist())


def _horizons(built, out: dict) -> None:
    """``sigma_horizon_s`` and, with pose noise, ``sigma_horizon_noise_s`` (s).

    The sigma-process (11) multiplies q_k by e^{(k-2) gamma t}, so an error e in q_n grows
    to O(1) in x_n, and in the law's command, after

        T = ln(1 / e) / ((n - 2) gamma)

    float64 rounding: e = eps R, R = 4 max |initial state| (scenario units), ~105 s for
    the paper's robots. Gaussian pose noise of std sigma = ``physics.pose_noise``
    (scenario units) reaches q3 (n = 3, a rotation of the position error) with the same
    std, e = sigma: T = ln(1 / sigma) / gamma, 15 s for sigma = 0.01 at gamma = 0.3
    (tests/test_margins.py: a noisy kinematic run's command error reaches ~1 there).
    Beyond T the law runs on noise. Pose noise applies in dynamic mode (physics/plant.py).
    """
    scn, c = built.scenario, built.scenario.controller
    rate = (built.n - 2) * c.gamma
    size = max(1.0, float(np.abs(built.initial).max()) * 4)
    horizon = float(np.log(1 / (sys.float_info.epsilon * size)) / rate)  # np.finfo: ~25 us
    out["sigma_horizon_s"] = horizon
    if scn.duration > horizon:
        out["notes"].append(
            f"duration {scn.duration} s exceeds the sigma-process' numerical horizon "
            f"~{horizon:.0f} s: x_k = q_k e^((k-2) gamma t) amplifies float64 rounding of q_k "
            "towards O(1): the run loses accuracy and may diverge; shorten it or lower gamma"
        )
    sigma = scn.physics.pose_noise if scn.agents.model == "unicycle" else 0.0
    if sigma > 0:
        noisy = float(max(0.0, np.log(1 / sigma)) / rate)
        out["sigma_horizon_noise_s"] = noisy
        if scn.duration > noisy:
            out["notes"].append(
                f"with physics.pose_noise = {sigma:g} (dynamic mode) the sigma-process' "
                f"horizon is ~{noisy:.3g} s (ln(1/noise)/((n-2) gamma)), shorter than the "
                f"duration {scn.duration} s: past it the law runs on the amplified noise"
            )


def _problem2(built, out, items, delayed, facts):
    _assumptions_5_6(built, out, items)
    if delayed:
        kind = "fixed" if built.scenario.graph is not None else "switching"
        _delay_items(built, out, items, kind, None, facts)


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


def _positive(x) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and np.isfinite(x) and x > 0


def format_margin(rep: dict) -> list[str]:
    """The delay-bound lines of the report: tau* or why not, the delay margin or why not.
    Only finite positive numbers are printed as bounds."""
    lines = []
    if _positive(rep.get("tau_star")):
        lines.append(f"tau_star: {rep['tau_star']:.6g}")
    elif "tau_star_not_applicable" in rep:
        lines.append(f"tau_star: not applicable: {rep['tau_star_not_applicable']}")
    dm = rep.get("delay_margin")
    if dm is not None and _positive(dm.get("continuous_s")):
        re, im = dm["worst_eigenvalue"]
        text = f"delay_margin: continuous {dm['continuous_s']:.6g} s"
        if _positive(dm.get("sampled_s")):
            text += (
                f", sampled {dm['sampled_s']:.6g} s at dt = {dm['dt']:g} s (stable up to "
                f"{dm['sampled_last_stable_s']:.6g} s, unstable from "
                f"{dm['sampled_first_unstable_s']:.6g} s)"
            )
        elif dm.get("sampled_not_applicable"):
            text += f", sampled: not applicable: {dm['sampled_not_applicable']}"
        lines.append(text + f"; worst eigenvalue {re:.6g}{im:+.6g}i")
    elif "delay_margin_not_applicable" in rep:
        lines.append(f"delay_margin: not applicable: {rep['delay_margin_not_applicable']}")
    return lines


def format_report(rep: dict) -> str:
    lines = [f"theorem: {rep['theorem'] or 'none (beyond the paper)'}"]
    for key in ("lambda2", "lambda_max", "lambda2_sym"):
        if key in rep:
            lines.append(f"{key}: {rep[key]:.6g}")
    lines += format_margin(rep)
    for key, what in (
        ("sigma_horizon_s", "float64 rounding"),
        ("sigma_horizon_noise_s", "pose noise"),
    ):
        if _positive(rep.get(key)):
            lines.append(f"{key}: {rep[key]:.4g} ({what})")
    if "c_predicted" in rep:
        lines.append("c_predicted: [" + ", ".join(f"{v:.6g}" for v in rep["c_predicted"]) + "]")
    for a in rep["assumptions"]:
        mark = {True: "ok  ", False: "FAIL", None: "?   "}[a["holds"]]
        lines.append(f"  [{mark}] {a['name']}: {a['detail']}")
    for n in rep["notes"]:
        lines.append(f"  note: {n}")
    if "fault_intervals" in rep:
        from coopsim.faults import format_intervals

        lines += format_intervals(rep)
    return "\n".join(lines)
