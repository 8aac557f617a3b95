"""The delay margin: the empirical stability boundary in the communication delay,
beside the theoretical bound tau* (eq. 31 for Problem 1, pi/(2 lambda_max) for Problem 2)
where its theorem applies, and beside the predicted margins of any fixed digraph
(``theory["delay_margin"]``, :mod:`coopsim.model.margins`): the continuous-time one and
the sampled-data one of the loop the simulator runs, which the boundary should match to
the step.

A delay is a whole number of control steps (comms.delay is validated so), so the search
is over integers: between a stable delay ``lo`` and an unstable ``hi`` it narrows the
bracket until the two are one step apart. Each round runs up to ``workers`` delays
spread inside the bracket at once (bisection with one worker); the first round also
runs ``scan`` evenly spaced delays, which the plot shows, and the two whole-step delays
either side of the predicted margin (the sampled-data one, else the continuous one:
``theory["delay_margin"]``). Where the prediction holds, that first round brackets the
boundary to one step and the search ends there; where it does not, the two are two more
probes and the rounds narrow the bracket as before. The prediction only places probes:
the boundary is read off the runs either way (under the one crossing assumed below; with
several, extra probes can change which crossing is found). Runs are made with
``checks.enforce=false`` so delays beyond tau* are allowed. The search assumes one
crossing (stable below, unstable above); ``probes`` lists every delay run.

Stable, over the run's horizon T, with e(t) the error metric (``disagreement`` of eq. 4
for Problem 1, ``tracking_error`` of eq. 5 for Problem 2), E_end = max e over the last
tenth of the run and E_mid = max e over the tenth that ends at T/2:

    stable  <=>  the run completed  and  E_end <= max(E_mid, tol)

- completed: a diverged run (state beyond output.divergence_bound or non-finite) is
  unstable.
- E_end <= E_mid: the envelope did not grow over the second half. Past the boundary a
  characteristic root of the delayed loop is in the right half plane and its
  oscillation (omega ~ lambda_max, a period of ~2 s) grows exponentially: once it
  dominates, the envelope grows. A maximum over a window of several periods is
  not fooled by the oscillation's phase, as a point value at T/2 would be. The window
  must also cover any period the reference imposes (Problem 2 with a periodic w1): with
  windows shorter than it, the modulation can make a stable delay read as growing.
- or E_end <= tol: converged. A converged run sits at a floor (the O(dt) offset of the
  sampled loop, or float64 rounding amplified by the sigma-process, e^{(k-2) gamma t}),
  which may creep up without being a delay instability (theorem6_virtual_delay at
  80 s: E_end 5e-4 > E_mid 9e-5).
A convergence test alone (E_end <= tol) would not do: the Omega mode of the paper's
Fig. 5 parameters has a 40 s time constant whatever the delay, so fig05_delay ends at
e ~ 1.5 at every stable delay. Both tests see only [0, T]: a root barely in the right
half plane grows too slowly to show, so the boundary found is an estimate from above of
the horizon-T boundary, and sharpens as T grows.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from coopsim.errors import ConfigError
from coopsim.sim.comms import steps_of
from coopsim.sweep.spec import yaml_text
from coopsim.sweep.task import Job, scenario_of

WINDOW = 0.1  # fraction of the run in each envelope window


@dataclass(frozen=True)
class Criterion:
    metric: str | None = None  # None: disagreement (Problem 1) / tracking_error (Problem 2)
    tol: float | None = None  # None: the scenario's output.tolerance
    window: float = WINDOW


def default_metric(problem: str) -> str:
    return "tracking_error" if problem == "tracking" else "disagreement"


def envelopes(t: np.ndarray, e: np.ndarray, duration: float, window: float = WINDOW):
    """(E_end, E_mid): max of e over [T - wT, T] and over [T/2 - wT, T/2]."""
    w = window * duration
    end = e[t >= duration - w - 1e-12]
    mid = e[(t >= duration / 2 - w - 1e-12) & (t <= duration / 2 + 1e-12)]
    e_end = float(np.max(end)) if end.size else math.nan
    e_mid = float(np.max(mid)) if mid.size else math.nan
    return e_end, e_mid


def judge(status: str, e_end: float, e_mid: float, tol: float) -> tuple[bool, str]:
    """The stability verdict (see the module docstring) and the reason for it."""
    if status != "completed":
        return False, status
    if not math.isfinite(e_end):
        return False, "non-finite error"
    if e_end <= tol:
        return True, "converged (E_end <= tol)"
    if e_end <= e_mid:
        return True, "decaying (E_end <= E_mid)"
    return False, "growing (E_end > E_mid, E_end > tol)"


def probe_tasks(job: Job, items: tuple[tuple[int, tuple[str, ...]], ...], crit: Criterion):
    """Run delays ((steps, sets), ...) as one batch (coopsim.runner.run_batch) and judge
    each; one row per delay, never raises (a failed run is a row with stable None)."""
    from coopsim.runner import run_batch

    t0 = time.perf_counter()
    rows = [{"steps": steps, "sets": list(sets)} for steps, sets in items]
    scns, where = [], []
    for row, (_, sets) in zip(rows, items, strict=True):
        try:
            scns.append(scenario_of(job, sets))
            where.append(row)
        except Exception as exc:  # reported by the search, which stops on it
            row.update(status="error", stable=None, reason=f"{type(exc).__name__}: {exc}")
    try:
        results = run_batch(scns, job.mode)
    except Exception as exc:
        results = [exc] * len(scns)
    for row, scn, res in zip(where, scns, results, strict=True):
        try:
            if isinstance(res, Exception):
                raise res
            row.update(_judged(scn, res, crit))
        except Exception as exc:
            row.update(status="error", stable=None, reason=f"{type(exc).__name__}: {exc}")
    wall = (time.perf_counter() - t0) / max(len(items), 1)
    for row in rows:
        row["wall_s"] = wall
    return rows


def probe_task(job: Job, steps: int, sets: tuple[str, ...], crit: Criterion) -> dict:
    """Run one delay and judge it; never raises."""
    return probe_tasks(job, ((steps, tuple(sets)),), crit)[0]


def _judged(scn, res, crit: Criterion) -> dict:
    """The probe's verdict and numbers from a finished run."""
    metric = crit.metric or default_metric(scn.problem)
    if metric not in res.series:
        raise ConfigError(
            "--metric", f"this run has no metric {metric!r}", hint=f"one of {list(res.series)}"
        )
    tol = crit.tol if crit.tol is not None else scn.output.tolerance
    status = res.summary["status"]
    e_end, e_mid = envelopes(res.arrays["t"], res.series[metric], scn.duration, crit.window)
    if status != "completed":
        e_end = math.nan
    stable, reason = judge(status, e_end, e_mid, tol)
    th = res.summary["theory"]
    return dict(
        delay=scn.comms.delay,
        status=status,
        stable=stable,
        reason=reason,
        metric=metric,
        final=res.summary["metrics"][metric]["final"],
        e_end=e_end,
        e_mid=e_mid,
        tol=tol,
        t_end=res.summary["t_end"],
        theorem=th.get("theorem"),
        tau_star=th.get("tau_star"),
        lambda_max=th.get("lambda_max"),
        cause=res.summary.get("cause", ""),
    )


