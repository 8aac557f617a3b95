"""Moved to :mod:`coopsim.analysis.compare`; this alias goes away in coopsim 0.3."""

from coopsim.analysis.compare import *  # noqa: F403
