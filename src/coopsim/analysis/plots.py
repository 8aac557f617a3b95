"""Plots of a finished run: robot paths with the desired formation (like the paper's
Figs. 4, 5, 8, 10-12) and the error metrics against time on a log scale.

Robot (or agent) j is drawn in ``coopsim.constants.robot_colors(m)[j - 1]``, the colour
it has in the videos. Faults (docs/FAULTS.md) are marked where they start and end: a
vertical line at the time, labelled with the fault and its robot, on the plots against
time, and a marker at the robot's position on the paths."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from coopsim.constants import robot_colors


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


FAULT_COLOR = "#d62728"  # the fault markers' colour in every plot


def _fault_lines(ax, faults) -> None:
    """Vertical lines at the fault times ``faults`` [(t s, label, robots), ...]: solid
    where a fault starts, dotted where it ends, each labelled in the legend."""
    for t_ev, text, _ in faults or ():
        style = ":" if text.startswith("end of") else "-"
        label = f"t = {t_ev:g} s: {text}"
        ax.axvline(t_ev, color=FAULT_COLOR, lw=1.0, ls=style, alpha=0.8, label=label)


# The units of each metric (coopsim.analysis.metrics), for axis labels.
METRIC_UNITS = {
    "formation_error": "scenario units",
    "centroid_error": "scenario units",
    "heading_spread": "rad",
    "heading_error": "rad",
    "disagreement": "chained-state units",
    "limit_error": "chained-state units",
    "tracking_error": "chained-state units",
}


def metric_label(name: str, what: str = "") -> str:
    """``name`` (with ``what`` after it) and its unit, for an axis label."""
    unit = METRIC_UNITS.get(name)
    text = f"{name} {what}".strip()
    return f"{text} ({unit})" if unit else text


STYLES = ["-", "x", "--", "-.", ":"]  # the paper: solid, x-mark, dashed, dashdot, point


def plot_paths(
    path: Path,
    poses: np.ndarray,
    offsets: np.ndarray | None,
    title: str,
    desired_pose: np.ndarray | None = None,
    faults: list | None = None,
    dt: float | None = None,
) -> None:
    """Paths of each robot (K, m, 3), start and end marked, formation dotted at the end;
    ``faults`` [(t s, label, robots), ...] marked at the robots' positions then (tick
    t / ``dt``, the record's step; no markers without ``dt``)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 5.6))
    m = poses.shape[1]
    colors = robot_colors(m)
    every = max(1, len(poses) // 60)
    for j in range(m):
        style = STYLES[j % len(STYLES)]
        xy = poses[:, j, :2]
        c = colors[j]
        if style == "x":
            ax.plot(xy[::every, 0], xy[::every, 1], "x", ms=3, color=c, label=f"robot {j + 1}")
        else:
            ax.plot(xy[:, 0], xy[:, 1], style, lw=1.2, color=c, label=f"robot {j + 1}")
        ax.plot(*xy[0], "ko", ms=4)
        ax.plot(*xy[-1], "k^", ms=5)
    if desired_pose is not None:
        ax.plot(desired_pose[:, 0], desired_pose[:, 1], "k:", lw=1.0, label="desired centre")
    if offsets is not None:
        centre = desired_pose[-1, :2] if desired_pose is not None else poses[-1, :, :2].mean(0)
        ring = offsets - offsets.mean(axis=0) + centre
        loop = np.vstack([ring, ring[:1]])
        ax.plot(loop[:, 0], loop[:, 1], "k:", lw=1.0, label="desired formation")
    for t_ev, text, robots in faults or ():
        if text.startswith("end of") or not robots or dt is None:
            continue
        k = min(round(t_ev / dt), len(poses) - 1)
        for j in robots:
            x, y = poses[k, j, :2]
            ax.plot(x, y, "X", color=FAULT_COLOR, ms=8, mec="k", mew=0.5,
                    label=text if j == robots[0] else None)  # fmt: skip
            ax.annotate(text.split(":")[0], (x, y), textcoords="offset points", xytext=(4, 4),
                        fontsize=7, color=FAULT_COLOR)  # fmt: skip
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(title)
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_chained(
    path: Path,
    t: np.ndarray,
    q: np.ndarray,
    title: str,
    qd: np.ndarray | None = None,
    faults: list | None = None,
) -> None:
    """Chained states q_ij(t) of every agent, one panel per coordinate; ``faults`` [(t s,
    label, robots), ...] as vertical lines."""
    plt = _pyplot()
    n = q.shape[2]
    fig, axes = plt.subplots(n, 1, figsize=(6.4, 1.6 * n + 0.8), sharex=True)
    for i, ax in enumerate(np.atleast_1d(axes)):
        ax.set_prop_cycle(color=robot_colors(q.shape[1]))
        ax.plot(t, q[:, :, i], lw=1.0)
        if qd is not None:
            ax.plot(t, qd[:, i], "k:", lw=1.0)
        _fault_lines(ax, faults)
        ax.set_ylabel(f"q{i + 1}")
    if faults:
        np.atleast_1d(axes)[0].legend(fontsize=6, loc="best")
    np.atleast_1d(axes)[-1].set_xlabel("t (s)")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_errors(
    path: Path,
    t: np.ndarray,
    named: dict,
    title: str,
    tol: float | None = None,
    other: dict | None = None,
    labels=("", ""),
    events: list[tuple[float, str]] | None = None,
    xlabel: str = "t (s)",
    faults: list | None = None,
) -> None:
    """Each metric against time on a log scale; ``other`` overlays a second run dashed;
    ``events`` (time s, text) are marked by a vertical line, labelled in the legend (a
    run that diverged: where its line ends), with an x at the end of each line there;
    ``faults`` [(t s, label, robots), ...] by red lines (solid: a fault starts, dotted:
    it ends)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for i, (name, x) in enumerate(named.items()):
        color = f"C{i}"
        ax.semilogy(t, np.maximum(x, 1e-16), color=color, lw=1.2, label=f"{name}{labels[0]}")
        if other is not None and name in other:
            t2, x2 = other[name]
            ax.semilogy(
                t2, np.maximum(x2, 1e-16), "--", color=color, lw=1.0, label=f"{name}{labels[1]}"
            )
    for t_ev, text in events or ():
        ax.axvline(t_ev, color="k", lw=1.0, ls="-.", label=text)
        for line in list(ax.get_lines()):
            x, y = line.get_xdata(), line.get_ydata()
            if len(x) and abs(x[-1] - t_ev) <= max(0.05, 0.01 * abs(t_ev)):  # ends there
                ax.plot(x[-1], y[-1], "x", color=line.get_color(), ms=7, mew=1.5)
    _fault_lines(ax, faults)
    if tol is not None:
        ax.axhline(tol, color="gray", lw=0.8, ls=":", label=f"tolerance {tol:g}")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("error")
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
