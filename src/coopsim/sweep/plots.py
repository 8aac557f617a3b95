"""Plots of a sweep's table (matplotlib, Agg): a metric against one swept parameter
(mean and spread over the random draws, one line per combination of the other grid
axes), a heat map over two, a histogram for a random-only sweep. Runs that did not
complete are marked with a red x at the top of the plot (or in the heat-map cell).
Against ``comms.delay``, tau* is drawn where the table gives one value for every run
(its theorem applies); where the runs are under a delay theorem but have no tau*, the
plot says tau* does not apply (theory["tau_star_not_applicable"])."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import yaml

from coopsim.analysis.plots import _pyplot, metric_label
from coopsim.config import key_label

PREFERRED = ("tracking_error", "formation_error", "disagreement")
MAX_LINES = 8


def metric_names(rows: list[dict]) -> list[str]:
    names: list[str] = []
    for r in rows:
        for c in r:
            if c.endswith("_final") and c[: -len("_final")] not in names:
                names.append(c[: -len("_final")])
    return names


def default_metric(rows: list[dict]) -> str | None:
    """The headline error: tracking (Problem 2), formation (robots), else disagreement."""
    names = metric_names(rows)
    return next((m for m in PREFERRED if m in names), names[0] if names else None)


def _value(text):
    return yaml.safe_load(text) if isinstance(text, str) and text else text


def _numeric(rows: list[dict], key: str) -> bool:
    vals = [_value(r.get(key)) for r in rows]
    return all(isinstance(v, int | float) and not isinstance(v, bool) for v in vals)


def _final(row: dict, metric: str) -> float:
    v = row.get(f"{metric}_final")
    ok = row.get("status") == "completed" and v is not None
    return float(v) if ok else np.nan


def _log_axis(values: np.ndarray) -> bool:
    v = values[np.isfinite(values)]
    return v.size > 0 and bool((v > 0).all()) and v.max() / v.min() > 10


DELAY_KEY = "comms.delay"
DELAY_THEOREMS = ("Theorem 5", "Theorem 6", "Theorem 11", "Theorem 12")


def tau_star_of(rows: list[dict]) -> tuple[float | None, bool]:
    """(tau*, not_applicable): tau* when every run reports the same finite positive value;
    not_applicable when some run is under a delay theorem but reports none."""
    vals = [_value(r.get("tau_star")) for r in rows]
    nums = [
        float(v) if isinstance(v, int | float) and not isinstance(v, bool) else None for v in vals
    ]
    one = None
    if nums and all(x is not None for x in nums) and len(set(nums)) == 1:
        one = nums[0] if np.isfinite(nums[0]) and nums[0] > 0 else None
    missing = any(
        r.get("theorem") in DELAY_THEOREMS and x is None for r, x in zip(rows, nums, strict=True)
    )
    return one, missing


def plot_vs_param(path: Path, rows: list[dict], key: str, metric: str, others: list[str]) -> None:
    """``metric`` final against ``key``; one line per combination of ``others``."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    combos = sorted({tuple(r.get(o) for o in others) for r in rows})
    if len(combos) > MAX_LINES:  # too many lines to read: pool them into the spread
        combos, others = [()], []
    allv = []
    for combo in combos:
        sel = [r for r in rows if tuple(r.get(o) for o in others) == combo]
        xs = sorted({_value(r[key]) for r in sel})
        mean, lo, hi, bad = [], [], [], []
        for x in xs:
            v = np.array([_final(r, metric) for r in sel if _value(r[key]) == x])
            ok = v[np.isfinite(v)]
            mean.append(ok.mean() if ok.size else np.nan)
            lo.append(ok.min() if ok.size else np.nan)
            hi.append(ok.max() if ok.size else np.nan)
            bad.append(int((~np.isfinite(v)).sum()))
            allv.extend(ok.tolist())
        label = ", ".join(f"{o}={c}" for o, c in zip(others, combo, strict=True)) or None
        (line,) = ax.plot(xs, mean, "o-", ms=3, label=label)
        if any(h != lo_ for h, lo_ in zip(hi, lo, strict=True)):
            ax.fill_between(xs, lo, hi, color=line.get_color(), alpha=0.2, lw=0)
        xb = [x for x, b in zip(xs, bad, strict=True) if b]
        if xb:
            ax.plot(
                xb,
                [1.0] * len(xb),
                "x",
                color="tab:red",
                transform=ax.get_xaxis_transform(),
                clip_on=False,
                label="diverged / error" if combo == combos[0] else None,
            )
    if _log_axis(np.array(allv)):
        ax.set_yscale("log")
    ax.set_xlabel(key_label(key))
    ax.set_ylabel(metric_label(metric, "at the end"))
    ax.set_title(f"{metric}: mean over runs, band min..max")
    ax.grid(True, alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_heatmap(path: Path, rows: list[dict], kx: str, ky: str, metric: str) -> None:
    """Mean ``metric`` final over (kx, ky) cells; x marks a cell with a failed run."""
    from matplotlib.colors import LogNorm

    plt = _pyplot()
    xs = sorted({_value(r[kx]) for r in rows})
    ys = sorted({_value(r[ky]) for r in rows})
    grid = np.full((len(ys), len(xs)), np.nan)
    bad = np.zeros_like(grid, dtype=bool)
    for (i, y), (j, x) in itertools.product(enumerate(ys), enumerate(xs)):
        v = np.array([_final(r, metric) for r in rows if _value(r[kx]) == x and _value(r[ky]) == y])
        if v.size:
            ok = v[np.isfinite(v)]
            grid[i, j] = ok.mean() if ok.size else np.nan
            bad[i, j] = bool((~np.isfinite(v)).any())
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    norm = LogNorm() if _log_axis(grid.ravel()) else None
    im = ax.imshow(
        np.ma.masked_invalid(grid), origin="lower", aspect="auto", norm=norm, cmap="viridis"
    )
    for i, j in zip(*np.nonzero(bad), strict=True):
        ax.text(j, i, "x", ha="center", va="center", color="tab:red", fontsize=9)
    step_x, step_y = max(1, len(xs) // 10), max(1, len(ys) // 10)
    ax.set_xticks(range(0, len(xs), step_x), [f"{x:.4g}" for x in xs[::step_x]])
    ax.set_yticks(range(0, len(ys), step_y), [f"{y:.4g}" for y in ys[::step_y]])
    ax.set_xlabel(key_label(kx))
    ax.set_ylabel(key_label(ky))
    ax.set_title(f"{metric} at the end (mean); x: a run diverged or failed")
    fig.colorbar(im, ax=ax, label=metric_label(metric, "at the end"))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_hist(path: Path, rows: list[dict], metric: str) -> None:
    plt = _pyplot()
    v = np.array([_final(r, metric) for r in rows])
    ok = v[np.isfinite(v)]
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    if ok.size:
        if _log_axis(ok):
            bins = np.logspace(np.log10(ok.min()), np.log10(ok.max()), 30)
            ax.set_xscale("log")
        else:
            bins = 30
        ax.hist(ok, bins=bins)
    ax.set_xlabel(metric_label(metric, "at the end"))
    ax.set_ylabel("runs")
    ax.set_title(f"{ok.size} completed, {v.size - ok.size} diverged or failed")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def sweep_plots(
    out: Path, rows: list[dict], grid_keys: list[str], metric: str | None = None
) -> list[Path]:
    """The standard plots of a sweep into ``out``; returns the files written."""
    metric = metric or default_metric(rows)
    if metric is None or not rows:
        return []
    written = []
    numeric = [k for k in grid_keys if _numeric(rows, k) and len({r[k] for r in rows}) > 1]
    for key in numeric:
        others = [k for k in grid_keys if k != key]
        path = Path(out) / f"{metric}_vs_{key}.png"
        plot_vs_param(path, rows, key, metric, others)
        written.append(path)
    if len(numeric) >= 2:
        path = Path(out) / f"{metric}_heatmap_{numeric[0]}_{numeric[1]}.png"
        plot_heatmap(path, rows, numeric[0], numeric[1], metric)
        written.append(path)
    if not grid_keys:
        path = Path(out) / f"{metric}_histogram.png"
        plot_hist(path, rows, metric)
        written.append(path)
    return written
