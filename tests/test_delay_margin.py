"""The delay-margin experiment against the theory: Theorem 5's tau* (eq. 31).

The probe: chained n = 3, five agents on the bidirectional path (lambda_max = 2 + 2
cos(pi/5) = 3.618), gamma 0.3, Omega's eigenvalue -0.5, dt 0.01 s, 60 s; tau* = 0.3711 s,
computed here independently of the scenario's theory report. The loop is known to
converge at 0.36 s and diverge at 0.39 s.

Tolerance on the boundary, 3% of tau*: the search works on whole control steps, so the
boundary (midpoint of the last stable and first unstable delay) is known to +-dt/2
(1.35% of tau*); and the sampled-data loop's zero-order hold acts as about dt/2 of extra
delay, which moves its boundary below the continuous-time tau* by about that much
(another 1.35%). A boundary off by a whole step more than that would be a finding.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from coopsim.cli import main
from coopsim.config import read_yaml
from coopsim.errors import ConfigError
from coopsim.model.theory_math import tau_star
from coopsim.sweep import Criterion, Job, LocalBackend, find_margin, judge, margin, write_margin
from coopsim.sweep.margin import envelopes

from conftest import SCENARIOS

PROBE = read_yaml(SCENARIOS / "theorem5_chained_probe.yaml")  # chained, path, delay 0.1 s
TAU_STAR = tau_star(0.3, 2 + 2 * np.cos(np.pi / 5))


def probe_job(mode="kinematic"):
    return Job(PROBE, "probe", mode, ("checks.enforce=false",))


def test_tau_star_of_the_probe():
    assert TAU_STAR == pytest.approx(0.3711, abs=1e-4)


def test_judge_cases():
    assert judge("diverged", math.nan, 1.0, 0.05) == (False, "diverged")
    assert judge("completed", 0.01, 0.001, 0.05)[0]  # converged; rounding may creep up
    assert judge("completed", 1.5, 4.0, 0.05)[0]  # slow (fig05's 40 s mode) but decaying
    assert not judge("completed", 0.28, 0.12, 0.05)[0]  # growing past the tolerance
    t = np.linspace(0, 10, 1001)
    assert envelopes(t, t, 10.0) == (10.0, 5.0)  # max over [9, 10] and over [4, 5]
    # an oscillation's envelope, whatever its phase at t = 5 and t = 10
    e_end, e_mid = envelopes(t, 1 + 0.5 * np.sin(2 * np.pi * t / 1.3 + 0.4), 10.0)
    assert e_end == pytest.approx(1.5, abs=1e-3) and e_mid == pytest.approx(1.5, abs=1e-3)


def test_delay_margin_of_the_probe_is_tau_star(tmp_path):
    with LocalBackend(2) as backend:
        r = find_margin(probe_job(), backend, lo=0.3, hi=0.45, echo=None)
    assert r["theorem"] == "Theorem 5"
    assert r["tau_star"] == pytest.approx(TAU_STAR, rel=1e-12)
    assert r["first_unstable"] - r["last_stable"] == pytest.approx(0.01)
    assert 0.36 <= r["last_stable"] and r["first_unstable"] <= 0.39  # the known facts
    assert abs(r["boundary"] - TAU_STAR) / TAU_STAR < 0.03
    assert r["boundary"] < TAU_STAR  # the hold's extra dt/2 lowers the sampled boundary
    by_delay = {p["delay"]: p for p in r["probes"]}
    assert all(p["stable"] == (d <= r["last_stable"]) for d, p in by_delay.items())
    paths = write_margin(tmp_path, "probe", [r], Criterion())
    doc = json.loads((tmp_path / "delay_margin.json").read_text())
    assert doc["results"][0]["boundary"] == r["boundary"]
    assert "E_end <= max(E_mid, tol)" in doc["criterion"]
    row = (tmp_path / "delay_margin.csv").read_text().splitlines()[1]
    assert row.startswith("kinematic,Theorem 5,0.371")
    assert all(p.exists() for p in paths) and (tmp_path / "delay_margin.png").exists()


def test_bisection_alone_finds_the_same_boundary():
    with LocalBackend(1) as backend:
        r = find_margin(
            probe_job(), backend, lo=0.3, hi=0.4, echo=None, per_round=1, predicted=False
        )
    assert (r["last_stable"], r["first_unstable"]) == (0.36, 0.37)
    assert r["runs"] <= 2 + math.ceil(math.log2(10))


def test_batched_rounds_find_the_same_boundary_in_one_round():
    """By default a kinematic round runs 16 delays as one batch: the 10-step bracket is
    settled in a single round (its 9 interior delays), to the same boundary."""
    lines = []
    with LocalBackend(1) as backend:
        r = find_margin(probe_job(), backend, lo=0.3, hi=0.4, echo=lines.append, predicted=False)
    assert (r["last_stable"], r["first_unstable"]) == (0.36, 0.37)
    assert r["runs"] == 11  # lo, hi, then all 9 in one batch


class RecordingBackend(LocalBackend):
    """LocalBackend that keeps, for each round it is handed, each task's delays in steps."""

    def __init__(self, workers: int):
        super().__init__(workers)
        self.tasks: list[list[list[int]]] = []

    def imap(self, fn, job, tasks):
        tasks = list(tasks)
        self.tasks.append([[steps for steps, _ in items] for items, _ in tasks])
        return super().imap(fn, job, tasks)

    @property
    def rounds(self) -> list[list[int]]:
        """Each round's delays, its tasks' together."""
        return [[k for task in r for k in task] for r in self.tasks]

    @property
    def sizes(self) -> list[list[int]]:
        """The number of delays in each task of each round."""
        return [[len(task) for task in r] for r in self.tasks]


