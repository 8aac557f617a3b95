"""The reward: named cost terms with weights (``env.reward``), after Gymnasium's
``ant_v5._get_rew``.

Per step (one control tick of dt seconds, action a held over it, costs taken at the state
it reached):

    reward = -dt * sum_i w_i c_i  -  [the run diverged] w_termination * (duration - s)

with the cost rates c_i (the project's metrics, coopsim.analysis.metrics, of the true
state):

    formation    robots: the formation error (57)/(60), RMS over robots of the offset from
                 the desired formation (scenario units); chained agents: the disagreement
                 (4), max_j ||q_j - mean_l q_l||_inf
    tracking     (tracking problems) robots: the centroid error (61), |r_mean - (x^d, y^d)|
                 (scenario units); chained agents: the tracking error (5),
                 max_j ||q_j - q^d||_inf
    effort       mean over agents of ||a_j / a_max||^2 (dimensionless: a_max the action
                 bound of each component; 1 for chained agents' unbounded inputs)
    collision    (robots) sum over pairs of the overlap 1 - d_ij / (2 rho) where positive: d
                 the distance between the robots' footprint circles (radius rho, centred on
                 the heading axis: coopsim.physics.footprint) at physics.scale; 0 apart, 1
                 coincident
    safety       (where the safety filter runs) mean over robots of ||(c_j - a_j) / a_max||,
                 c the command the filter let through
    termination  on a diverged step (a runaway state or command, a tipped robot, a MuJoCo
                 warning), the remaining controller time: w_termination is the cost rate
                 paid for the rest of the episode, so ending it early never pays (choose
                 it above the largest cost rate you expect)

A term with weight 0 is not computed. The default weights (DEFAULTS) apply where a term
applies; a nonzero weight on a term that does not is an error naming why.
"""

from __future__ import annotations

import math

import numpy as np

from coopsim.analysis import metrics
from coopsim.build import Built, robot_params, safety_on
from coopsim.envs import kernels
from coopsim.envs.config import RewardSpec
from coopsim.errors import ConfigError

TERMS = ("formation", "tracking", "effort", "collision", "safety", "termination")
DEFAULTS = {
    "formation": 1.0,
    "tracking": 1.0,
    "effort": 0.01,
    "collision": 10.0,
    "safety": 1.0,
    "termination": 100.0,
}


def why_not(term: str, built: Built, mode: str) -> str | None:
    """Why ``term`` does not apply to this scenario and mode, or None where it does."""
    scn = built.scenario
    robots = scn.agents.model == "unicycle"
    if term == "tracking" and scn.problem != "tracking":
        return "the scenario has no reference to track (problem: stationary)"
    if term == "collision" and not robots:
        return "chained agents have no bodies to collide"
    if term == "safety" and not safety_on(scn, mode):
        return f"the safety filter is off in {mode} mode (safety.enabled)"
    return None


def weights_of(spec: RewardSpec, built: Built, mode: str) -> dict[str, float]:
    """{term: weight} for every term: the given weight, or the default where the term
    applies and 0 where it does not; ConfigError for a nonzero weight on a term that
    does not apply."""
    out = {}
    for term in TERMS:
        given = getattr(spec, term)
        reason = why_not(term, built, mode)
        if reason is not None:
            if given:
                raise ConfigError(
                    f"env.reward.{term}", f"does not apply: {reason}", value=given, hint="set 0"
                )
            out[term] = 0.0
        else:
            out[term] = DEFAULTS[term] if given is None else float(given)
    return out


