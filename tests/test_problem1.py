"""Theorems 1-6 against simulation (kinematic mode, sampled-data ZOH at dt).

Tolerances: the loop is a digital implementation of the continuous-time laws. q1's
limit is exact (the eta feedforward is integrated exactly over each hold, so w^T q1
gains exactly beta/gamma), hence 1e-6. The other limits carry an O(dt) sampling error,
checked by halving dt; and the sigma-process amplifies float64 rounding of q_k by
e^{(k-2) gamma t}, which sets a floor near 1e-3 at t = 80 s for the robots (about
1e-13 * e^{24}), so runs that must reach zero are judged at t = 60 s.
"""

from __future__ import annotations

import numpy as np
import pytest

from coopsim.build import build
from coopsim.model.theory_math import tau_star
from coopsim.runner import run_scenario
from coopsim.theory import report

from conftest import scenario

PROBE = "theorem5_chained_probe.yaml"  # chained n = 3, m = 5, path graph, delay 0.1 s


def probe(**changes):
    """The probe without delay unless ``comms__delay`` is given (conftest.scenario keys)."""
    return scenario(PROBE, **{"comms__delay": 0.0, **changes})


def final_q(scn):
    res = run_scenario(scn)
    assert res.summary["status"] == "completed", res.summary.get("cause")
    return res.arrays["q"][-1], res


def test_theorem1_limit_c1_exact_and_c2_first_order_in_dt():
    errs = []
    for dt in (0.01, 0.005):
        q, res = final_q(probe(control_step=dt))
        c = np.array(res.theory["c_predicted"])
        assert np.abs(q[:, 0] - c[0]).max() < 1e-6  # eq. (9), exact under the ZOH
        assert np.abs(q[:, 2]).max() < 1e-6  # q3 -> 0
        errs.append(np.abs(q[:, 1] - c[1]).max())  # eq. (18)
    assert errs[1] < 0.012
    assert 1.7 < errs[0] / errs[1] < 2.3  # first order: halving dt halves the error


def test_theorem1_limit_unbalanced_graph_uses_left_eigenvector():
    q, res = final_q(probe(graph="{edges: [[1,2],[2,3],[3,1],[1,4],[4,5],[5,4]]}"))
    w = res.built.graphs[0].left_eigenvector()
    assert not np.allclose(w, w.mean())  # the test means something only if w is not uniform
    c = np.array(res.theory["c_predicted"])
    assert np.abs(q[:, 0] - c[0]).max() < 1e-6


def test_fig04_paper_case_heads_to_the_predicted_limit():
    q, res = final_q(scenario("paper/fig04_fixed_graph.yaml"))
    c = np.array(res.theory["c_predicted"])
    assert res.theory["theorem"] == "Theorem 1"
    assert np.abs(q[:, 0] - c[0]).max() < 1e-6
    # Omega = -0.025 (the paper's mu_3): x3 has a 40 s time constant, so by t = 80 s the
    # formation error has fallen by about e^{-2} from its peak, not to zero
    s = res.summary["metrics"]["formation_error"]
    assert s["final"] < 0.1 * s["max"]


@pytest.mark.parametrize(
    "rel",
    [
        "theorem2_virtual_agent.yaml",
        "theorem4_switching_virtual.yaml",
        "theorem6_virtual_delay.yaml",
    ],
)
def test_virtual_agent_theorems_reach_zero(rel):
    q, res = final_q(scenario(rel, duration=60.0))
    assert res.theory["c_predicted"] == [0.0, 0.0, 0.0]
    assert np.abs(q).max() < 2e-3
    assert res.summary["metrics"]["formation_error"]["final"] < 2e-3


def test_chained_n5_theorem2_reaches_zero():
    q, _ = final_q(scenario("chained_n5_theorem2.yaml"))
    assert np.abs(q).max() < 1e-3


def test_theorem3_switching_limit_uses_uniform_weights():
    errs = []
    for dt in (0.01, 0.005):
        q, res = final_q(
            scenario(
                "paper/fig08_switching.yaml",
                duration=60.0,
                controller__mu="[-0.8]",
                control_step=dt,
            )
        )
        assert res.theory["theorem"] == "Theorem 3"
        c = np.array(res.theory["c_predicted"])
        assert abs(c[0] - (np.mean(res.arrays["q"][0][:, 0]) + 1 / 0.3)) < 1e-12
        assert np.abs(q[:, 0] - c[0]).max() < 1e-6
        assert set(np.unique(res.arrays["graph"])) == {0, 1}
        errs.append(np.abs(q[:, 1] - c[1]).max())
    # first order in dt; the constant is larger than the probe's as q2 is ~35x larger
    assert errs[1] < 0.15
    assert 1.7 < errs[0] / errs[1] < 2.3


def test_theorem4_as_printed_is_flagged_and_diverges():
    scn = scenario("theorem4_as_printed.yaml")
    rep = report(build(scn))
    failed = [a["name"] for a in rep["assumptions"] if a["holds"] is False]
    assert any("Omega(beta')" in name for name in failed)
    res = run_scenario(scn)
    assert res.summary["status"] == "diverged"


