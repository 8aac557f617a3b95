"""Faults, hostile input and a new user's defects: each case here failed before its fix.

- SIGTERM is handled like Ctrl-C (run, compare, sweep, delay-margin, video): the outputs
  so far written, no partial file, exit 143, the cause naming the signal;
- an unreachable Ray cluster is one message within 15 s;
- without an EGL vendor, runs without video work and only rendering names the packages;
- a sweep killed by SIGKILL mid-row resumes with every row exactly once;
- YAML alias bombs, deep nesting and oversized files are refused with one message;
- scenario names are slugs, so outputs never leave renders/;
- the graph, output.dir, --random, did-you-mean, loss fields, the video's status line and
  labels, one palette, the comparison of a diverged run, the sweep plots' units.

Signals go to real subprocesses that are known to be inside the work (a banner line on
stdout, then CPU time consumed), never after a fixed sleep.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from coopsim.cli import main
from coopsim.config import (
    MAX_FILE_BYTES,
    apply_overrides,
    parse_scenario,
    read_yaml,
    scenario_dict,
    yaml_load,
)
from coopsim.constants import EXIT_TERMINATED, default_out
from coopsim.errors import ConfigError

from conftest import ROOT, SCENARIOS, assert_cli_error, scenario

FIG04 = str(SCENARIOS / "paper" / "fig04_fixed_graph.yaml")
FIG05 = str(SCENARIOS / "paper" / "fig05_delay.yaml")
FIG08 = str(SCENARIOS / "paper" / "fig08_switching.yaml")
LONG_CHAINED = str(SCENARIOS / "chained_n5_theorem8.yaml")


def _env(**extra) -> dict:
    env = dict(os.environ)
    for k in ("MUJOCO_GL", "PYOPENGL_PLATFORM"):
        env.pop(k, None)
    env.update(extra)
    return env


def _cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process, from /proc (Linux)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _burn(proc: subprocess.Popen, seconds: float = 1.0, timeout: float = 60) -> None:
    """Wait until ``proc`` has used ``seconds`` more CPU (it is inside its work)."""
    cpu0 = _cpu_seconds(proc.pid)
    deadline = time.monotonic() + timeout
    while _cpu_seconds(proc.pid) < cpu0 + seconds and time.monotonic() < deadline:
        assert proc.poll() is None, "finished before it could be signalled"
        time.sleep(0.05)


def _coopsim(*args, **kw) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "coopsim", *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
        env=kw.pop("env", None) or _env(),
        **kw,
    )


def _terminated(proc: subprocess.Popen, timeout: float = 60) -> str:
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=timeout)
    assert proc.returncode == EXIT_TERMINATED == 143, err
    assert "Traceback" not in err, err
    assert "terminated (SIGTERM)" in err, err
    return err


# --- A1. SIGTERM is Ctrl-C ---------------------------------------------------------------


def test_sigterm_keeps_the_run_so_far_and_exits_143(tmp_path):
    proc = _coopsim("run", LONG_CHAINED, "--duration", 400, "--out", tmp_path, "--no-plots")
    assert proc.stdout.readline().startswith("running chained_n5_theorem8")
    _burn(proc)
    _terminated(proc)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    assert summary["cause"] == "terminated (SIGTERM)"
    assert 0 < summary["t_end"] < 400
    traj = np.load(tmp_path / "trajectory.npz")
    assert traj["t"][-1] == pytest.approx(summary["t_end"])
    assert np.isfinite(traj["q"]).all()


@pytest.mark.physics
def test_sigterm_during_compare_keeps_both_runs_and_the_comparison(tmp_path):
    slow = "physics.timestep=0.0002"  # 50 MuJoCo steps a tick: a long dynamic run
    proc = _coopsim("compare", FIG04, "--out", tmp_path, "--set", slow)
    kin = tmp_path / "kinematic" / "summary.json"
    last = tmp_path / "kinematic" / "errors.png"  # the kinematic run's last file
    deadline = time.monotonic() + 120
    while not last.exists() and time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    _burn(proc, 2.0)  # now inside the dynamic run (minutes long at this physics step)
    _terminated(proc, timeout=180)  # it writes its outputs first
    assert json.loads(kin.read_text())["status"] == "completed"
    dyn = json.loads((tmp_path / "dynamic" / "summary.json").read_text())
    assert dyn["status"] == "interrupted" and dyn["cause"] == "terminated (SIGTERM)"
    cmp = json.loads((tmp_path / "comparison.json").read_text())
    assert cmp["stopped"]["dynamic"]["cause"] == "terminated (SIGTERM)"
    assert not list(tmp_path.glob("**/.*.partial"))


def test_sigterm_stops_a_sweep_keeping_its_rows_and_resume_completes(tmp_path):
    out = tmp_path / "sw"
    # --batch 1: one row per run, so the rows arrive one by one (batched workers write
    # theirs in chunks, and the signal could land after the last one)
    opts = "--duration 40 --quiet --param comms.delay=0:0.15:0.01 --workers 2 --batch 1 --no-plots"
    cmd = ["sweep", FIG05, *opts.split(), "--out", out]
    proc = _coopsim(*cmd)
    csv = out / "results.csv"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        if csv.exists() and len(csv.read_text().splitlines()) >= 3:
            break
        time.sleep(0.01)
    t0 = time.monotonic()
    err = _terminated(proc)
    assert time.monotonic() - t0 < 10  # the workers are stopped, not waited for
    assert "continue with --resume" in err
    from coopsim.sweep import ResultsTable

    before = {r["index"]: r["wall_s"] for r in ResultsTable(csv, ["comms.delay"]).read()}
    assert 2 <= len(before) < 16
    resumed = subprocess.run(
        [sys.executable, "-m", "coopsim", *map(str, cmd), "--resume"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert resumed.returncode == 0, resumed.stderr
    after = ResultsTable(csv, ["comms.delay"]).read()
    assert [r["index"] for r in after] == list(range(16))
    assert {r["index"]: r["wall_s"] for r in after if r["index"] in before} == before


def test_sigterm_stops_delay_margin_with_one_message(tmp_path):
    proc = _coopsim(
        "delay-margin", LONG_CHAINED, "--duration", 200, "--workers", 1,
        "--out", tmp_path, "--no-plots", "--set", "comms.delay=0",
    )  # fmt: skip
    assert proc.stdout.readline().startswith("delay margin of")
    _burn(proc)
    err = _terminated(proc)
    assert "interrupted before a mode finished" in err


@pytest.mark.render
def test_sigterm_during_video_leaves_no_partial_file_and_keeps_the_run(tmp_path):
    from coopsim.runner import run_scenario

    run_dir = tmp_path / "fig04"
    run_scenario(scenario("paper/fig04_fixed_graph.yaml", duration=40), "kinematic", run_dir)
    before = {p.name: p.read_bytes() for p in run_dir.iterdir()}
    proc = _coopsim("render", run_dir, "--width", 160, "--height", 120, env=_env(MUJOCO_GL="egl"))
    partial = run_dir / ".video.mp4.partial"
    deadline = time.monotonic() + 60
    while not partial.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    assert partial.exists(), "the encoder never started"
    _burn(proc, 0.5)  # some frames are rendered and encoded
    _terminated(proc)
    after = {p.name: p.read_bytes() for p in run_dir.iterdir()}
    assert after == before  # no video.mp4, no partial file, the run's files untouched


def test_terminated_is_a_keyboard_interrupt_and_the_exit_codes_are_distinct():
    from coopsim import constants
    from coopsim.cli import Terminated

    assert issubclass(Terminated, KeyboardInterrupt)
    assert constants.EXIT_INTERRUPTED == 128 + signal.SIGINT
    assert constants.EXIT_TERMINATED == 128 + signal.SIGTERM


SWALLOWED = """
import os, signal, sys
import coopsim.cli as cli