def test_a_correct_prediction_ends_the_search_in_its_first_round():
    """The first round also runs the delays either side of the predicted sampled-data
    margin (36 and 37 steps for the probe): they bracket the boundary to one step, so
    there is no second round, even with bisection's one delay a round. The verdicts are
    the runs', the same as a search without the prediction."""
    with RecordingBackend(1) as backend:
        r = find_margin(probe_job(), backend, lo=0.0, hi=0.75, echo=None, per_round=1)
    assert backend.rounds == [[0, 36, 37, 75]]
    assert (r["last_stable"], r["first_unstable"]) == (0.36, 0.37)
    with RecordingBackend(1) as backend:
        blind = find_margin(
            probe_job(), backend, lo=0.0, hi=0.75, echo=None, per_round=1, predicted=False
        )
    assert len(backend.rounds) > 2 and [0, 75] == backend.rounds[0]
    assert (blind["last_stable"], blind["first_unstable"]) == (0.36, 0.37)
    same = {p["steps"]: p["stable"] for p in blind["probes"]}
    assert all(same.get(p["steps"], p["stable"]) == p["stable"] for p in r["probes"])


def test_a_wrong_prediction_costs_two_probes_and_not_the_boundary(monkeypatch):
    """A prediction 4 steps high (as a dynamic loop's could be) puts two probes in the
    unstable range; the rounds then narrow the bracket below it to the same boundary."""
    theory = margin._theory

    def shifted(job, dt):
        th = theory(job, dt)
        dm = dict(th["delay_margin"])
        dm["sampled_first_unstable_s"] += 4 * dt
        return {**th, "delay_margin": dm}

    monkeypatch.setattr(margin, "_theory", shifted)
    with RecordingBackend(1) as backend:
        r = find_margin(probe_job(), backend, lo=0.0, hi=0.75, echo=None, per_round=1)
    assert backend.rounds[0] == [0, 40, 41, 75] and len(backend.rounds) > 1
    assert (r["last_stable"], r["first_unstable"]) == (0.36, 0.37)


def test_two_workers_split_a_kinematic_round_only_into_whole_batches():
    """A kinematic round is split among workers only in batches of 16 delays (a batch
    costs little more than one run: two halves would save less than the pool costs to
    start): a round that fits one batch is one task, run in this process; 32 delays are
    two tasks of 16. The same boundary either way."""
    with RecordingBackend(2) as backend:
        r = find_margin(probe_job(), backend, lo=0.3, hi=0.4, echo=None, predicted=False)
    assert (r["last_stable"], r["first_unstable"]) == (0.36, 0.37)
    assert backend.sizes == [[2], [9]]  # lo and hi, then the bracket's 9 delays
    with RecordingBackend(2) as backend:
        r = find_margin(probe_job(), backend, lo=0.0, hi=0.4, scan=30, echo=None, predicted=False)
    assert backend.sizes[0] == [16, 16]  # lo, hi and 30 scanned
    assert (r["last_stable"], r["first_unstable"]) == (0.36, 0.37)


