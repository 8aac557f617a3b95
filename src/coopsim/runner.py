"""Run a scenario end to end (build, check the theory, simulate, write the outputs) and
the kinematic/dynamic pair of ``coopsim compare``; both through
:class:`coopsim.simulation.Simulation`."""

from __future__ import annotations

from pathlib import Path

from coopsim.build import Built
from coopsim.config import Scenario
from coopsim.sim.loop import Outcome
from coopsim.simulation import Result, Simulation

__all__ = ["Result", "banner", "run_compare", "run_scenario", "simulate_built"]


def simulate_built(built: Built, mode: str = "kinematic") -> tuple[Outcome, float]:
    """Simulate a built scenario (no assumption checks); the RNG streams are children of
    the scenario seed. Returns the outcome (with the plant's description) and the loop's
    wall time in s."""
    sim = Simulation(built.scenario, mode=mode, check=False, built=built)
    res = sim.run()
    return res.outcome, res.wall_time


def run_scenario(
    scn: Scenario,
    mode: str = "kinematic",
    out_dir: Path | None = None,
    *,
    plots_on: bool | None = None,
    echo=None,
    controller=None,
) -> Result:
    """Build, check (raising AssumptionError unless checks are off), simulate, write.

    ``echo`` (print, say) gets the run's banner before the loop starts; ``controller``
    replaces the scenario's law (no theorem is claimed for it)."""
    sim = Simulation(scn, mode=mode, controller=controller)
    if echo is not None:
        echo(banner(sim.built, sim.theory, mode))
    res = sim.run()
    if out_dir is not None:
        sim.save(out_dir, plots=plots_on)
    return res


def banner(built: Built, theory: dict, mode: str) -> str:
    """One line saying what is about to run: scenario, mode, theorem, horizon, tau*."""
    scn = built.scenario
    text = (
        f"running {scn.name} ({mode}): {theory.get('theorem') or 'no theorem'}, "
        f"{scn.duration:g} s in {built.steps} ticks of {built.dt:g} s"
    )
    if "tau_star" in theory:
        text += f", tau* = {theory['tau_star']:.4g} s"
    elif theory.get("tau_star_not_applicable"):
        text += f", tau* not applicable ({theory['tau_star_not_applicable']})"
    horizon = theory.get("sigma_horizon_s")
    if horizon is not None and scn.duration > horizon:
        text += (
            f"; warning: the duration exceeds the sigma-process' numerical horizon "
            f"~{horizon:.0f} s (float64 rounding amplified by e^((k-2) gamma t))"
        )
    return text


def run_compare(scn: Scenario, out: Path) -> dict:
    """Run ``scn`` kinematically into ``out/kinematic`` and on MuJoCo into ``out/dynamic``,
    then write ``comparison.json`` and ``comparison.png``; returns the comparison."""
    from coopsim.analysis.compare import compare_results, plot_comparison
    from coopsim.results import write_json

    kin = run_scenario(scn, "kinematic", out / "kinematic")
    if kin.summary["status"] == "interrupted":
        raise KeyboardInterrupt  # its outputs are written; do not start the dynamic run
    dyn = run_scenario(scn, "dynamic", out / "dynamic")
    cmp = compare_results(kin, dyn)
    write_json(out / "comparison.json", cmp)
    plot_comparison(out / "comparison.png", kin, dyn, f"{scn.name}: kinematic vs dynamic")
    return cmp
