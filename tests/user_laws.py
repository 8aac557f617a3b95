"""Controllers of a user's own, importable by path (tests of --controller / controller.custom)."""

from __future__ import annotations

import numpy as np


class Consensus:
    """Plain consensus on (q1, q2) with a drift in q1, for any graph: not the paper's law."""

    n_message = 2

    def __init__(self, built):
        self.m, self.n = built.m, built.n

    def message(self, t, q):
        return q[:, :2].copy()

    def virtual_message(self, t):
        return None

    def control(self, t, q, r):
        return np.column_stack([0.5 - r[:, 0], -r[:, 1]])


class NoArgs(Consensus):
    def __init__(self):
        pass
