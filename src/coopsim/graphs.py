"""Moved to :mod:`coopsim.model.graphs`; this alias goes away in coopsim 0.3."""

from coopsim.model.graphs import *  # noqa: F403