def _theory(job: Job, dt: float) -> dict:
    """The theory report at a one-step delay: which delay theorem, tau*, lambda_max."""
    from coopsim.build import build
    from coopsim.theory import report

    return report(build(scenario_of(job, [f"comms.delay={yaml_text(dt)}"])))


def _delay_text(steps: int, dt: float) -> str:
    return yaml_text(float(f"{steps * dt:.12g}"))


def find_margin(
    job: Job,
    backend,
    *,
    lo: float = 0.0,
    hi: float | None = None,
    scan: int = 0,
    crit: Criterion = Criterion(),
    echo=print,
    per_round: int | None = None,
    predicted: bool = True,
) -> dict:
    """Search the delay margin of ``job``'s scenario in ``job.mode`` (module docstring).
    ``job.base_sets`` must turn the checks off; ``backend`` must be entered.
    ``per_round``: delays run per narrowing round (default: 16 per worker in kinematic
    mode, where a batch of them costs little more than one run; one per worker in
    dynamic mode), spread evenly inside the bracket, and given to the workers in batches
    of per_round / workers (a round that fits one runs in this process).
    ``predicted``: run the delays either side of the predicted margin in the first round
    (module docstring); False searches from ``lo``, ``hi`` and the scan alone.

    Returns the result (``last_stable``, ``first_unstable``, ``boundary`` in seconds,
    ``tau_star`` and their ratio, every probe). Where ``lo`` is not stable or ``hi``
    not unstable, ``error`` says so and the boundary is None (the probes are kept).
    The default ``hi`` is 2 tau*, else twice the predicted continuous margin; a scenario
    with neither (switching, proximity: beyond the paper) needs ``hi``. Where tau* does not
    apply, ``tau_star`` is None and ``tau_star_not_applicable`` says why; ``predicted_*``
    and ``boundary_over_*`` put the boundary beside the predicted margins.
    Raises ConfigError for bad bounds and for a run that fails outright."""
    scn = scenario_of(job, [])
    dt = scn.control_step
    th = _theory(job, dt)
    tau_star = th.get("tau_star")
    dm = th.get("delay_margin") or {}
    cont, samp = dm.get("continuous_s"), dm.get("sampled_s")
    lo_k = steps_of(lo, dt, "--lo")
    if echo:
        echo(_prediction_text(th))
    if hi is None:
        start = tau_star or cont
        if not start:
            why = th.get("tau_star_not_applicable") or th.get("delay_margin_not_applicable")
            raise ConfigError(
                "--hi",
                "neither tau* nor a predicted delay margin to start from; give --hi",
                hint=why or "",
            )
        hi_k = math.ceil(2 * start / dt)
    else:
        hi_k = steps_of(hi, dt, "--hi")
    if hi_k <= lo_k:
        raise ConfigError("--hi", f"must exceed --lo ({lo_k * dt:.6g} s)", value=hi_k * dt)
    probes: dict[int, dict] = {}

    workers = max(1, backend.workers)
    if per_round is None:
        per_round = workers * (16 if job.mode == "kinematic" else 1)
    # a worker's batch: a round's delays are split among workers only in batches this
    # large (where a batch costs little more than one run, two half batches on two
    # workers would save less than the pool costs to start; a round that fits one batch
    # runs in this process)
    batch = max(1, per_round // workers)

    def evaluate(ks) -> None:
        ks = sorted(set(ks) - set(probes))
        items = [(k, (f"comms.delay={_delay_text(k, dt)}",)) for k in ks]
        size = max(batch, -(-len(items) // workers))
        tasks = [(tuple(items[i : i + size]), crit) for i in range(0, len(items), size)]
        for row in (r for rows in backend.imap(probe_tasks, job, tasks) for r in rows):
            if row["stable"] is None:
                raise ConfigError(
                    "comms.delay", f"the run at {row['sets']} failed: {row['reason']}"
                )
            probes[row["steps"]] = row
            if echo:
                echo(
                    f"  {job.mode} delay {row['delay']:.6g} s ({row['steps']} steps): "
                    f"{'stable' if row['stable'] else 'unstable'}, {row['reason']}; "
                    f"{row['metric']} E_end {row['e_end']:.3g}, E_mid {row['e_mid']:.3g}"
                )

    first = [lo_k, hi_k]
    if scan > 0:
        first += [lo_k + round((hi_k - lo_k) * (i + 1) / (scan + 1)) for i in range(scan)]
    if predicted:
        first += [k for k in _predicted_steps(dm, dt) if lo_k < k < hi_k]
    evaluate(first)
    hi_row = probes[hi_k]
    out = {
        "mode": job.mode,
        "theorem": hi_row.get("theorem"),
        "tau_star": tau_star,
        "tau_star_not_applicable": th.get("tau_star_not_applicable"),
        "predicted_continuous": cont,
        "predicted_sampled": samp,
        "delay_margin": dm or None,
        "lambda_max": th.get("lambda_max"),
        "control_step": dt,
        "duration": scn.duration,
        "metric": hi_row["metric"],
        "tol": hi_row["tol"],
        "lo": lo_k * dt,
        "hi": hi_k * dt,
        "last_stable": None,
        "first_unstable": None,
        "boundary": None,
        "error": _no_bracket(probes[lo_k], hi_row, dt),
    }
    if out["error"] is None:
        a, b = _bracket(probes, lo_k, hi_k)
        while b - a > 1:
            n = min(per_round, b - a - 1)
            evaluate(
                {a + max(1, min(b - a - 1, round((b - a) * (i + 1) / (n + 1)))) for i in range(n)}
            )
            a, b = _bracket(probes, a, b)
        out["last_stable"] = float(f"{a * dt:.12g}")
        out["first_unstable"] = float(f"{b * dt:.12g}")
        out["boundary"] = boundary = float(f"{0.5 * (a + b) * dt:.12g}")
    out["runs"] = len(probes)
    out["base_sets"] = list(job.base_sets)
    out["probes"] = [probes[k] | {"command": _command(job, probes[k])} for k in sorted(probes)]
    if out["error"] is not None:
        return out
    if tau_star:
        out["boundary_over_tau_star"] = boundary / tau_star
        out["relative_error"] = (boundary - tau_star) / tau_star
    if cont:
        out["boundary_over_continuous"] = boundary / cont
    if samp:
        out["boundary_over_sampled"] = boundary / samp
    return out


def _predicted_steps(dm: dict, dt: float) -> tuple[int, ...]:
    """The whole-step delays either side of the predicted margin: the sampled-data
    loop's last stable and first unstable delay where it has them, else the steps below
    and above the continuous margin; () without a prediction."""
    if dm.get("sampled_first_unstable_s") is not None:
        n = round(dm["sampled_first_unstable_s"] / dt)
    elif dm.get("continuous_s"):
        n = math.floor(dm["continuous_s"] / dt) + 1
    else:
        return ()
    return (n - 1, n)


def _prediction_text(th: dict) -> str:
    """One line: tau* (or why it does not apply) and the predicted margins."""
    from coopsim.theory import format_margin

    lines = format_margin(th) or ["no delay bound predicted for this scenario"]
    return "  predicted: " + "; ".join(lines)


def _command(job: Job, probe: dict) -> str:
    """The ``coopsim run`` command that reproduces one probe."""
    import shlex

    args = ["coopsim", "run", job.source]
    if job.mode != "kinematic":
        args += ["--mode", job.mode]
    for s in (*job.base_sets, *probe["sets"]):
        args += ["--set", s]
    return shlex.join(args)


def _no_bracket(lo: dict, hi: dict, dt: float) -> str | None:
    """Why [lo, hi] does not bracket the boundary, or None when it does."""
    if not lo["stable"]:
        return (
            f"the loop is not stable at the lower delay {lo['steps'] * dt:.6g} s "
            f"({lo['reason']}); give a stable --lo, or a looser --tol"
        )
    if hi["stable"]:
        return f"the loop is still stable at the upper delay {hi['steps'] * dt:.6g} s; raise --hi"
    return None


def _bracket(probes: dict, a: int, b: int) -> tuple[int, int]:
    """The first unstable delay in (a, b] and the last stable one before it."""
    for k in sorted(k for k in probes if a <= k <= b):
        if probes[k]["stable"]:
            a = k
        else:
            return a, k
    return a, b


SUMMARY_COLUMNS = [
    "mode",
    "theorem",
    "tau_star",
    "predicted_continuous",
    "predicted_sampled",
    "last_stable",
    "first_unstable",
    "boundary",
    "boundary_over_tau_star",
    "relative_error",
    "boundary_over_continuous",
    "boundary_over_sampled",
    "tau_star_not_applicable",
    "control_step",
    "duration",
    "metric",
    "tol",
    "runs",
    "error",
]
PROBE_COLUMNS = [
    "mode",
    "delay",
    "steps",
    "stable",
    "reason",
    "status",
    "metric",
    "final",
    "e_end",
    "e_mid",
    "tol",
    "t_end",
    "wall_s",
]


def write_margin(out, scenario: str, results: list[dict], crit: Criterion, plot: bool = True):
    """delay_margin.json, delay_margin.csv (one row per mode), delay_margin_probes.csv
    (every delay run) and delay_margin.png; returns the paths written."""
    import csv
    import json
    from pathlib import Path

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    doc = {
        "scenario": scenario,
        "criterion": "stable <=> completed and E_end <= max(E_mid, tol); E_end, E_mid: max "
        f"of the metric over the last {crit.window:g} of the run and over the "
        f"{crit.window:g} ending at mid-run",
        "results": results,
    }
    paths = [out / "delay_margin.json", out / "delay_margin.csv", out / "delay_margin_probes.csv"]
    paths[0].write_text(json.dumps(doc, indent=2, default=float) + "\n")
    with paths[1].open("w", newline="") as f:
        w = csv.DictWriter(f, SUMMARY_COLUMNS, extrasaction="ignore")
        w.writeheader()
        w.writerows(results)
    with paths[2].open("w", newline="") as f:
        w = csv.DictWriter(f, PROBE_COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in results:
            w.writerows({**p, "mode": r["mode"]} for p in r["probes"])
    if plot:
        paths.append(out / "delay_margin.png")
        plot_margin(paths[-1], results, scenario)
    return paths


def plot_margin(path, results: list[dict], title: str) -> None:
    """Final error against delay: stable o, unstable x, bracket shaded; tau* dashed where
    its theorem applies (else the title says it does not), the predicted continuous margin
    dotted and the sampled-data one dash-dotted."""
    from coopsim.analysis.plots import _pyplot

    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    for i, r in enumerate(results):
        color = f"C{i}"
        ps = r["probes"]
        d = np.array([p["delay"] for p in ps])
        f = np.array([p["final"] for p in ps])
        ok = np.array([p["stable"] for p in ps])
        ax.plot(d, f, "-", color=color, alpha=0.4, lw=1)
        ax.plot(d[ok], f[ok], "o", color=color, ms=4, label=f"{r['mode']}: stable")
        ax.plot(d[~ok], f[~ok], "x", color=color, ms=6, label=f"{r['mode']}: unstable")
        if r["boundary"] is not None:
            ax.axvspan(r["last_stable"], r["first_unstable"], color=color, alpha=0.15)
    first = results[0] if results else {}
    lines = (
        ("tau_star", "--", "tau* = {:.4g} s"),
        ("predicted_continuous", ":", "continuous margin {:.4g} s"),
        ("predicted_sampled", "-.", "sampled-data margin {:.4g} s"),
    )
    for key, style, text in lines:
        v = first.get(key)
        if isinstance(v, int | float) and math.isfinite(v) and v > 0:
            ax.axvline(v, color="k", ls=style, lw=1, label=text.format(v))
    ax.set_yscale("log")
    ax.set_xlabel("delay tau (s)")
    metric = results[0]["metric"] if results else "error"
    ax.set_ylabel(f"{metric} at the end of the run")
    head = f"{title}: delay margin"
    if first.get("tau_star_not_applicable"):
        head += f"\ntau* not applicable: {first['tau_star_not_applicable'].split(':')[0]}"
    ax.set_title(head, fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