class Reward:
    """The reward of one env (module docstring), built once.

    weights   {term: weight} (weights_of)
    a_max     (2,) the action bound per component (inf for chained agents: scaled by 1)
    """

    def __init__(self, built: Built, weights: dict[str, float], a_max: np.ndarray):
        scn = built.scenario
        self.weights = dict(weights)
        self.dt = built.dt
        self.duration = scn.duration
        self.robots = scn.agents.model == "unicycle"
        rates = [t for t in TERMS if t != "termination" and self.weights[t] > 0]
        self._weighted = [(t, self.weights[t], getattr(self, f"_{t}")) for t in rates]
        self.needs_applied = self.weights["safety"] > 0  # the safety term reads it
        m = self.m = built.m
        self._inv = np.tile(np.where(np.isfinite(a_max), 1.0 / a_max, 1.0), (m, 1))  # (m, 2)
        if self.robots:
            f = np.asarray(built.formation, dtype=float)
            self._offsets = f - f.mean(axis=0)
        if self.weights["collision"] > 0:
            from coopsim.physics.footprint import robot_footprint

            foot = robot_footprint(robot_params(scn))
            scale = scn.physics.scale
            self._centre = foot.centre / scale  # scenario units along the heading
            self._reach = 2.0 * foot.radius / scale  # circles touch at this distance
            self._reach2 = self._reach * self._reach
            # a pose change of at most e per component moves the footprint centre at most
            # |dx| + |dy| + |centre| |dtheta| <= (2 + |centre|) e (on the heading axis)
            self._reach_of_move = 2.0 + abs(self._centre)
            self._clear = -np.inf  # the closest pair's clearance at the last pairwise
            # test (scenario units), at the poses self._seen
        else:
            self._clear, self._reach_of_move = -np.inf, 0.0  # no collision term
        # formation (robots), effort and the collision term's skip test in one compiled
        # call (coopsim.envs.kernels.rates): what the pose change since the last pairwise
        # test is compared with, zeros before the first
        self._seen = np.zeros((m, 3))
        self._offsets_k = self._offsets if self.robots else np.zeros((m, 2))
        self._pre: tuple[float, float, bool] = (0.0, 0.0, False)

    def _formation(self, state, desired, action, applied) -> float:
        if not self.robots:
            return float(metrics.disagreement(state))
        return self._pre[0]  # metrics.formation_error, by kernels.rates

    def _tracking(self, state, desired, action, applied) -> float:
        if self.robots:
            return float(metrics.centroid_error(state, desired))
        return float(metrics.tracking_error(state, desired))

    def _effort(self, state, desired, action, applied) -> float:
        return self._pre[1]

    def _collision(self, state, desired, action, applied) -> float:
        # No pair can overlap while no footprint centre has moved half the clearance the
        # closest pair had at the last pairwise test: 0 without the pairs (the usual case;
        # the test is kernels.rates').
        if self._pre[2]:
            return 0.0
        # every pair (twice) by broadcasting squared distances, cheaper than gathering the
        # pairs; square roots only where circles overlap
        th = state[:, 2]
        x = state[:, 0] + self._centre * np.cos(th)
        y = state[:, 1] + self._centre * np.sin(th)
        dx, dy = x[:, None] - x, y[:, None] - y
        d2 = dx * dx
        d2 += dy * dy
        np.fill_diagonal(d2, np.inf)
        near = d2 < self._reach2
        self._remember(state, float(d2.min()))
        if not near.any():
            return 0.0
        return 0.5 * float((1.0 - np.sqrt(d2[near]) / self._reach).sum())

    def _remember(self, state: np.ndarray, d2_min: float) -> None:
        """Keep the poses of a pairwise test and the closest pair's clearance then, less a
        margin for the rounding of positions and distances (1e-9 of their size)."""
        size = 1.0 + self._reach + float(np.abs(state[:, :2]).max(initial=0.0))
        self._clear = math.sqrt(d2_min) - self._reach - 1e-9 * size
        self._seen = np.array(state, dtype=float, order="C")

    def _safety(self, state, desired, action, applied) -> float:
        d = (applied - action) * self._inv
        h = np.hypot(d[:, 0], d[:, 1])
        return float(np.add.reduce(h) / len(h))  # h.mean(), without its Python layers

    def step(self, state, desired, action, applied, diverged: bool, s: float):
        """(costs, reward) of one step: {term: cost rate} of the active rate terms, at the
        true ``state`` (poses (m, 3) of robots or chained states (m, n)), the ``desired``
        pose (3,) or q^d (n,) (tracking), the ``action`` (m, 2) and the command
        ``applied`` after the safety filter (m, 2); and the reward, -dt times their
        weighted sum, less the termination term for the controller time left when the
        run ``diverged`` (s: the clock reached)."""
        self._pre = kernels.rates(
            state, action, self._offsets_k, self._inv, self._seen, self._clear, self._reach_of_move
        )
        costs, rate = {}, 0
        for t, weight, cost in self._weighted:
            c = costs[t] = cost(state, desired, action, applied)
            rate += weight * c
        reward = -self.dt * rate
        if diverged:
            reward -= self.weights["termination"] * max(self.duration - s, 0.0)
        return costs, float(reward)
