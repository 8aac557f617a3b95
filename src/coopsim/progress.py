"""One progress bar for long commands (sweeps, video encoding): tqdm on stderr, shown
only when stderr is a terminal unless asked otherwise."""

from __future__ import annotations

import sys


def progress_bar(total: int, *, unit: str, initial: int = 0, desc: str = "", show=None):
    """A tqdm bar, or None when it is not shown (``show`` None: stderr is a terminal)."""
    if not (sys.stderr.isatty() if show is None else bool(show)):
        return None
    from tqdm import tqdm

    return tqdm(
        total=total,
        initial=initial,
        unit=unit,
        desc=desc or None,
        file=sys.stderr,
        leave=False,
        dynamic_ncols=True,
    )
