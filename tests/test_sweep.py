"""Sweeps: spec parsing, exact YAML values, the same table on every backend, resume,
reproducible random draws, failed runs as rows, bad specs, Ray optional at import.

The scenarios are shortened (2-5 s simulated, 50 us a tick) so the file runs in seconds;
a local Ray instance (2 CPUs, no dashboard) takes a few seconds to start."""

from __future__ import annotations

import json
import math
import shlex
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

from coopsim.cli import main
from coopsim.config import DistributionSpec, apply_overrides
from coopsim.errors import ConfigError
from coopsim.sweep import (
    LocalBackend,
    RayBackend,
    load_sweep,
    parse_param,
    parse_random,
    run_sweep,
    yaml_text,
)
from coopsim.sweep.spec import draw, make_plan, sample_rng, set_string

from conftest import ROOT, SCENARIOS

FIG05 = str(SCENARIOS / "paper" / "fig05_delay.yaml")
POSES = (
    "sweep.random={agents.initial_poses: {dist: uniform, low: [-3, -3, -0.2], "
    "high: [3, 3, 0.2], relative: true}}"
)


def grid_sweep(duration=3.0, params=("comms.delay=0.1:0.2:0.1", "controller.beta=1.0,0")):
    return load_sweep(FIG05, [], duration, "kinematic", list(params), [], None, 0)


def without_wall(rows):
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


# --- spec --------------------------------------------------------------------------------


def test_range_is_built_from_integer_counts_in_decimal():
    ax = parse_param("comms.delay=0:0.5:0.01")
    assert len(ax.values) == 51
    assert ax.values[30] == 0.3 and ax.values[-1] == 0.5  # not 0.30000000000000004
    assert ax.values == tuple(k / 100 for k in range(51))
    assert parse_param("comms.delay=0:0.44:0.1").values[-1] == 0.4  # inclusive within dt/2
    assert parse_param("comms.delay=0:0.46:0.1").values[-1] == 0.5
    assert parse_param("seed=0:3:1").values == (0, 1, 2, 3)  # ints stay ints
    assert parse_param("comms.delay=0.2:0:-0.1").values == (0.2, 0.1, 0.0)


def test_lists_nest_and_short_keys_resolve():
    assert parse_param("graph.edges=[[1,2],[2,1]],[[1,2]]").values == ([[1, 2], [2, 1]], [[1, 2]])
    assert parse_param("gamma=0.1,1e-3").key == "controller.gamma"
    assert parse_param("gamma=0.1,1e-3").values == (0.1, 0.001)  # YAML 1.1 reads 1e-3 as text
    assert parse_param("graph={family: cycle},{family: path}").values[1] == {"family": "path"}


@pytest.mark.parametrize(
    "value",
    [
        0.1,
        0.1 + 0.2,
        1e-05,
        1e16,
        5e-324,
        -0.0,
        1 / 3,
        3,
        True,
        None,
        "abc",
        "0.1",
        "a: b",
        [[-10.0, 2.5e-07], [3, -4]],
        {"a": 1.5, "b": [1e-9]},
    ],
)
def test_set_values_round_trip_through_yaml_exactly(value):
    text = yaml_text(value)
    back = yaml.safe_load(text)
    assert back == value and type(back) is type(value)
    if isinstance(value, float):
        assert math.copysign(1, back) == math.copysign(1, value)
    assert apply_overrides({}, [set_string("x.y", value)])["x"]["y"] == value


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("comms.delay=0:0.5", "a range is start:stop:step with three numbers"),
        ("comms.delay=0:0.5:0", "range step is zero"),
        ("comms.delay=0:0.5:-0.1", "empty range"),
        ("comms.delay=a:0.5:0.1", "range start 'a' is not a number"),
        (
            "contorller.gamma=0.1,0.2",
            "unknown scenario key 'contorller.gamma'; did you mean controller.gamma",
        ),
        ("comms.delay.x=1", "comms.delay is a value, not a section"),
        ("comms.delay", "expected dotted.key=start:stop:step"),
        ("controller.gamma=0.1,,0.2", "empty item"),
        ("weight=1,2", "key 'weight' is ambiguous"),
    ],
)
def test_bad_param_names_the_param(text, expected):
    with pytest.raises(ConfigError) as info:
        parse_param(text)
    assert str(info.value).startswith(f"--param {text}: ")
    assert expected in str(info.value)


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--param", "comms.delay=0:0.5:0"], "--param comms.delay=0:0.5:0: range step is zero"),
        (["--random", "initial_poses", "--samples", "2"], "no distribution for 'initial_poses'"),
        (["--random", "controller.gamma=uniform(0.3)"], "uniform() takes two arguments"),
        (["--random", "controller.gamma=uniform(0.3,0.1)", "--samples", "2"], "low <= high"),
        (["--random", "controller.gamma=uniform(0.1,0.3)"], "random draws need --samples N"),
        (["--samples", "3"], "the scenario declares none under sweep.random"),
        ([], "nothing to sweep"),
        (["--param", "seed=1,2", "--param", "seed=3"], "seed is already swept by --param seed=1,2"),
        (["--param", "seed=1", "--backend", "local", "--address", "auto"], "only the ray backend"),
    ],
)
def test_bad_sweep_options_exit_2_with_a_clear_message(capsys, tmp_path, args, expected):
    assert main(["sweep", FIG05, "--out", str(tmp_path), *args]) == 2
    err = capsys.readouterr().err
    assert expected in err, err
    assert "Traceback" not in err


