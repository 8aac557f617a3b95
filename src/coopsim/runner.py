"""Run a scenario end to end: build, check the theory, simulate, write the outputs
(:mod:`coopsim.results`)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from coopsim.build import Built, build, clock_of, controller_of, network_of
from coopsim.config import Scenario
from coopsim.constants import MODES
from coopsim.errors import ConfigError
from coopsim.results import metric_series, summarize, write_outputs
from coopsim.sim.loop import Outcome, simulate
from coopsim.sim.plants import (
    ChainedAgents,
    Plant,
    UnicycleAgents,
    kinematic_chained,
    kinematic_unicycle,
)
from coopsim.theory import enforce, report


@dataclass(frozen=True)
class Result:
    built: Built
    outcome: Outcome
    theory: dict
    summary: dict
    arrays: dict
    series: dict  # metric name -> (K+1,) array on arrays["t"]
    wall_time: float


def make_plant(built: Built, mode: str, rng: np.random.Generator):
    """(plant, agent model) for ``mode`` (one of MODES); ``rng`` feeds the plant's noise."""
    if mode not in MODES:
        raise ConfigError("--mode", f"must be one of {', '.join(MODES)}", value=mode)
    if built.scenario.agents.model == "chained":
        if mode == "dynamic":
            raise ConfigError(
                "agents.model",
                "dynamic mode needs wheeled robots (unicycle agents)",
                value="chained",
                hint="run chained-form scenarios with --mode kinematic",
            )
        return kinematic_chained(built.initial, built.dt), ChainedAgents()
    agents = UnicycleAgents(built.offsets)
    if mode == "kinematic":
        return kinematic_unicycle(built.initial, built.dt), agents
    from coopsim.physics.from_scenario import dynamic_plant

    plant: Plant = dynamic_plant(built, rng)
    return plant, agents


def simulate_built(built: Built, mode: str = "kinematic") -> tuple[Outcome, float]:
    """Simulate a built scenario; the RNG streams are children of the scenario seed.
    Returns the outcome (with the plant's description) and the loop's wall time in s."""
    seeds = np.random.SeedSequence(built.scenario.seed).spawn(2)
    comms_rng, plant_rng = (np.random.default_rng(s) for s in seeds)
    plant, agents = make_plant(built, mode, plant_rng)
    network = network_of(built, comms_rng)
    t0 = time.perf_counter()
    out = simulate(
        plant,
        agents,
        controller_of(built),
        network,
        steps=built.steps,
        dt=built.dt,
        bound=built.scenario.output.divergence_bound,
        clock=clock_of(built, mode),
    )
    wall = time.perf_counter() - t0
    out.plant = plant.describe()
    return out, wall


def run_scenario(
    scn: Scenario,
    mode: str = "kinematic",
    out_dir: Path | None = None,
    *,
    plots_on: bool | None = None,
    echo=None,
) -> Result:
    """Build, check (raising AssumptionError unless checks are off), simulate, write.

    ``echo`` (print, say) gets the run's banner before the loop starts."""
    built = build(scn)
    theory = report(built)
    enforce(theory, scn.checks.enforce)
    if echo is not None:
        echo(banner(built, theory, mode))
    outcome, wall = simulate_built(built, mode)
    arrays = outcome.record.arrays()
    c = theory.get("c_predicted")
    named = metric_series(built, arrays, None if c is None else np.array(c))
    summary = summarize(
        built, outcome, theory=theory, mode=mode, wall=wall, arrays=arrays, named=named
    )
    if out_dir is not None:
        plots = scn.output.plots if plots_on is None else plots_on
        write_outputs(
            Path(out_dir), built, summary=summary, arrays=arrays, named=named, with_plots=plots
        )
    return Result(built, outcome, theory, summary, arrays, named, wall)


def banner(built: Built, theory: dict, mode: str) -> str:
    """One line saying what is about to run: scenario, mode, theorem, horizon, tau*."""
    scn = built.scenario
    text = (
        f"running {scn.name} ({mode}): {theory.get('theorem') or 'no theorem'}, "
        f"{scn.duration:g} s in {built.steps} ticks of {built.dt:g} s"
    )
    if "tau_star" in theory:
        text += f", tau* = {theory['tau_star']:.4g} s"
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