def test_bounds_that_do_not_bracket_are_reported():
    with LocalBackend(2) as backend:
        r = find_margin(probe_job(), backend, lo=0.3, hi=0.33, echo=None)
        assert r["boundary"] is None and len(r["probes"]) == 2
        assert "still stable at the upper delay 0.33 s; raise --hi" in r["error"]
        r = find_margin(probe_job(), backend, lo=0.4, hi=0.45, echo=None)
        assert "not stable at the lower delay 0.4 s (diverged)" in r["error"]
        with pytest.raises(ConfigError, match=r"--lo: 0\.305 s is not a whole number"):
            find_margin(probe_job(), backend, lo=0.305, hi=0.4, echo=None)


def test_cli_delay_margin(tmp_path, capsys):
    import yaml

    path = tmp_path / "probe.yaml"
    path.write_text(yaml.safe_dump(PROBE))
    opts = "--lo 0.34 --hi 0.4 --scan 0 --workers 2 --no-plots"
    rc = main(["delay-margin", str(path), *opts.split(), "--out", str(tmp_path / "dm")])
    assert rc == 0
    out = capsys.readouterr().out
    assert "kinematic  Theorem 5     0.3711     0.36      0.37     0.365   0.984" in out
    assert not (tmp_path / "dm" / "delay_margin.png").exists()
    doc = json.loads((tmp_path / "dm" / "delay_margin.json").read_text())
    assert [p["steps"] for p in doc["results"][0]["probes"]] == [34, 36, 37, 40]
    # --no-prediction: lo and hi, then the bracket's 5 interior delays
    rc = main(["delay-margin", str(path), *opts.split(), "--no-prediction", "--out", str(tmp_path)])
    assert rc == 0 and "0.36      0.37     0.365" in capsys.readouterr().out
    doc = json.loads((tmp_path / "delay_margin.json").read_text())
    assert [p["steps"] for p in doc["results"][0]["probes"]] == [34, 35, 36, 37, 38, 39, 40]


@pytest.mark.physics
def test_dynamic_delay_margin_is_below_the_kinematic_one(tmp_path):
    """On fast-wheeled robots (scenarios/fig05_fast_wheels.yaml) the dynamic boundary sits
    under the kinematic one (0.355 vs 0.365 s, tau* = 0.371 s): the ~11 ms wheel servo
    adds lag on top of the comms delay. Tolerance: within 10 % of tau*, and not above the
    kinematic boundary."""
    f = str(SCENARIOS / "fig05_fast_wheels.yaml")
    code = main(
        ["delay-margin", f, "--mode", "kinematic", "dynamic", "--out", str(tmp_path), "--no-plots"]
    )
    assert code == 0
    data = json.loads((tmp_path / "delay_margin.json").read_text())
    rows = {r["mode"]: r for r in data["results"]}
    kin, dyn = rows["kinematic"]["boundary"], rows["dynamic"]["boundary"]
    assert 0.9 * TAU_STAR < dyn <= kin < TAU_STAR


# --------------------------------------------------------------------- any digraph
"""The predicted margins of theory["delay_margin"] (coopsim.model.margins) against the
experiment, on digraphs outside Assumption 4 (complex or repeated eigenvalues), weighted
and random ones, with and without the virtual agent, Problems 1 and 2, dt 0.01 and 0.02.

Each case runs the two whole-step delays the sampled-data prediction brackets the
boundary with: stable at the last one, unstable at the next. Tolerance: exact to the step,
because the simulator's loop is the sampled one of the prediction (q1 and z1 are exact
under the zero-order hold; the delay is a whole number of ticks). A finite horizon can
only hide a slowly growing root; the cases are ones where the unstable mode of the first
unstable delay shows within the run (docs/SWEEPS.md lists where it does not). The
continuous margin sits the hold's dt/2 above the sampled one, so the boundary is within
dt/2 of tau_c - dt/2."""


def _states(m: int, n: int = 3, seed: int = 0) -> list:
    return np.round(np.random.default_rng(seed).uniform(-2, 2, (m, n)), 3).tolist()


