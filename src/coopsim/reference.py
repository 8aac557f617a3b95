"""Moved to :mod:`coopsim.model.reference`; this alias goes away in coopsim 0.3."""

from coopsim.model.reference import *  # noqa: F403
