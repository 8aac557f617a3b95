"""Moved to :mod:`coopsim.analysis.plots`; this alias goes away in coopsim 0.3."""

from coopsim.analysis.plots import *  # noqa: F403