def _ring(m: int, weights=1.0) -> dict:
    return {"edges": [[i + 1, (i + 1) % m + 1] for i in range(m)], "weights": weights}


def _random_digraph(m: int, seed: int, p: float = 0.3) -> dict:
    """A random spanning tree plus each other edge with probability p, weights 0.5..2."""
    rng = np.random.default_rng(seed)
    perm = rng.permutation(m)
    edges = {(int(perm[rng.integers(0, k)]), int(perm[k])) for k in range(1, m)}
    edges |= {(a, b) for a in range(m) for b in range(m) if a != b and rng.random() < p}
    edges = sorted(edges)
    w = np.round(rng.uniform(0.5, 2.0, len(edges)), 2).tolist()
    return {"edges": [[a + 1, b + 1] for a, b in edges], "weights": w}


def _chained(problem: str, m: int, graph: dict, dt: float = 0.01, virtual=None) -> dict:
    d = {
        "name": "margin_case",
        "problem": problem,
        "control_step": dt,
        "agents": {"model": "chained", "n": 3, "initial_states": _states(m)},
        "graph": graph,
        "comms": {"delay": dt},
    }
    if problem == "stationary":
        d.update(duration=60.0, controller={"gamma": 0.3, "beta": 1.0, "eigenvalues": [-0.5]})
    else:
        d.update(
            duration=40.0,
            controller={"alpha": [1.0]},
            reference={"w1": "1 + 0.5*sin(t)", "w2": "cos(0.5*t)", "qd0": [0.0, 0.0, 0.0]},
        )
    if virtual is not None:
        d["virtual_agent"] = {"to": virtual, "weight": 1.0}
    return d


def _robots(rel: str, graph: dict, duration: float) -> dict:
    return {**read_yaml(SCENARIOS / rel), "graph": graph, "duration": duration}


MARGIN_CASES = {
    "P1 directed ring 6 (the issue)": _chained("stationary", 6, _ring(6)),
    "P1 directed ring 6, dt 0.02": _chained("stationary", 6, _ring(6), dt=0.02),
    "P1 weighted directed ring 5": _chained("stationary", 5, _ring(5, [0.5, 2.0, 1.0, 1.5, 0.8])),
    "P1 random digraph m=7": _chained("stationary", 7, _random_digraph(7, 11)),
    "P1 random digraph m=6, virtual to 2, 4": _chained(
        "stationary", 6, _random_digraph(6, 5), virtual=[2, 4]
    ),
    "P2 directed ring 6, virtual to all": _chained("tracking", 6, _ring(6), virtual="all"),
    "P2 random digraph m=6": _chained("tracking", 6, _random_digraph(6, 3)),
    "P2 random digraph m=6, dt 0.02": _chained("tracking", 6, _random_digraph(6, 3), dt=0.02),
    "P2 robots, directed ring 5, virtual": _robots(
        "paper/fig11_tracking_delay.yaml", {"family": "cycle", "directed": True}, 40.0
    ),
    "P1 robots, random digraph m=5, virtual": _robots(
        "theorem6_virtual_delay.yaml", _random_digraph(5, 2), 60.0
    ),
}


@pytest.fixture(scope="module")
def backend():
    with LocalBackend(2) as b:
        yield b


def _predicted(data: dict) -> dict:
    from coopsim.build import build
    from coopsim.config import parse_scenario
    from coopsim.theory import report

    return report(build(parse_scenario(data, source="case")))


@pytest.mark.parametrize("name", list(MARGIN_CASES))
def test_the_sampled_prediction_is_the_boundary(name, backend):
    data = MARGIN_CASES[name]
    th = _predicted(data)
    dm, dt = th["delay_margin"], data["control_step"]
    lo, hi = dm["sampled_last_stable_s"], dm["sampled_first_unstable_s"]
    job = Job(data, name, "kinematic", ("checks.enforce=false",))
    r = find_margin(job, backend, lo=lo, hi=hi, crit=Criterion(metric="disagreement"), echo=None)
    assert r["error"] is None, r["error"]  # stable at lo, unstable at hi: the step predicted
    assert (r["last_stable"], r["first_unstable"]) == (lo, hi)
    assert r["predicted_sampled"] == dm["sampled_s"] and lo < dm["sampled_s"] <= hi
    assert abs(r["boundary"] - (dm["continuous_s"] - dt / 2)) <= 0.6 * dt  # the hold's shift
    if "Assumption 4 fails" in (th.get("tau_star_not_applicable") or ""):
        assert r["tau_star"] is None and "boundary_over_tau_star" not in r


