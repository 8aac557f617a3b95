"""Property-based tests: mutated scenario files and --set values never give a traceback.

Every scenario file in scenarios/ is mutated at random (a value replaced by one of any
type, a key dropped, an unknown key added, a list cut or grown, a number pushed to an
extreme) and given to ``coopsim check`` and to a short kinematic ``coopsim run``,
in-process; random ``--set`` values go to every key of the schema. Whatever the input,
the command ends with exit 0 (fine), 2 (bad input: one message, which names the field
or the file) or 3 (the run diverged), and never raises.

CI runs the "ci" profile: a bounded, deterministic set of examples (about 15-60 s in
all on a 2-core machine). ``make fuzz`` runs the "long" profile (COOPSIM_FUZZ=long):
many more examples, new ones each time.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import re
import tempfile
from pathlib import Path

import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.database import DirectoryBasedExampleDatabase

from coopsim.cli import main
from coopsim.config import read_yaml, schema_keys, yaml_load

from conftest import SCENARIOS, scenario_files

settings.register_profile(
    "ci",
    max_examples=300,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
settings.register_profile(
    "long",
    max_examples=5000,
    deadline=None,
    database=DirectoryBasedExampleDatabase(".pytest_cache/hypothesis"),  # failures replay
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
PROFILE = os.environ.get("COOPSIM_FUZZ", "ci")
EXAMPLES = os.environ.get("COOPSIM_FUZZ_EXAMPLES")  # a run of another size
if EXAMPLES:
    settings.register_profile(PROFILE, settings.get_profile(PROFILE), max_examples=int(EXAMPLES))
PROFILE_EXAMPLES = settings.get_profile(PROFILE).max_examples
FILES = scenario_files()
BASES = {rel: read_yaml(SCENARIOS / rel) for rel in FILES}
ERROR_LINE = re.compile(r"^coopsim: error: [^\n]+?: ")  # "error: FIELD: ..." or "FILE: ..."

# values that mean something somewhere in a scenario, and values that mean trouble
SPECIAL = [
    0, 1, -1, 2, 3, 5, 0.5, 0.01, 1e-3, 1e-300, 1e300, -1e300, 2**63, -(2**63),
    "", " ", "../x", "a/b", ".hidden", "nul\x00", "all", "edges", "path", "cycle", "star",
    "complete", "bernoulli", "gilbert_elliott", "paper64", "periodic", "times", "fixed",
    "decaying", "unicycle", "chained", "stationary", "tracking", "zoh", "continuous",
    "sin(t)", "t**1e9", "exp(1e3*t)", "1/(t-1)", "log(t)", "sqrt(-t)", "9**9**9",
    "t" * 1001, "1e-3", "uniform(1e-3,0.3)", [], {}, [[1, 2]], [[0, 0, 0]], [1e308, 1e308],
]  # fmt: skip
ATOMS = st.one_of(
    st.sampled_from(SPECIAL),
    st.none(),
    st.booleans(),
    st.integers(min_value=-(10**6), max_value=10**6),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12),
)
VALUES = st.recursive(
    ATOMS,
    lambda inner: (
        st.lists(inner, max_size=6)
        | st.dictionaries(st.text(min_size=1, max_size=10), inner, max_size=3)
    ),
    max_leaves=12,
)
FACTORS = [0.0, -1.0, 1e-12, 1e-3, 0.5, 1.5, 2.0, 10.0, 1e6, 1e12, math.inf, math.nan]


def _paths(node, prefix=()):
    """Every path into a nested dict/list: dict keys and list indices."""
    yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, (*prefix, i))


def _get(node, path):
    for p in path:
        node = node[p]
    return node


def _similar(old):
    """A strategy for a value of the same kind as ``old`` (a plausible mistake)."""
    if isinstance(old, bool):
        return st.booleans()
    if isinstance(old, int):
        return st.integers(-(10**4), 10**4) | st.sampled_from([0, -1, 2**63, 10**9])
    if isinstance(old, float):
        return st.floats(allow_nan=True, allow_infinity=True) | st.floats(-100, 100)
    if isinstance(old, str):
        return st.sampled_from([v for v in SPECIAL if isinstance(v, str)]) | st.text(max_size=8)
    if isinstance(old, list):
        item = _similar(old[0]) if old else VALUES
        return st.lists(item, min_size=max(0, len(old) - 1), max_size=len(old) + 1)
    return VALUES


@st.composite
def mutated(draw):
    """(file, data): a scenario file's data after one to three random mutations."""
    rel = draw(st.sampled_from(FILES))
    data = yaml.safe_load(yaml.safe_dump(BASES[rel]))  # a deep copy
    kinds = ["similar"] * 4 + ["number"] * 3 + ["replace"] * 2 + ["list", "delete", "add"]
    for _ in range(draw(st.integers(1, 3))):
        paths = list(_paths(data))[1:]
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent, key = _get(data, path[:-1]), path[-1]
        old = parent[key]
        kind = draw(st.sampled_from(kinds))
        if kind == "delete":
            del parent[key]
        elif kind == "add" and isinstance(old, dict):
            keys = list(old) or ["x"]
            base = draw(st.sampled_from(keys + list(schema_keys())))
            typo = draw(st.sampled_from([base, base[:-1], base + "s", base.upper(), "x" + base]))
            old[typo.rsplit(".", 1)[-1]] = draw(VALUES)
        elif kind == "number" and isinstance(old, int | float) and not isinstance(old, bool):
            parent[key] = old * draw(st.sampled_from(FACTORS))
        elif kind == "list" and isinstance(old, list):
            parent[key] = old[: draw(st.integers(0, len(old)))] + old[: draw(st.integers(0, 2))]
        elif kind == "similar":
            parent[key] = draw(_similar(old))
        else:
            parent[key] = draw(VALUES)
    return rel, data


