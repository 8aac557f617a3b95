"""Every scenario in scenarios/ loads, passes its own checks and runs (shortened)."""

from __future__ import annotations

import json

import pytest

from coopsim.cli import main

from conftest import ROOT, SCENARIOS, scenario_files

FILES = scenario_files()

# The theorem each scenario is written for (its file says why); a new scenario is added here.
THEOREM = {
    "chained_n4_theorem1.yaml": "Theorem 1",
    "chained_n4_theorem8.yaml": "Theorem 8",
    "chained_n5_theorem2.yaml": "Theorem 2",
    "chained_n5_theorem8.yaml": "Theorem 8",
    "faults_link_and_robot.yaml": "Theorem 8",
    "fig05_fast_wheels.yaml": "Theorem 5",
    "lossy_network.yaml": "Theorem 5",
    "paper/fig04_fixed_graph.yaml": "Theorem 1",
    "paper/fig05_delay.yaml": "Theorem 5",
    "paper/fig08_switching.yaml": "Theorem 3",
    "paper/fig10_virtual_tracking.yaml": "Theorem 8",
    "paper/fig11_tracking_delay.yaml": "Theorem 12",
    "paper/fig12_tracking_switching.yaml": "Theorem 10",
    "proximity_sensing.yaml": "Theorem 3",
    "theorem2_virtual_agent.yaml": "Theorem 2",
    "theorem4_as_printed.yaml": "Theorem 4",
    "theorem4_switching_virtual.yaml": "Theorem 4",
    "theorem5_chained_probe.yaml": "Theorem 5",
    "theorem6_virtual_delay.yaml": "Theorem 6",
    "theorem7_rendezvous.yaml": "Theorem 7",
}


def test_every_scenario_names_its_theorem():
    assert sorted(THEOREM) == FILES


def test_there_are_paper_scenarios():
    for prefix in ("fig04_", "fig05_", "fig08_"):
        assert any(f.startswith(f"paper/{prefix}") for f in FILES), prefix


@pytest.mark.parametrize("rel", FILES)
def test_scenario_runs_briefly(tmp_path, rel):
    code = main(["run", str(SCENARIOS / rel), "--duration", "0.5", "--out", str(tmp_path)])
    assert code == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "completed"
    assert summary["theory"]["theorem"] == THEOREM[rel]
    assert (tmp_path / "trajectory.npz").is_file()
    assert (tmp_path / "errors.png").is_file()
    for key in ("final_chained", "metrics", "theory", "t_end", "resolved_scenario"):
        assert key in summary


def test_diverged_run_keeps_its_data_and_exits_3(tmp_path):
    import numpy as np

    f = SCENARIOS / "theorem4_as_printed.yaml"
    assert main(["run", str(f), "--out", str(tmp_path), "--no-plots"]) == 3
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "diverged"
    assert "runaway" in summary["cause"]
    traj = np.load(tmp_path / "trajectory.npz")
    assert traj["t"][-1] == pytest.approx(summary["t_end"], abs=0.011)
    assert np.isfinite(traj["q"]).all()


def test_readme_lists_every_scenario_file():
    text = (ROOT / "README.md").read_text()
    for rel in FILES:
        assert f"`{rel}`" in text or f"`{rel.split('/')[-1]}`" in text, rel


def test_sigint_keeps_the_run_so_far_and_exits_130(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    import numpy as np

    f = str(SCENARIOS / "chained_n5_theorem8.yaml")
    cmd = [
        sys.executable,
        "-m",
        "coopsim",
        "run",
        f,
        "--duration",
        "400",
        "--out",
        str(tmp_path),
        "--no-plots",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().startswith("running chained_n5_theorem8")  # the loop starts
    cpu0 = _cpu_seconds(proc.pid)
    deadline = time.monotonic() + 60
    while _cpu_seconds(proc.pid) < cpu0 + 1.0 and time.monotonic() < deadline:
        time.sleep(0.05)  # a second of CPU inside the 10^6-tick loop
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    assert 0 < summary["t_end"] < 2000
    assert all(np.isfinite(m["final"]) for m in summary["metrics"].values())
    traj = np.load(tmp_path / "trajectory.npz")
    assert traj["t"][-1] == pytest.approx(summary["t_end"])
    assert np.isfinite(traj["q"]).all()


def _cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process, from /proc (Linux)."""
    import os

    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
