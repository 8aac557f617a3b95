"""Moved to :mod:`coopsim.model.chained`; this alias goes away in coopsim 0.3."""

from coopsim.model.chained import *  # noqa: F403