# --- one table on every backend --------------------------------------------------------


def test_grid_gives_the_same_table_on_local_1_2_workers_and_ray(tmp_path):
    sweep = grid_sweep()
    tables = {}
    for w in (1, 2):
        res = run_sweep(sweep, tmp_path / f"local{w}", LocalBackend(w), echo=None)
        tables[f"local{w}"] = without_wall(res.rows)
    try:
        import ray
    except ImportError:
        pytest.skip("ray is not importable (pip install coopsim[ray]); local backends agreed")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        res = run_sweep(sweep, tmp_path / "ray", RayBackend(2), echo=None)
    finally:
        ray.shutdown()
    tables["ray"] = without_wall(res.rows)
    rows = tables["local1"]
    assert [r["index"] for r in rows] == [0, 1, 2, 3]
    assert [(r["comms.delay"], r["controller.beta"]) for r in rows] == [
        ("0.1", "1.0"),
        ("0.1", "0"),
        ("0.2", "1.0"),
        ("0.2", "0"),
    ]
    assert tables["local2"] == rows and tables["ray"] == rows
    # beta = 0 is a bad combination: a row with its message, not the end of the sweep
    assert [r["status"] for r in rows] == ["completed", "error"] * 2
    assert "beta must be nonzero" in rows[1]["cause"]
    assert rows[0]["theorem"] == "Theorem 5" and rows[0]["tau_star"] == pytest.approx(0.3711, 1e-3)
    assert rows[2]["sets"] == ["duration=3.0", "comms.delay=0.2", "controller.beta=1.0"]


def test_integral_and_files(tmp_path):
    sweep = grid_sweep(params=("comms.delay=0.1",))
    res = run_sweep(sweep, tmp_path, LocalBackend(1), echo=None, keep_runs=True)
    (row,) = res.rows
    npz = np.load(tmp_path / "runs" / "0" / "trajectory.npz")
    e, t = npz["metric_formation_error"], npz["t"]
    assert row["formation_error_iae"] == pytest.approx(np.trapezoid(np.abs(e), t), rel=1e-12)
    assert row["formation_error_final"] == e[-1]
    pq = pytest.importorskip("pyarrow.parquet")
    tab = pq.read_table(tmp_path / "results.parquet").to_pylist()
    assert tab[0]["comms.delay"] == 0.1 and tab[0]["formation_error_final"] == e[-1]


def test_diverged_run_is_a_row(tmp_path):
    sweep = load_sweep(
        FIG05, ["checks.enforce=false"], 20.0, "kinematic", ["comms.delay=0.1,0.75"], [], None, 0
    )
    rows = run_sweep(sweep, tmp_path, LocalBackend(2), echo=None).rows
    assert [r["status"] for r in rows] == ["completed", "diverged"]
    assert "beyond" in rows[1]["cause"] and rows[1]["t_end"] < 20.0


# --- resume ------------------------------------------------------------------------------


