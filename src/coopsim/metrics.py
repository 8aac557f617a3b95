"""Moved to :mod:`coopsim.analysis.metrics`; this alias goes away in coopsim 0.3."""

from coopsim.analysis.metrics import *  # noqa: F403