def test_the_issue_ring_quotes_no_tau_star_and_finds_the_boundary(tmp_path, backend):
    """coopsim check said tau < tau* = 0.607 on the 6-robot directed ring whose boundary is
    0.225 s: now tau* is marked not applicable, and the default search starts from twice
    the predicted margin, not from tau*."""
    data = MARGIN_CASES["P1 directed ring 6 (the issue)"]
    lines = []
    r = find_margin(
        Job(data, "ring6", "kinematic", ("checks.enforce=false",)),
        backend,
        lo=0.2,
        crit=Criterion(metric="disagreement"),
        echo=lines.append,
    )
    assert r["hi"] == pytest.approx(0.47)  # ceil(2 x 0.2332 / dt) steps
    assert r["boundary"] == pytest.approx(0.225)
    assert r["boundary_over_continuous"] == pytest.approx(0.225 / 0.23317, abs=1e-4)
    assert "tau_star: not applicable: Assumption 4 fails" in lines[0]
    assert "sampled 0.22817 s" in lines[0]
    write_margin(tmp_path, "ring6", [r], Criterion())
    row = (tmp_path / "delay_margin.csv").read_text().splitlines()
    cols = dict(zip(row[0].split(","), row[1].split(","), strict=False))
    assert cols["tau_star"] == "" and cols["predicted_sampled"].startswith("0.2281")


RINGS = [("stationary", m) for m in (4, 5, 6, 7, 8)] + [("tracking", 5), ("tracking", 6)]


@pytest.mark.slow
@pytest.mark.parametrize(("problem", "m"), RINGS)
def test_the_full_search_on_directed_rings(problem, m, backend):
    """The whole search from 0.6 to 1.4 times the prediction lands on the predicted step.
    Problem 2 on the rings of 4, 7 and 8 is left out (docs/SWEEPS.md): on the 4-ring the z1
    crossing lies 0.04 of a step above 0.55 s and z2, whose held compensation shifts its
    margin by a fraction of a step, is already unstable there; on the 7- and 8-rings the
    first unstable step grows at 0.005 and 0.001 /s, too slowly to show in 40-60 s (and
    the 40 s runs' 4 s envelope windows, shorter than w1's period 2 pi s, read a stable
    delay of the 7-ring as growing)."""
    data = _chained(problem, m, _ring(m))
    if problem == "stationary" and m == 8:
        data["controller"]["gamma"] = 0.2  # Re lambda2 = 0.293 of the 8-ring
    dm, dt = _predicted(data)["delay_margin"], data["control_step"]
    lo = round(0.6 * dm["sampled_s"] / dt) * dt
    hi = round(1.4 * dm["sampled_s"] / dt) * dt
    r = find_margin(
        Job(data, "ring", "kinematic", ("checks.enforce=false",)),
        backend,
        lo=lo,
        hi=hi,
        crit=Criterion(metric="disagreement"),
        echo=None,
    )
    assert (r["last_stable"], r["first_unstable"]) == (
        dm["sampled_last_stable_s"],
        dm["sampled_first_unstable_s"],
    )


def test_sweep_plots_draw_tau_star_only_where_it_applies(tmp_path):
    from coopsim.sweep.plots import plot_vs_param, tau_star_of

    def rows(ts):
        return [
            {
                "comms.delay": f"{d}",
                "tau_star": ts,
                "theorem": "Theorem 5",
                "status": "completed",
                "disagreement_final": 0.1 + d,
            }
            for d in (0.1, 0.2, 0.3)
        ]

    assert tau_star_of(rows(0.3711)) == (0.3711, False)
    assert tau_star_of(rows("")) == (None, True)  # a delay theorem without tau*: n/a
    assert tau_star_of(rows(float("nan"))) == (None, False)
    plot_vs_param(tmp_path / "p.png", rows(""), "comms.delay", "disagreement", [])
    assert (tmp_path / "p.png").stat().st_size > 0