def test_resume_after_interruption_runs_only_the_missing(tmp_path):
    sweep = grid_sweep(duration=2.0, params=("comms.delay=0:0.05:0.01",))
    seen = []

    def stop_after_three(row):
        seen.append(row["index"])
        if len(seen) == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_sweep(sweep, tmp_path, LocalBackend(1), echo=None, on_row=stop_after_three)
    csv = tmp_path / "results.csv"
    first = {r["index"]: r["wall_s"] for r in _read(csv)}
    assert sorted(first) == [0, 1, 2]
    with csv.open("a") as f:  # a row half written when the sweep was killed
        f.write("3,0.03,complet")
    with pytest.raises(ConfigError, match=r"already holds a sweep's results\.csv"):
        run_sweep(sweep, tmp_path, LocalBackend(1), echo=None)
    res = run_sweep(sweep, tmp_path, LocalBackend(2), echo=None, resume=True)
    assert sorted(res.ran) == [3, 4, 5] and res.skipped == 3
    assert [r["index"] for r in res.rows] == [0, 1, 2, 3, 4, 5]
    assert {r["index"]: r["wall_s"] for r in res.rows if r["index"] < 3} == first
    again = run_sweep(sweep, tmp_path, LocalBackend(1), echo=None, resume=True)
    assert again.ran == [] and len(again.rows) == 6


def test_resume_refuses_a_changed_sweep(tmp_path):
    run_sweep(grid_sweep(params=("comms.delay=0.1,0.2",)), tmp_path, LocalBackend(1), echo=None)
    changed = grid_sweep(params=("comms.delay=0.1,0.3",))
    with pytest.raises(ConfigError, match="the sweep definition changed"):
        run_sweep(changed, tmp_path, LocalBackend(1), echo=None, resume=True)
    (tmp_path / "sweep.json").unlink()  # without the definition file, the rows still tell
    with pytest.raises(ConfigError, match=r"run 1 in the table has \{'comms.delay': '0.2'\}"):
        run_sweep(changed, tmp_path, LocalBackend(1), echo=None, resume=True)


def test_ctrl_c_keeps_finished_rows_and_resume_completes(tmp_path):
    out = tmp_path / "sw"
    opts = "--duration 40 --quiet --param comms.delay=0:0.15:0.01 --workers 2 --no-plots --batch 1"
    cmd = [sys.executable, "-m", "coopsim", "sweep", FIG05, *opts.split(), "--out", str(out)]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    csv = out / "results.csv"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        if csv.exists() and len(csv.read_text().splitlines()) >= 3:
            break
        time.sleep(0.01)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err.decode()
    assert b"continue with --resume" in err
    before = {r["index"]: r["wall_s"] for r in _read(csv)}
    assert 2 <= len(before) < 16
    assert subprocess.run([*cmd, "--resume"], cwd=ROOT, capture_output=True).returncode == 0
    after = _read(csv)
    assert [r["index"] for r in after] == list(range(16))
    assert {r["index"]: r["wall_s"] for r in after if r["index"] in before} == before


def _read(csv):
    from coopsim.sweep import ResultsTable

    return ResultsTable(csv, ["comms.delay"]).read()


# --- random draws ------------------------------------------------------------------------


