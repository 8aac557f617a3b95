"""Moved to :mod:`coopsim.model.theory_math`; this alias goes away in coopsim 0.3."""

from coopsim.model.theory_math import *  # noqa: F403
