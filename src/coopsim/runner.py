"""Run a scenario end to end (build, check the theory, simulate, write the outputs) and
the kinematic/dynamic pair of ``coopsim compare``; both through
:class:`coopsim.simulation.Simulation`."""

from __future__ import annotations

import gc
import time
from contextlib import contextmanager
from pathlib import Path

from coopsim.build import Built, build
from coopsim.config import Scenario
from coopsim.errors import CoopsimError
from coopsim.results import batch_metrics, summarize
from coopsim.sim.loop import Outcome
from coopsim.simulation import Result, Simulation
from coopsim.theory import enforce, report

__all__ = ["Result", "banner", "run_batch", "run_compare", "run_scenario", "simulate_built"]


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


def run_batch(
    scenarios: list[Scenario],
    mode: str = "kinematic",
    *,
    batch: int | None = None,
    check: bool = True,
) -> list[Result | CoopsimError]:
    """Run many variants of a scenario as batches (coopsim.batch: the runs that can share
    one loop do, ``batch`` runs at most per loop); one Result per scenario, in order, or
    the error that stopped it (bad input, a failed assumption). Nothing is written. Each
    result is what ``run_scenario`` would give for that scenario alone (its arrays equal
    to it, bit for bit, or within 1e-12 where a reduction order differs). A Ctrl-C ends
    the batch in progress (its runs read as interrupted) and starts no other."""
    with _no_cyclic_gc():
        return _run_batch(scenarios, mode, batch, check)


@contextmanager
def _no_cyclic_gc():
    """Python's cyclic collector off within the block (restored after): a batch makes
    many small objects that all live on (summaries, reports, results), which set off
    full collections that free nothing (a 1024-run batch: one of 45-125 ms)."""
    was = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


def _run_batch(scenarios, mode, batch, check) -> list[Result | CoopsimError]:
    from coopsim.batch import grouped_parts, groups

    out: list[Result | CoopsimError | None] = [None] * len(scenarios)
    builts: dict[int, tuple[Built, dict]] = {}
    for i, scn in enumerate(scenarios):
        try:
            built = build(scn)
            theory = report(built)
            if check:
                enforce(theory, scn.checks.enforce)
            builts[i] = (built, theory)
        except CoopsimError as exc:
            out[i] = exc
    for i in [i for i, (b, _) in builts.items() if b.scenario.controller.custom is not None]:
        built, _ = builts.pop(i)  # a user's controller runs one run per loop
        try:
            out[i] = Simulation(built.scenario, mode=mode, check=check, built=built).run()
        except CoopsimError as exc:
            out[i] = exc
    order = sorted(builts)
    for group in groups([builts[i][0] for i in order], mode, size=batch):
        members = [order[g] for g in group]
        try:
            parts = grouped_parts([builts[i][0] for i in members], mode)
        except CoopsimError as exc:
            for i in members:
                out[i] = exc
            continue
        t0 = time.perf_counter()
        outcomes = parts.loop().run()
        wall = (time.perf_counter() - t0) / len(members)
        series, metric_summaries = batch_metrics(
            [builts[i][0] for i in members],
            outcomes[0].record,
            [builts[i][1].get("c_predicted") for i in members],
        )
        for b, (i, oc) in enumerate(zip(members, outcomes, strict=True)):
            built, theory = builts[i]
            arrays = oc.arrays()
            named = series[b]
            oc.plant = parts.plant.describe(b)
            summary = summarize(
                built,
                oc,
                theory=theory,
                mode=mode,
                wall=wall,
                arrays=arrays,
                named=named,
                metrics_summary=metric_summaries[b],
            )
            out[i] = Result(built, oc, theory, summary, arrays, named, wall)
        if any(oc.status == "interrupted" for oc in outcomes):
            break
    return out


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
