"""The layout's promises: pure math never loads MuJoCo, and imports run one way."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "coopsim"
PURE = ("model", "control", "sim", "analysis")  # numpy/scipy/sympy only


def _modules(folder: str) -> list[str]:
    return sorted(
        "coopsim." + ".".join(p.relative_to(SRC).with_suffix("").parts).removesuffix(".__init__")
        for p in (SRC / folder).rglob("*.py")
    )


@pytest.mark.parametrize("folder", PURE)
def test_pure_packages_do_not_import_mujoco(folder):
    code = (
        "import importlib, sys\n"
        f"for name in {_modules(folder)!r}:\n"
        "    importlib.import_module(name)\n"
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('mujoco', 'dm_control'))\n"
        "print(bad)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
        elif isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
    return {n for n in names if n.startswith("coopsim")}


def test_model_imports_nothing_above_it():
    """model/ is the bottom layer: it imports only coopsim.errors and itself."""
    for path in (SRC / "model").rglob("*.py"):
        for name in _imports(path):
            assert name == "coopsim.errors" or name.startswith("coopsim.model"), (path, name)


def test_the_loop_participants_live_in_their_folders():
    """controller -> control/, comms and the loop -> sim/, the MuJoCo plant -> physics/."""
    assert (SRC / "control" / "base.py").is_file()
    assert (SRC / "sim" / "comms.py").is_file()
    assert (SRC / "sim" / "loop.py").is_file()
    assert (SRC / "physics" / "plant.py").is_file()
    for path in (SRC / "sim").rglob("*.py"):
        for name in _imports(path):
            assert not name.startswith(("coopsim.physics", "coopsim.render", "coopsim.runner")), (
                path,
                name,
            )


ALIASES = {
    "coopsim.graphs": "coopsim.model.graphs",
    "coopsim.chained": "coopsim.model.chained",
    "coopsim.reference": "coopsim.model.reference",
    "coopsim.theory_math": "coopsim.model.theory_math",
    "coopsim.comms": "coopsim.sim.comms",
    "coopsim.metrics": "coopsim.analysis.metrics",
    "coopsim.plots": "coopsim.analysis.plots",
    "coopsim.compare": "coopsim.analysis.compare",
    "coopsim.physics.bridge": "coopsim.physics.from_scenario",
}


def test_moved_modules_leave_an_alias_that_nothing_inside_uses():
    import importlib

    for old, new in ALIASES.items():
        a, b = importlib.import_module(old), importlib.import_module(new)
        public = [n for n in dir(b) if not n.startswith("_") and n in getattr(b, "__all__", dir(b))]
        assert all(getattr(a, n) is getattr(b, n) for n in public), old
    for path in SRC.rglob("*.py"):
        assert not (_imports(path) & set(ALIASES)), path


def test_a_problem1_run_does_not_import_sympy_scipy_integrate_or_numba():
    """A stationary, kinematic run (fig05: Theorem 5, its theory report with tau*) builds,
    runs and summarizes without the symbolic parser and backstepping (sympy, ~0.25 s to
    import), the reference integrator (scipy.integrate) or the compiled safety filter
    (numba): each is imported where it is needed, and a tracking run does need them."""
    code = (
        "import sys\n"
        "from coopsim.config import load_scenario\n"
        "from coopsim.runner import run_scenario\n"
        f"scn = load_scenario({str(ROOT / 'scenarios/paper/fig05_delay.yaml')!r},"
        " ['duration=0.5'])\n"
        "run_scenario(scn)\n"
        "print(sorted(m for m in ('sympy', 'scipy.integrate', 'numba') if m in sys.modules))\n"
        f"run_scenario(load_scenario({str(ROOT / 'scenarios/paper/fig10_virtual_tracking.yaml')!r},"
        " ['duration=0.5']))\n"
        "print(sorted(m for m in ('sympy', 'scipy.integrate') if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split("\n")[:2] == ["[]", "['scipy.integrate', 'sympy']"], out.stdout