def test_tau_star_is_the_sharp_delay_bound():
    """Theorem 5: converges just below tau* (eq. 31) and diverges just above it."""
    rep = report(build(probe(comms__delay=0.1)))
    ts = rep["tau_star"]
    assert ts == pytest.approx(tau_star(0.3, 2 + 2 * np.cos(np.pi / 5)), rel=1e-12)
    below = run_scenario(probe(comms__delay=round(0.95 * ts, 2)))
    assert below.summary["status"] == "completed"
    assert below.summary["metrics"]["disagreement"]["final"] < 0.05
    above = run_scenario(probe(comms__delay=round(1.05 * ts, 2), checks__enforce="false"))
    assert above.summary["status"] == "diverged"


def test_delay_beyond_tau_star_is_refused_unless_overridden():
    from coopsim.errors import AssumptionError

    with pytest.raises(AssumptionError, match=r"tau < tau\*"):
        run_scenario(probe(comms__delay=0.5))


def test_same_scenario_twice_gives_identical_arrays():
    scn = scenario(
        "paper/fig05_delay.yaml",
        duration=5.0,
        comms="{delay: 0.1, jitter: 0.05, loss: {model: gilbert_elliott, "
        "p_good_to_bad: 0.1, p_bad_to_good: 0.3}}",
        checks__enforce=False,
    )
    a, b = run_scenario(scn).arrays, run_scenario(scn).arrays
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_chained_n4_theorem1_limit():
    """n = 4 (Omega 2x2 placed at -0.5, -0.8): c1 and q3, q4 -> 0 to the transient left at
    50 s (e^{-gamma 50} ~ 3e-7); c2 with the first-order sampling error."""
    errs = []
    for dt in (0.01, 0.005):
        q, res = final_q(scenario("chained_n4_theorem1.yaml", control_step=dt))
        c = np.array(res.theory["c_predicted"])
        assert np.abs(q[:, 0] - c[0]).max() < 1e-5
        assert np.abs(q[:, 2:]).max() < 1e-5
        errs.append(np.abs(q[:, 1] - c[1]).max())
    assert 1.7 < errs[0] / errs[1] < 2.3


def test_divergence_past_the_numerical_horizon_names_it(capsys, tmp_path):
    """fig04 run for 160 s (horizon ~105 s): the banner warns before, and the divergence
    the rounding causes near 130 s is attributed to the horizon, not the law."""
    from coopsim.cli import main

    from conftest import SCENARIOS

    f = str(SCENARIOS / "paper" / "fig04_fixed_graph.yaml")
    code = main(["run", f, "--duration", "160", "--no-plots", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert code == 3
    assert "exceeds the sigma-process' numerical horizon" in out.splitlines()[0]
    assert "past the sigma-process' numerical horizon" in out and "not an unstable law" in out


def test_the_batched_sigma_law_is_its_plain_formulas_bit_for_bit():
    """message and control (n = 3 and 4, B runs, held eta) against (6)-(7), (11), (14)
    written out as the module docstring gives them, in its order of operations."""
    from coopsim.control.sigma import SigmaProcessController

    rng = np.random.default_rng(5)
    B, m = 6, 5
    for n in (3, 4):
        gamma, beta = rng.uniform(0.1, 1, B), rng.uniform(0.5, 2, B)
        mu, hold = rng.normal(size=(B, n - 2)), 0.01
        q, r = rng.normal(size=(B, m, n)), rng.normal(size=(B, m, 2))
        q[0, 0, 0] = r[1, 1, 1] = -0.0
        t = rng.uniform(0, 10, B)
        ctl = SigmaProcessController(n, gamma, beta, mu, None, hold)
        y, u = ctl.message(t, q), ctl.control(t, q, r)
        g, b_, e = gamma[:, None], beta[:, None], beta * np.exp(-gamma * t)
        scale = np.exp(gamma * t)[:, None]
        x = q[..., 2:] * (scale[:, :, None] if n == 3 else scale[:, None] ** np.arange(1, n - 1))
        mux = x[..., 0] * mu[:, :1] if n == 3 else (x @ mu[:, :, None])[..., 0]
        x2 = q[..., 1] - mux
        avg = -np.expm1(-gamma * hold) / (gamma * hold)
        u1 = -r[..., 0] + (e * avg)[:, None]
        ratio = b_ * u1 / e[:, None]
        gain = np.arange(1, n - 1) * g * mu
        gx = x[..., 0] * gain[:, :1] if n == 3 else (x @ gain[:, :, None])[..., 0]
        comp = gx + mu[:, :1] * (x2 + mux) * ratio
        if n > 3:
            comp = comp + (x[..., :-1] @ mu[:, 1:, None])[..., 0] * ratio
        assert y.tobytes() == np.stack([q[..., 0], x2], axis=-1).tobytes()
        assert u.tobytes() == np.stack([u1, comp - r[..., 1]], axis=-1).tobytes()