signal.signal(signal.SIGINT, signal.default_int_handler)  # as in a terminal


def swallowing(args):  # what pybind11 does when Ctrl-C arrives inside an argument's conversion
    try:
        if {send}:
            os.kill(os.getpid(), signal.SIGINT)
        for _ in range(10**7):
            pass
    except KeyboardInterrupt:
        raise TypeError("incompatible function arguments") from None
    raise TypeError("a bug")


cli.cmd_check = swallowing
sys.exit(cli.main(["check", "x.yaml"]))
"""


@pytest.mark.parametrize("send", [True, False])
def test_ctrl_c_that_an_extension_turns_into_another_error_still_interrupts(send):
    """A Ctrl-C that an extension swallows and replaces with an error of its own (MuJoCo's
    bindings: a TypeError when it arrives while they convert an argument) ends the command
    as interrupted (130, the usual message); the same error without a signal is a crash,
    with its traceback."""
    out = subprocess.run(
        [sys.executable, "-c", SWALLOWED.format(send=send)],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
    )
    if send:
        assert out.returncode == 130, out.stderr
        assert "coopsim: interrupted by the user (SIGINT)" in out.stderr
        assert "Traceback" not in out.stderr
    else:
        assert out.returncode == 1
        assert "TypeError: a bug" in out.stderr


@pytest.mark.parametrize("signalled", [True, False])
def test_a_run_whose_interrupt_an_extension_replaced_keeps_its_record(monkeypatch, signalled):
    """Inside the loop too: an error raised after a signal was counted (coopsim.interrupts)
    ends the run as interrupted with the ticks done so far, exactly as a Ctrl-C at the
    same tick does; the same error with no signal is raised."""
    from coopsim import Simulation, interrupts

    def stopped_at_tick_40(error):
        sim = Simulation(scenario("paper/fig04_fixed_graph.yaml", duration=1.0))
        loop, step = sim._loop, sim._loop.step

        def failing(command=None):
            if loop.k == 40:
                if error is TypeError and signalled:
                    interrupts.note()
                raise error("incompatible function arguments")
            step(command)

        monkeypatch.setattr(loop, "step", failing)
        return sim.run()

    if not signalled:
        with pytest.raises(TypeError):
            stopped_at_tick_40(TypeError)
        return
    res, ctrl_c = stopped_at_tick_40(TypeError), stopped_at_tick_40(KeyboardInterrupt)
    assert res.summary["status"] == ctrl_c.summary["status"] == "interrupted"
    assert res.arrays["t"][-1] == pytest.approx(0.39)  # the last tick fully logged
    assert res.arrays.keys() == ctrl_c.arrays.keys()
    for key, value in res.arrays.items():
        np.testing.assert_array_equal(value, ctrl_c.arrays[key], err_msg=key)


# --- A2. an unreachable Ray cluster -------------------------------------------------------


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize("address", ["127.0.0.1:{port}", "198.51.100.1:6379", "ray://{host}"])
def test_unreachable_ray_address_fails_within_15_s_with_one_message(address, tmp_path):
    address = address.format(port=_free_port(), host=f"127.0.0.1:{_free_port()}")
    args = ["sweep", FIG05, "--param", "comms.delay=0.1", "--duration", "1", "--backend", "ray"]
    args += ["--out", str(tmp_path / "sw")]
    t0 = time.monotonic()
    done = subprocess.run(
        [sys.executable, "-m", "coopsim", *args, "--address", address],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    assert time.monotonic() - t0 < 15
    assert done.returncode == 2
    lines = [ln for ln in done.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("coopsim: error: --address: no Ray cluster")
    assert not (tmp_path / "sw").exists()  # nothing written before the cluster answers


RAY_CLUSTER = """
import subprocess, sys
import ray
ray.init(num_cpus=1, include_dashboard=False)  # a running cluster, joined by its address
try:
    done = subprocess.run([sys.executable, "-m", "coopsim", *sys.argv[1:], "--address",
                           ray.get_runtime_context().gcs_address], capture_output=True, text=True)
