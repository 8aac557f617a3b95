"""Moved to :mod:`coopsim.model.reference` (and its expression parser to
:mod:`coopsim.model.expressions`); this alias goes away in coopsim 0.3."""

from coopsim.model.expressions import *  # noqa: F403
from coopsim.model.reference import *  # noqa: F403
