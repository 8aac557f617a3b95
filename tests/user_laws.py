"""Controllers of a user's own, importable by path (tests of --controller / controller.custom)."""

from __future__ import annotations

import numpy as np


class DriftConsensus:
    """Plain consensus on (q1, q2) with a common drift of 0.5 in q1, for any graph: not one
    of the paper's laws (the single-run interface, no constructor argument)."""

    n_message = 2

    def message(self, t, q):
        return q[:, :2].copy()

    def virtual_message(self, t):
        return None

    def control(self, t, q, r):
        return np.column_stack([0.5 - r[:, 0], -r[:, 1]])


class Consensus(DriftConsensus):
    """The same law, built from the scenario (its constructor takes coopsim.build.Built)."""

    def __init__(self, built):
        self.m, self.n = built.m, built.n


class NoArgs(Consensus):
    def __init__(self):
        pass
