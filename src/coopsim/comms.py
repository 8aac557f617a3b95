"""Moved to :mod:`coopsim.sim.comms`; this alias goes away in coopsim 0.3."""

from coopsim.sim.comms import *  # noqa: F403