finally:
    ray.shutdown()
print(done.returncode)
print(done.stderr, file=sys.stderr)
"""


@pytest.mark.slow
def test_a_running_ray_cluster_is_joined_by_its_address(tmp_path):
    pytest.importorskip("ray")
    args = ["sweep", FIG05, "--param", "comms.delay=0.1,0.2", "--duration", "1", "--quiet"]
    args += ["--backend", "ray", "--no-plots", "--out", str(tmp_path)]
    done = subprocess.run(
        [sys.executable, "-c", RAY_CLUSTER, *args], capture_output=True, text=True, cwd=ROOT,
        timeout=300,
    )  # fmt: skip
    assert done.stdout.strip() == "0", done.stderr
    assert [r["index"] for r in _rows(tmp_path)] == [0, 1]


def test_ray_address_auto_without_a_cluster_is_one_quick_message(tmp_path):
    pytest.importorskip("ray")
    args = ["sweep", FIG05, "--param", "comms.delay=0.1", "--duration", "1", "--backend", "ray"]
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    t0 = time.monotonic()
    done = subprocess.run(
        [sys.executable, "-m", "coopsim", *args, "--address", "auto", "--out", str(tmp_path)],
        capture_output=True, text=True, cwd=ROOT, timeout=60, env=env,
    )  # fmt: skip
    assert time.monotonic() - t0 < 15 and done.returncode == 2
    assert done.stderr.startswith("coopsim: error: --address: "), done.stderr  # or a stale one


def test_a_gcs_probe_that_kills_its_process_is_reported_not_fatal(monkeypatch):
    # Ray's GCS client can abort its process (a failed C++ check: Ray 2.61 with token
    # authentication on and no token); the probe runs in a child, so coopsim survives it
    from coopsim.sweep import backends

    monkeypatch.setattr(
        backends,
        "_GCS_PROBE",
        "import sys; sys.stderr.write('Check failed: token\\n'); sys.exit(1)",
    )
    why = backends._not_a_gcs("127.0.0.1", 6379)
    assert why == "Ray's GCS client exited with code 1: Check failed: token"
    monkeypatch.setattr(backends, "_GCS_PROBE", "print('error RpcError: 404')")
    assert backends._not_a_gcs("127.0.0.1", 6379) == "RpcError: 404"
    monkeypatch.setattr(backends, "_GCS_PROBE", "print('auth')")
    assert backends._not_a_gcs("127.0.0.1", 6379) is None


def test_malformed_ray_address_is_a_clear_error():
    from coopsim.sweep.backends import probe_address

    with pytest.raises(ConfigError, match="expected host:port"):
        probe_address("nowhere")


# --- A3. libEGL without a vendor ----------------------------------------------------------


@pytest.mark.physics
def test_without_an_egl_vendor_runs_work_and_only_video_names_the_packages(tmp_path):
    empty = tmp_path / "no_vendors"
    empty.mkdir()
    code = """
        import sys
        import coopsim, coopsim.physics, coopsim.render  # importing never needs a GL backend
        from coopsim.cli import main
        f, out = sys.argv[1], sys.argv[2]
        for mode in ("kinematic", "dynamic"):
            rc = main(["run", f, "--mode", mode, "--duration", "0.2", "--out", out + mode,
                       "--no-plots"])
            assert rc == 0, (mode, rc)
        print("ok")
    """
    for gl in (None, "egl"):
        env = _env(__EGL_VENDOR_LIBRARY_DIRS=str(empty), **({"MUJOCO_GL": gl} if gl else {}))
        done = subprocess.run(
            [sys.executable, "-c", textwrap.dedent(code), FIG04, str(tmp_path / "r")],
            capture_output=True, text=True, cwd=ROOT, env=env, timeout=240,
        )  # fmt: skip
        assert done.returncode == 0 and "Traceback" not in done.stderr, (gl, done.stderr)
    env = _env(__EGL_VENDOR_LIBRARY_DIRS=str(empty))
    video = subprocess.run(
        [sys.executable, "-m", "coopsim", "run", FIG04, "--duration", "0.2", "--no-plots",
         "--out", str(tmp_path / "v"), "--video", "--video-width", "32", "--video-height", "24"],
        capture_output=True, text=True, cwd=ROOT, env=env, timeout=240,
    )  # fmt: skip
    if video.returncode == 0:
        pytest.skip("EGL works here even without a glvnd vendor file; cannot simulate its absence")
    assert video.returncode == 2 and "Traceback" not in video.stderr, video.stderr
    assert "libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1 libopengl0" in video.stderr


def test_import_mjcf_leaves_mujoco_gl_as_it_found_it(monkeypatch):
    from coopsim.physics.robot import import_mjcf

    monkeypatch.delenv("MUJOCO_GL", raising=False)
    import_mjcf()
    assert "MUJOCO_GL" not in os.environ


# --- A4. SIGKILL in the middle of a row ---------------------------------------------------

KILL_MID_ROW = """
import os, signal, sys
from coopsim.sweep import table

real = table.ResultsTable.append

