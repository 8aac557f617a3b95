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
from coopsim.sweep import Criterion, Job, LocalBackend, find_margin, judge, write_margin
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
        r = find_margin(probe_job(), backend, lo=0.3, hi=0.4, echo=None)
    assert (r["last_stable"], r["first_unstable"]) == (0.36, 0.37)
    assert r["runs"] <= 2 + math.ceil(math.log2(10))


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
