"""Moved to :mod:`coopsim.physics.from_scenario`; this alias goes away in coopsim 0.3."""

from coopsim.physics.from_scenario import *  # noqa: F403