def _quiet(args: list[str]) -> tuple[int, str, str]:
    """main(args), captured: (exit code, stdout, stderr)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(args)
    return code, out.getvalue(), err.getvalue()


def _assert_clean(code: int, out: str, err: str, allowed: tuple[int, ...]) -> None:
    assert code in allowed, (code, err)
    assert "Traceback" not in err, err
    if code == 2 and not err and "[FAIL]" in out:
        return  # check: a theorem's assumption fails; the report on stdout says which
    if code == 2:
        assert err.count("coopsim: error:") == 1, (out, err)  # one message ...
        assert ERROR_LINE.match(err), err  # ... that names the field (or the file)


def _number(x) -> float | None:
    ok = isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
    return float(x) if ok else None


def _short_duration(data: dict) -> str:
    """A duration of a few control steps (of any control_step the data may hold): runs
    and check's feasibility simulation stay short whatever the mutation."""
    dt = _number(data.get("control_step", 0.01))
    return repr(5 * dt) if dt is not None and 0 < dt <= 0.05 else "0.05"


def _bounded(data: dict) -> dict:
    """``data`` with physics.time_scale at most 10: the simulated time is time_scale times
    the duration (time_scale = 1e6 would make a five-tick run five million ticks long)."""
    physics = data.get("physics")
    if isinstance(physics, dict) and (_number(physics.get("time_scale")) or 0) > 10:
        physics["time_scale"] = 10.0
    return data


@pytest.mark.slow
@settings(settings.get_profile(PROFILE))
@given(mutated())
def test_mutated_scenarios_never_crash_check_or_a_short_run(case):
    rel, data = case
    data = _bounded(data)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / Path(rel).name
        path.write_text(yaml.safe_dump(data, allow_unicode=True))
        short = ["--duration", _short_duration(data)]  # check may simulate too
        _assert_clean(*_quiet(["check", str(path), *short]), allowed=(0, 2, 3))
        run = ["run", str(path), "--no-plots", "--out", str(Path(tmp) / "out"), *short]
        _assert_clean(*_quiet(run), allowed=(0, 2, 3))


SET_KEYS = sorted(  # time_scale stretches the simulated time: _bounded keeps it small
    k for k, kind in schema_keys().items() if kind != "section" and k != "physics.time_scale"
)
SET_TEXT = st.one_of(
    st.sampled_from([repr(v) if isinstance(v, float) else str(v) for v in SPECIAL]),
    st.text(max_size=20),
    VALUES.map(lambda v: yaml.safe_dump(v, default_flow_style=True).strip()),
)


@pytest.mark.slow
@settings(settings.get_profile(PROFILE), max_examples=3 * PROFILE_EXAMPLES)
@given(
    st.sampled_from(FILES),
    st.lists(
        st.tuples(st.sampled_from([*SET_KEYS, "gamma", "delay", "x.y", "graph.edges"]), SET_TEXT),
        min_size=1,
        max_size=3,
    ),
)
def test_set_values_never_crash_check(rel, sets):
    data = dict(BASES[rel])
    for key, text in sets:
        if key == "control_step":
            with contextlib.suppress(Exception):
                data["control_step"] = yaml_load(text)
    args = ["check", str(SCENARIOS / rel), "--duration", _short_duration(data)]
    for key, text in sets:
        args += ["--set", f"{key}={text}"]
    _assert_clean(*_quiet(args), allowed=(0, 2, 3))