def append(self, row):
    if row["index"] == int(sys.argv[1]):  # half of this row's line reaches the disk
        import csv, io
        line = io.StringIO()
        csv.writer(line).writerow([table._cell(row.get(c)) for c in self.columns])
        self._file.write(line.getvalue()[: len(line.getvalue()) // 2])
        self._file.flush()
        os.fsync(self._file.fileno())
        os.kill(os.getpid(), signal.SIGKILL)
    real(self, row)

table.ResultsTable.append = append
from coopsim.cli import main
sys.exit(main(sys.argv[2:]))
"""


def _sweep_args(out: Path) -> list[str]:
    return [
        "sweep", FIG05, "--duration", "1", "--quiet", "--no-plots", "--workers", "1",
        "--param", "comms.delay=0:0.07:0.01", "--out", str(out),
    ]  # fmt: skip


def _rows(out: Path) -> list[dict]:
    from coopsim.sweep import ResultsTable

    rows = ResultsTable(out / "results.csv", ["comms.delay"]).read()
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


def test_sigkill_in_the_middle_of_a_row_resumes_with_no_row_lost_or_repeated(tmp_path):
    clean = tmp_path / "clean"
    assert main(_sweep_args(clean)) == 0
    killed = tmp_path / "killed"
    proc = subprocess.run(
        [sys.executable, "-c", KILL_MID_ROW, "5", *_sweep_args(killed)],
        capture_output=True, text=True, cwd=ROOT, timeout=120,
    )  # fmt: skip
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    text = (killed / "results.csv").read_text()
    assert not text.endswith("\n") and "\n5," in text  # the torn row is on disk
    assert [r["index"] for r in _rows(killed)] == [0, 1, 2, 3, 4]
    assert main([*_sweep_args(killed), "--resume"]) == 0
    assert _rows(killed) == _rows(clean)  # every row once, the same numbers


def test_sigkill_at_any_moment_of_a_parallel_sweep_resumes_exactly_once(tmp_path):
    out = tmp_path / "sw"
    args = ["sweep", FIG05, "--duration", "60", "--quiet", "--no-plots", "--workers", "2"]
    args += ["--batch", "1"]  # one row per run: the rows arrive one by one, not in chunks
    args += ["--param", "comms.delay=0:0.15:0.01", "--out", str(out)]
    proc = _coopsim(*args)
    csv = out / "results.csv"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        if csv.exists() and len(csv.read_text().splitlines()) >= 4:
            break
        time.sleep(0.005)
    proc.kill()  # the driver only: its workers must not outlive it (they hold its pipes)
    proc.communicate(timeout=60)
    kept = [r["index"] for r in _rows(out)]
    assert 3 <= len(kept) == len(set(kept)) < 16
    assert main([*args, "--resume"]) == 0
    assert [r["index"] for r in _rows(out)] == list(range(16))


# --- B6. YAML bombs, depth, size ----------------------------------------------------------


def _bomb(levels: int = 9, width: int = 9) -> str:
    lines = ["a0: &a0 [" + ", ".join(["x"] * width) + "]"]
    for i in range(1, levels):
        lines.append(f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * width) + "]")
    return "\n".join(lines) + "\n"


def test_alias_bomb_is_refused_without_using_memory(tmp_path, capsys):
    import tracemalloc

    path = tmp_path / "bomb.yaml"
    path.write_text(_bomb() + "name: bomb\nduration: 1\n")
    assert path.stat().st_size < 1024
    assert main(["check", str(path)]) == 2  # imports everything once
    capsys.readouterr()
    tracemalloc.start()
    try:
        rc = main(["check", str(path)])
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert rc == 2
    err = capsys.readouterr().err
    assert "aliases" in err and "alias bomb" in err and err.count("\n") == 1
    assert peak < 20e6  # bytes; 9^9 values would take gigabytes


def test_alias_bomb_in_a_set_value_and_recursive_aliases_are_refused(capsys):
    bomb = "{" + _bomb(6, 9).strip().replace("\n", ", ") + "}"
    assert_cli_error(capsys, ["check", FIG04], [f"description={bomb}"], "alias bomb")
    with pytest.raises(ConfigError, match="recursive"):
        yaml_load("a: &a [1, *a]", "f.yaml")
    assert yaml_load("a: &a [1, 2]\nb: *a") == {"a": [1, 2], "b": [1, 2]}  # modest aliases


def test_deep_nesting_is_refused(capsys, tmp_path):
    with pytest.raises(ConfigError, match="nested deeper than 64"):
        yaml_load("[" * 100 + "]" * 100, "f.yaml")
    path = tmp_path / "deep.yaml"
    path.write_text("name: deep\nduration: 1\nx: " + "[" * 100_000 + "]" * 100_000 + "\n")
    assert main(["check", str(path)]) == 2
    assert "nested too deeply" in capsys.readouterr().err


def test_file_size_is_capped_with_a_message_naming_both_sizes(tmp_path, capsys):
    path = tmp_path / "big.yaml"
    path.write_text(Path(FIG04).read_text() + "#" + "x" * MAX_FILE_BYTES + "\n")
    size = path.stat().st_size
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert f"is {size} bytes" in err and f"at most {MAX_FILE_BYTES} bytes" in err


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        (b"- 1\n- 2\n", "a scenario must be a mapping of keys"),
        (b"", "a scenario must be a mapping of keys"),
        (b"name: \xff\xfe\n", "not UTF-8"),
        (b"name: !!python/object:os.system ls\n", "not valid YAML"),
    ],
)
def test_files_that_are_not_scenarios_are_one_message(tmp_path, capsys, content, expected):
    path = tmp_path / "odd.yaml"
    path.write_bytes(content)
    assert main(["check", str(path), "--set", "duration=1"]) == 2
    err = capsys.readouterr().err
    assert expected in err and "Traceback" not in err


# --- B7. names are slugs; outputs stay where they were asked for --------------------------


@pytest.mark.parametrize(
    "name", ["../../../elsewhere", "a/b", ".hidden", "", "x" * 101, "tab\tname", "nul\x00"]
)
def test_scenario_names_are_slugs(capsys, tmp_path, monkeypatch, name):
    monkeypatch.chdir(tmp_path)
    data = read_yaml(FIG04) | {"name": name, "duration": 0.1}
    with pytest.raises(ConfigError, match=r"(?s)^name: .*name: must be a slug"):
        parse_scenario(data, "f.yaml")
    path = tmp_path / "s.yaml"
    path.write_text(json.dumps(data))  # JSON is YAML
    assert main(["run", str(path)]) == 2
    assert "name: must be a slug of letters, digits" in capsys.readouterr().err
    assert [p.name for p in tmp_path.iterdir()] == ["s.yaml"]  # nothing was written


def test_good_names_and_default_out_stays_under_renders():
    for name in ("fig04", "fig04.v2", "a-b_c.1", "-x", "A9"):
        assert scenario("paper/fig04_fixed_graph.yaml", name=name).name == name
        assert default_out(name, "kinematic").parent.parent.name == "renders"
    with pytest.raises(ConfigError, match="must be a slug"):
        default_out("../x", "sweep")


# --- B8. the reference guards --------------------------------------------------------------


def test_reference_expression_length_is_capped_at_1000_characters(capsys):
    from coopsim.model.reference import parse_expression

    at_cap = "0." + "1" * 998  # 1000 characters
    assert parse_expression(at_cap, "reference.v2d").text == at_cap
    with pytest.raises(ConfigError, match=r"reference\.v2d: expected an expression of 1\.\.1000"):
        parse_expression(at_cap + "1", "reference.v2d")
    f = str(SCENARIOS / "paper" / "fig10_virtual_tracking.yaml")
    long = "t*0." + "1" * 997  # 1001 characters; YAML reads it as a string
    assert_cli_error(capsys, ["check", f], [f"reference.v2d={long}"], "1..1000 characters")


# --- C1. undirected edge lists -------------------------------------------------------------


def _edges(g) -> dict:
    src, dst, w = g.edge_arrays()
    return {(int(a), int(b)): float(c) for a, b, c in zip(src, dst, w, strict=True)}


def test_undirected_edge_list_adds_the_reverse_edges_with_their_weights():
    from coopsim.build import agent_graph
    from coopsim.config import GraphSpec

    spec = GraphSpec(edges=[[1, 2], [2, 3]], weights=[2.0, 0.5], directed=False)
    assert _edges(agent_graph(spec, 3, "graph")) == {(0, 1): 2, (1, 2): 0.5, (1, 0): 2, (2, 1): 0.5}
    one_way = GraphSpec(edges=[[1, 2], [2, 3]], weights=[2.0, 0.5])  # directed unset: as given
    assert _edges(agent_graph(one_way, 3, "graph")) == {(0, 1): 2, (1, 2): 0.5}
    both = GraphSpec(edges=[[1, 2], [2, 1], [2, 3]], directed=False)  # listed both ways: merged
    assert _edges(agent_graph(both, 3, "graph")) == {(0, 1): 1, (1, 0): 1, (1, 2): 1, (2, 1): 1}
    clash = GraphSpec(edges=[[1, 2], [2, 3], [2, 1]], weights=[1.0, 1.0, 3.0], directed=False)
    with pytest.raises(ConfigError, match=r"graph\.edges\[2\]: is the reverse of edges\[0\]"):
        agent_graph(clash, 3, "graph")
    short = GraphSpec(edges=[[1, 2], [2, 3]], weights=[1.0], directed=False)
    with pytest.raises(ConfigError, match=r"graph\.weights: has 1 weights for 2 edges"):
        agent_graph(short, 3, "graph")


def test_undirected_edges_reach_the_run_and_the_paper_cycles_stay_directed(capsys):
    from coopsim.build import build

    path = "graph={family: edges, directed: false, edges: [[1,2],[2,3],[3,4],[4,5]]}"
    undirected = build(scenario("paper/fig04_fixed_graph.yaml", graph=path.split("=", 1)[1]))
    named = build(scenario("paper/fig04_fixed_graph.yaml"))  # family: path (undirected)
    assert _edges(undirected.graphs[0]) == _edges(named.graphs[0])
    fig08 = build(scenario("paper/fig08_switching.yaml"))
    assert len(_edges(fig08.graphs[0])) == 5  # a directed 5-cycle, as the paper's Fig. 8
    assert main(["check", FIG04, "--set", path]) == 0
    assert "Theorem 1" in capsys.readouterr().out


# --- C2. output.dir -------------------------------------------------------------------------


def test_output_dir_is_the_default_folder_and_out_wins(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    base = ["run", FIG04, "--duration", "0.1", "--no-plots", "--set", "output.dir=results/f4"]
    assert main(base) == 0
    assert (tmp_path / "results" / "f4" / "summary.json").is_file()
    assert main([*base, "--out", "elsewhere"]) == 0
    assert (tmp_path / "elsewhere" / "summary.json").is_file()
    sweep = ["sweep", FIG04, "--duration", "0.1", "--param", "comms.delay=0,0.01"]
    assert main([*sweep, "--no-plots", "--quiet", "--set", "output.dir=results/f4"]) == 0
    assert (tmp_path / "results" / "f4" / "sweep" / "results.csv").is_file()
    assert not (tmp_path / "renders").exists()
    assert_cli_error(capsys, ["run", FIG04], ["output.dir=' '"], "output.dir: must be a folder")


def test_output_dir_is_the_base_of_compare(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    sets = ["--set", "output.dir=res", "--set", "output.plots=false"]
    assert main(["compare", FIG04, "--duration", "0.1", *sets]) in (0, 3)
    assert (tmp_path / "res" / "compare" / "comparison.json").is_file()
    assert (tmp_path / "res" / "compare" / "dynamic" / "summary.json").is_file()
    assert default_out("x", "delay_margin", "res") == Path("res/delay_margin")


# --- C3, C5. --random numbers; did you mean ---------------------------------------------------


def test_random_bounds_in_exponent_notation_are_numbers(tmp_path, capsys):
    from coopsim.sweep import parse_random

    rk = parse_random("controller.gamma=uniform(1e-3,0.3)", {})
    assert (rk.dist.low, rk.dist.high) == (0.001, 0.3)
    args = ["sweep", FIG05, "--duration", "1", "--quiet", "--no-plots", "--samples", "2"]
    rc = main([*args, "--random", "controller.gamma=uniform(1e-3,0.3)", "--out", str(tmp_path)])
    assert rc == 0, capsys.readouterr().err


@pytest.mark.parametrize(
    ("sets", "expected"),
    [
        (["gamma=0.2"], "gamma: Extra inputs are not permitted (got 0.2); unknown key; "
         "did you mean controller.gamma?"),
        (["controller.gama=0.2"], "did you mean controller.gamma?"),
        (["comms.dealy=0.1"], "did you mean comms.delay?"),
        (["delay=0.1"], "did you mean comms.delay?"),
        (["physics.timestpe=0.001"], "did you mean physics.timestep?"),
        (["grpah={family: path}"], "did you mean graph?"),
    ],
)  # fmt: skip
def test_unknown_keys_say_what_was_meant(capsys, sets, expected):
    assert_cli_error(capsys, ["run", FIG04, "--duration", "0.1"], sets, expected)


def test_unknown_keys_in_files_say_what_was_meant(tmp_path, capsys):
    text = Path(FIG08).read_text().replace("    - edges: [[1, 3]", "    - edgs: [[1, 3]")
    text = text.replace("  gamma: 0.3", "  gama: 0.3")
    path = tmp_path / "typo.yaml"
    path.write_text(text)
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert "switching.graphs[1].edgs: Extra inputs" in err
    assert "did you mean switching.graphs[1].edges" in err
    assert "controller.gama: Extra inputs" in err and "did you mean controller.gamma?" in err


def test_sweep_random_declarations_are_checked_keys(capsys):
    args = ["sweep", FIG05, "--samples", "2", "--duration", "1"]
    sets = ["sweep.random={controller.gama: {dist: uniform, low: 0.1, high: 0.2}}"]
    assert_cli_error(capsys, args, sets, "did you mean controller.gamma?")


# --- C8, C9. the loss model: in the video, in the resolved scenario ---------------------------


def test_resolved_scenario_holds_only_the_chosen_loss_model():
    bern = scenario("paper/fig05_delay.yaml", comms__loss="{model: bernoulli, p: 0.1}")
    assert scenario_dict(bern)["comms"]["loss"] == {"model": "bernoulli", "p": 0.1}
    ge = scenario("lossy_network.yaml")
    loss = scenario_dict(ge)["comms"]["loss"]
    assert set(loss) == {"model", "p_good_to_bad", "p_bad_to_good", "loss_good", "loss_bad"}
    for scn in (bern, ge):
        assert parse_scenario(scenario_dict(scn)) == scn  # the summary reads back the same
    with pytest.raises(ConfigError, match="p_good_to_bad belongs to the gilbert_elliott model"):
        scenario("paper/fig05_delay.yaml", comms__loss="{p: 0.1, p_good_to_bad: 0.2}")
    with pytest.raises(ConfigError, match="p belongs to the bernoulli model"):
        scenario("lossy_network.yaml", comms__loss__p="0.3")


def test_status_line_names_the_loss_model(tmp_path):
    from coopsim.render.data import Sampler, load_run
    from coopsim.render.text import status_line
    from coopsim.runner import run_scenario

    cases = {
        "bernoulli": ("paper/fig05_delay.yaml", {"comms__loss": "{p: 0.05}"}, "| loss 5% |"),
        "none": ("paper/fig05_delay.yaml", {}, "| delay 0.1 s |"),
        "ge": ("lossy_network.yaml", {"comms__jitter": 0.02}, "| bursty loss 9.1% |"),
    }
    for key, (rel, sets, expected) in cases.items():
        out = tmp_path / key
        run_scenario(scenario(rel, duration=0.5, **sets), "kinematic", out, plots_on=False)
        run = load_run(out)
        line = status_line(run, Sampler(run, 0.033, 0.08).at(0.2))
        assert expected in line, line
    assert "| delay 0.1 s + jitter 0.02 s | bursty loss 9.1% |" in line  # the last case


# --- C10. --help and --version ---------------------------------------------------------------


def test_help_and_version(capsys):
    from coopsim import __version__

    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0 and capsys.readouterr().out.strip() == f"coopsim {__version__}"
    for args in (["--help"], ["run", "--help"], ["sweep", "--help"], ["compare", "--help"]):
        with pytest.raises(SystemExit) as info:
            main(args)
        assert info.value.code == 0
        assert capsys.readouterr().out.startswith("usage: coopsim")
    with pytest.raises(SystemExit) as info:
        main(["compare", "--help"])
    assert "compare.mp4" in capsys.readouterr().out


# --- C13. one palette; labels in the video ----------------------------------------------------


def test_plots_and_video_share_one_palette(tmp_path, monkeypatch):
    import matplotlib.colors as mcolors

    from coopsim.analysis import plots
    from coopsim.constants import robot_colors
    from coopsim.render.data import robot_colors as video_colors

    figures = []
    real = plots._pyplot

    def keep():
        plt = real()
        return SimpleNamespace(subplots=lambda *a, **k: figures.append(plt.subplots(*a, **k))
                               or figures[-1], close=lambda fig: None)  # fmt: skip

    monkeypatch.setattr(plots, "_pyplot", keep)
    poses = np.random.default_rng(0).normal(size=(20, 12, 3))
    plots.plot_paths(tmp_path / "p.png", poses, None, "t")
    _, ax = figures[-1]
    lines = [ln for ln in ax.get_lines() if str(ln.get_label()).startswith("robot")]
    got = np.array([mcolors.to_rgb(ln.get_color()) for ln in lines])
    np.testing.assert_allclose(got, video_colors(12))
    np.testing.assert_allclose(got, np.array(robot_colors(12)))
    plots.plot_chained(tmp_path / "c.png", np.arange(20.0), poses, "t")
    _, axes = figures[-1]
    got = np.array([mcolors.to_rgb(ln.get_color()) for ln in axes[0].get_lines()])
    np.testing.assert_allclose(got, video_colors(12))


LABEL_WORKER = """
import json, sys
import numpy as np
from coopsim.render import iter_frames
from coopsim.render.frames import camera_for, open_panels, times_of
from coopsim.render.options import options
from coopsim.render.camera import mjv_camera
from coopsim.render import scene as S

run_dir = sys.argv[1]
kw = dict(width=480, height=360, fps=2, camera="top", quality="preview")
with_labels = next(iter_frames(run_dir, overlays=("labels",), **kw))
without = next(iter_frames(run_dir, overlays=(), **kw))
np.save(sys.argv[2], np.stack([with_labels, without]))
opts = options(**kw)
panels = open_panels([run_dir], [None], opts, None)
panels[0].draw(0.0, mjv_camera(camera_for(panels, times_of(panels, opts), opts), 0))
cam = panels[0].scene.renderer.scene.camera[0]
print(json.dumps({"pos": list(map(float, cam.pos)), "forward": list(map(float, cam.forward)),
    "up": list(map(float, cam.up)), "near": float(cam.frustum_near),
    "top": float(cam.frustum_top), "bottom": float(cam.frustum_bottom),
    "colors": panels[0].scene.colors.tolist(), "label_z": S.LABEL_Z}))
panels[0].close()
"""


@pytest.mark.render
def test_video_labels_each_robot_in_its_colour_above_it(tmp_path):
    from coopsim.runner import run_scenario

    run_dir = tmp_path / "fig08"
    scn = scenario("paper/fig08_switching.yaml", duration=1, physics__scale=0.03)
    run_scenario(scn, "kinematic", run_dir, plots_on=False)
    done = subprocess.run(
        [sys.executable, "-c", LABEL_WORKER, str(run_dir), str(tmp_path / "f.npy")],
        capture_output=True, text=True, cwd=ROOT, env=_env(MUJOCO_GL="egl"), timeout=240,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    cam = json.loads(done.stdout.strip().splitlines()[-1])
    with_labels, without = np.load(tmp_path / "f.npy").astype(int)
    changed = np.abs(with_labels - without).max(axis=2) > 30
    # each robot's hull centre (3.2 cm behind the axle) through a pinhole camera of our own
    poses = np.array(scn.agents.initial_poses)
    xy = poses[:, :2] * 0.03 - 0.032 * np.column_stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])])
    pos, fwd, up = (np.array(cam[k]) for k in ("pos", "forward", "up"))
    near, top, bottom = cam["near"], cam["top"], cam["bottom"]
    half_w = 0.5 * (480 / 360) * (top - bottom)

    def pixel(p):
        v = p - pos
        col = (v @ np.cross(fwd, up) * near / (v @ fwd) + half_w) / (2 * half_w) * 480
        return col, (top - v @ up * near / (v @ fwd)) / (top - bottom) * 360

    radius = pixel(np.array([0.12, 0.0, 0.0]))[0] - pixel(np.zeros(3))[0]  # 12 cm, in px
    palette = np.array(cam["colors"]) * 255
    dist = np.abs(with_labels[:, :, None, :] - palette[None, None]).max(axis=3)  # (H, W, m)
    nearest, close = dist.argmin(axis=2), dist.min(axis=2) < 45
    for j in range(len(palette)):
        rows, cols = np.nonzero(changed & close & (nearest == j))
        assert len(rows) >= 5, j  # the digit, in the robot's own colour
        col, row = pixel(np.array([*xy[j], 0.0]))
        assert abs(cols.mean() - col) < radius, (j, cols.mean(), col)  # over the robot
        assert 0 < row - rows.mean() < 3 * radius, (j, rows.mean(), row)  # just above it


# --- C14. compare a diverged run -------------------------------------------------------------


def _fake_result(mode, status, t, s, err, summary_extra=None, sat=None):
    arrays = {"t": t, "s": s, "state": np.zeros((len(t), 2, 3)) + np.arange(2)[None, :, None]}
    metrics = {"formation_error": {"final": float(err[-1])}}
    summary = {"scenario": "x", "mode": mode, "status": status, "t_end": float(t[-1])}
    summary |= {"metrics": metrics, **(summary_extra or {})}
    if sat is not None:
        summary["saturation"] = sat
    return SimpleNamespace(summary=summary, arrays=arrays, series={"formation_error": err})


def test_comparison_of_a_diverged_run_names_cause_robot_time_and_compares_at_that_time(
    tmp_path, monkeypatch
):
    from coopsim.analysis import compare

    t = np.arange(101) * 0.1  # kinematic: 10 s
    kin = _fake_result("kinematic", "completed", t, t, 10.0 - t)
    td = np.arange(41) * 0.1  # dynamic: governed (s = t / 2), diverged at t = 4 s (s = 2)
    sat = {"torque_saturated": [[0.5, 0.25], [0, 0]], "speed_saturated": [[0, 0], [1, 1]]}
    extra = {"cause": "runaway robot: tipped over", "robot": 2}
    dyn = _fake_result("dynamic", "diverged", td, td / 2, 100 + td, extra, sat)
    cmp = compare.compare_results(kin, dyn)
    assert cmp["stopped"] == {
        "dynamic": {
            "status": "diverged", "time": 4.0, "s": 2.0,
            "cause": "runaway robot: tipped over", "robot": 2,
        }
    }  # fmt: skip
    assert cmp["compared_at"] == {"s": 2.0, "t": {"kinematic": 2.0, "dynamic": 4.0}}
    assert cmp["errors"]["formation_error"] == {"kinematic": 8.0, "dynamic": 104.0}
    assert cmp["final_errors"]["formation_error"] == {"kinematic": 0.0, "dynamic": 104.0}
    assert "fraction of control steps" in cmp["saturation"]["meaning"]["torque_saturated"]
    text = compare.table(cmp)
    assert "dynamic diverged at t = 4 s (robot 2): runaway robot: tipped over" in text
    assert "at s = 2 s (t = 2 s kinematic, 4 s dynamic), where the other run ended" in text
    assert "kinematic at its own end (t = 10 s): formation_error 0" in text
    assert "torque_saturated: fraction of control steps with the wheel torque at its" in text
    assert "0.375, 0.000" in text  # per robot, the mean of both wheels
    seen = {}
    monkeypatch.setattr(compare.plots, "plot_errors", lambda *a, **k: seen.update(k))
    compare.plot_comparison(tmp_path / "c.png", kin, dyn, "x")
    assert seen["events"] == [(2.0, "dynamic diverged at t = 4 s, robot 2")]
    assert seen["xlabel"] == "controller time s (s)"


@pytest.mark.physics
def test_compare_cli_prints_and_writes_the_divergence(tmp_path, capsys):
    f = str(SCENARIOS / "paper" / "fig10_virtual_tracking.yaml")
    noisy = [  # only the dynamic run measures with noise: its commands run away
        "physics.pose_noise=100", "output.divergence_bound=1000", "governor.enabled=false",
        "safety.enabled=false",
    ]  # fmt: skip
    sets = [a for s in noisy for a in ("--set", s)]
    rc = main(["compare", f, "--duration", "5", "--out", str(tmp_path), *sets])
    assert rc == 3
    out = capsys.readouterr().out
    cmp = json.loads((tmp_path / "comparison.json").read_text())
    stop = cmp["stopped"]["dynamic"]
    assert stop["status"] == "diverged" and "runaway" in stop["cause"] and stop["time"] < 5
    assert f"dynamic diverged at t = {stop['time']:.4g} s (robot {stop['robot']})" in out
    assert cmp["compared_at"]["s"] == pytest.approx(stop["s"]) and stop["s"] < 5
    assert "kinematic at its own end (t = 5 s)" in out
    assert (tmp_path / "comparison.png").is_file()


# --- C15. units on the sweep plots -------------------------------------------------------------


def test_sweep_plot_axes_have_units(tmp_path, monkeypatch):
    from coopsim.sweep import plots as sweep_plots

    figures = []
    real = sweep_plots._pyplot

    def keep():
        plt = real()
        return SimpleNamespace(subplots=lambda *a, **k: figures.append(plt.subplots(*a, **k))
                               or figures[-1], close=lambda fig: None)  # fmt: skip

    monkeypatch.setattr(sweep_plots, "_pyplot", keep)
    rows = [
        {"index": i, "comms.delay": str(d), "controller.gamma": str(g), "status": "completed",
         "formation_error_final": 0.1 + d + g}
        for i, (d, g) in enumerate([(0.1, 0.2), (0.2, 0.2), (0.1, 0.3), (0.2, 0.3)])
    ]  # fmt: skip
    sweep_plots.sweep_plots(tmp_path, rows, ["comms.delay", "controller.gamma"])
    labels = {(ax.get_xlabel(), ax.get_ylabel()) for _, ax in figures}
    assert ("comms.delay (s)", "formation_error at the end (scenario units)") in labels
    assert ("comms.delay (s)", "controller.gamma (1/s)") in labels


def test_sweep_metric_is_a_name_not_a_path(tmp_path, capsys):
    args = ["sweep", FIG05, "--duration", "1", "--param", "comms.delay=0.1", "--quiet"]
    assert_cli_error(capsys, [*args, "--metric", "../../x", "--out", str(tmp_path)], [],
                     "--metric: must be a metric name")  # fmt: skip
    rc = main([*args, "--metric", "nonesuch", "--out", str(tmp_path / "b")])
    assert rc == 2 and "its metrics: disagreement" in capsys.readouterr().err


def test_set_keys_must_be_dotted_keys():
    with pytest.raises(ConfigError, match="is not a dotted key"):
        apply_overrides({"name": "x"}, ["controller..gamma=1"])
    with pytest.raises(ConfigError, match="a scenario must be a mapping"):
        apply_overrides([1, 2], ["a=1"])


def test_overrides_copy_the_scenario_and_each_list_value():
    """apply_overrides parses each --set text once per process (a sweep sets the same
    values on every run) yet hands each call its own data: neither the scenario nor a list
    value set on one run is shared with the next, and bad values still fail each time."""
    import copy

    data = read_yaml(FIG05)
    before = copy.deepcopy(data)
    a = apply_overrides(data, ["agents.formation=[[0, 0], [1, 1]]", "comms.delay=0.2"])
    b = apply_overrides(data, ["agents.formation=[[0, 0], [1, 1]]", "comms.delay=0.2"])
    assert a == b and data == before
    a["agents"]["formation"][0][0] = 99.0
    a["controller"]["gamma"] = -1.0
    assert b["agents"]["formation"][0][0] == 0 and data == before
    assert b["controller"] == before["controller"] and b["comms"]["delay"] == 0.2
    for _ in range(2):
        with pytest.raises(ConfigError, match="not valid YAML"):
            apply_overrides(data, ["comms.delay=[0.1"])


def test_a_sigterm_swallowed_in_a_finaliser_is_sent_again():
    # a SIGTERM that lands in a finaliser or an import lock's callback raises Terminated
    # where Python ignores it ("Exception ignored in ..."); main()'s unraisable hook sends
    # the signal again, so that it stops the command (seen once in CI: delay-margin hung)
    from coopsim import cli

    class Finalised:
        def __del__(self):
            cli._on_sigterm(signal.SIGTERM, None)

    saved_hook, saved = sys.unraisablehook, signal.getsignal(signal.SIGTERM)
    sys.unraisablehook = cli._redeliver(saved_hook)
    try:
        with pytest.raises(cli.Terminated):
            Finalised()  # dropped at once: its __del__ raises, Python ignores it
            for _ in range(200):
                time.sleep(0.01)  # the signal sent again arrives
    finally:
        sys.unraisablehook = saved_hook
        signal.signal(signal.SIGTERM, saved)
        cli._stopped_by.clear()