def test_random_sweep_is_reproducible_and_a_row_reruns_alone(tmp_path, capsys):
    opts = "--duration 3 --random initial_poses --random controller.gamma=uniform(0.2,0.3)"
    opts += " --samples 4 --seed 7 --workers 2 --no-plots"
    args = ["sweep", FIG05, "--set", POSES, *opts.split()]
    assert main([*args, "--out", str(tmp_path / "a")]) == 0
    printed = capsys.readouterr().out
    assert main([*args, "--out", str(tmp_path / "b")]) == 0
    keys = ["agents.initial_poses", "controller.gamma"]
    from coopsim.sweep import ResultsTable

    a = ResultsTable(tmp_path / "a" / "results.csv", keys).read()
    b = ResultsTable(tmp_path / "b" / "results.csv", keys).read()
    assert without_wall(a) == without_wall(b)
    assert len({r["controller.gamma"] for r in a}) == 4
    # sample 2 drawn alone from SeedSequence(7).spawn(4)[2] gives the table's values
    rng = np.random.default_rng(np.random.SeedSequence(7).spawn(4)[2])
    spec = DistributionSpec(dist="uniform", low=[-3, -3, -0.2], high=[3, 3, 0.2], relative=True)
    base = yaml.safe_load(open(FIG05))["agents"]["initial_poses"]
    poses = draw(parse_random("initial_poses", {"agents.initial_poses": spec}), base, rng)
    gamma = rng.uniform(0.2, 0.3)
    assert a[2]["agents.initial_poses"] == yaml_text(poses)
    assert a[2]["controller.gamma"] == yaml_text(gamma)
    # the printed command of row 2, run alone, gives the same numbers
    line = next(s for s in printed.splitlines() if s.startswith("[2] "))
    command = printed.splitlines()[printed.splitlines().index(line) + 1].strip()
    argv = shlex.split(command)
    assert argv[:3] == ["coopsim", "run", FIG05]
    assert main([*argv[1:], "--out", str(tmp_path / "alone"), "--no-plots"]) == 0
    summary = json.loads((tmp_path / "alone" / "summary.json").read_text())
    for name, m in summary["metrics"].items():
        assert a[2][f"{name}_final"] == m["final"]
        assert a[2][f"{name}_t_tol"] == m["time_to_tolerance"]
    assert a[2]["sets"] == [s for i, s in enumerate(argv) if i and argv[i - 1] == "--set"]


def test_seed_changes_the_draws_and_samples_share_them_across_the_grid():
    spec = {"controller.gamma": DistributionSpec(dist="uniform", low=0.2, high=0.3)}
    plan = make_plan(["comms.delay=0.1,0.2"], ["gamma"], 3, 7, spec)
    from coopsim.sweep import plan_runs

    runs = plan_runs(plan, {})
    g = [r.values["controller.gamma"] for r in runs]
    assert g[:3] == g[3:]  # common random numbers: sample s is the same at every grid point
    assert g[1] == sample_rng(7, 1).uniform(0.2, 0.3)
    other = plan_runs(make_plan([], ["gamma"], 3, 8, spec), {})
    assert [r.values["controller.gamma"] for r in other] != g[:3]


# --- optional dependencies ----------------------------------------------------------------


def test_import_does_not_import_ray_pyarrow_or_matplotlib():
    code = (
        "import sys, coopsim.sweep, coopsim.cli; coopsim.cli.parser(); "
        "bad = [m for m in ('ray', 'pyarrow', 'matplotlib') if m in sys.modules]; "
        "sys.exit(str(bad) if bad else 0)"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


def test_ray_backend_without_ray_says_how_to_install(monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray now raises ImportError
    opts = "--duration 1 --param seed=0 --backend ray"
    rc = main(["sweep", FIG05, *opts.split(), "--out", str(tmp_path)])
    assert rc == 2
    assert "pip install coopsim[ray]" in capsys.readouterr().err


def test_cli_writes_plots(tmp_path, capsys):
    opts = "--duration 2 --param comms.delay=0.1,0.2 --param gamma=0.2,0.3 --workers 2 --quiet"
    rc = main(["sweep", FIG05, *opts.split(), "--out", str(tmp_path)])
    assert rc == 0
    names = sorted(p.name for p in tmp_path.glob("*.png"))
    assert names == [
        "formation_error_heatmap_comms.delay_controller.gamma.png",
        "formation_error_vs_comms.delay.png",
        "formation_error_vs_controller.gamma.png",
    ]
    assert "4 runs in the table (4 run now, 0 resumed): 4 completed" in capsys.readouterr().out


def test_batched_sweep_rows_equal_one_run_per_loop(tmp_path):
    """The default sweep runs its chunk as vectorised batches; every row (numbers, status,
    errors: beta = 0 is a bad run) equals the row of the same run in a loop of its own."""
    sweep = grid_sweep(params=("comms.delay=0:0.3:0.05", "controller.beta=1.0,0"))
    one = run_sweep(sweep, tmp_path / "one", LocalBackend(1), echo=None, batch=1)
    many = run_sweep(sweep, tmp_path / "many", LocalBackend(2), echo=None)
    assert without_wall(one.rows) == without_wall(many.rows)
    assert {r["status"] for r in many.rows} == {"completed", "error"}
    with pytest.raises(ConfigError, match="--batch"):
        run_sweep(sweep, tmp_path / "bad", LocalBackend(1), echo=None, batch=0)
