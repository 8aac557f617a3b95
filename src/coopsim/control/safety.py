"""The collision-avoidance safety filter: control barrier functions on one point per robot,
solved as a quadratic program (QP) each control tick.

In the style of the Robotarium's unicycle barrier certificates (Wang, Ames, Egerstedt,
"Safety barrier certificates for collisions-free multirobot systems", IEEE T-RO 2017;
``rps/utilities/barrier_certificates.py``):

- Safety point. Robot i's point p_i = (x_i, y_i) + l (cos th_i, sin th_i) sits at signed
  distance l along its heading from the axle midpoint (l < 0: behind the axle; by default
  the centre of the robot's covering circle, :mod:`coopsim.physics.footprint`). It moves as
  a single integrator, p_i' = u_i = R(th_i) [v1_i, l v2_i], an invertible map of the
  unicycle input (v1, v2) for l != 0. In code p and u are complex numbers:
  p = x + i y + l e^{i th}, u = e^{i th} (v1 + i l v2).
- Pairs. h_ij = |p_i - p_j|^2 - D^2 >= 0 is kept by dh_ij/dt = 2 (p_i - p_j).(u_i - u_j)
  >= -alpha(h_ij), alpha(h) = k h ("linear") or k h^3 / D^4 ("cubic": the Robotarium's
  choice, scaled so that it meets the linear one at h = D^2 and k stays in 1/s).
  One joint row per pair in the stacked QP, not a half share per robot: a robot at its
  wheel limit can leave the avoiding to the other, and the QP stays feasible wherever the
  pair can still separate; the half split (Wang et al.'s decentralised form) is only
  needed when each robot solves its own QP, and this filter is centralised.
- Wheels. The wheel rates w_L,R = (v1 scale -/+ v2 half_track) / r satisfy |w| <= w_max:
  two two-sided rows per robot, linear in u_i.
- Walls (optional arena [x_min, x_max, y_min, y_max]). h = x_max - D/2 - p_x and the
  like: p stays D/2 inside each wall (the covering circle stays inside), with
  dh/dt >= -alpha(h) (cubic: k h^3 / D^2). They are box bounds on u_i.
- The QP. Minimise |u - u_law|^2 over the stacked u (2 per robot), subject to those rows;
  return (v1, v2) = (Re, Im / l) of e^{-i th} u.

Per tick, :meth:`SafetyFilter.filter` takes the candidate pairs (all pairs up to 32
robots; above, a Verlet list of the pairs within 1.5 radii from
``scipy.spatial.cKDTree.query_pairs``, found again once a point has moved a quarter
radius), evaluates every constraint at the law's command and, when all hold, returns
the command unchanged, bit for bit (the fast path: no QP). Otherwise:

- Rows. A pair gets a row if it is within the neighbourhood and the wheel rows do not
  already imply it (|dh/dt| <= 4 |p_i - p_j| u_max for any command within the wheel
  limits, so a pair with alpha(h) above that is safe whatever the robots do: with the
  defaults, pairs beyond ~2.4 D).
- Lazy rows. The QP is first solved with only the pair rows the law violates; the rows
  that solution violates are added and it is solved again, until none is (2-3 rounds in
  a jam). That is the full QP's optimum (the optimum of a relaxation that satisfies every
  row), reached through QPs whose few rows couple few robots. Warm rows: the first
  round also holds the rows that were binding at the last tick's solution (pairs still
  within reach), so that in a jam one round usually suffices (at 50 robots: ~1 QP a
  tick instead of 2, the filter ~0.75x the time); a row that no longer binds costs a
  little, never the optimum.
- Components. Only robots linked by rows are coupled, and the cost is separable: each
  round solves only the connected components (over its rows) that hold a violated
  constraint or a new row; every other robot keeps the law's command (its exact optimum)
  or its last solution.
- Batches. Up to ONE_QP_UP_TO robots to solve, those components are one QP; beyond,
  they are solved in QPs of about QP_BATCH_ROBOTS robots (whole components each): an
  active-set solver's cost grows faster than linearly with the rows, so one
  block-diagonal QP of very many small components costs more than its blocks solved
  apart, but below ~64 robots each QP's fixed cost (building it, checking its solution:
  ~20 numpy calls) outweighs that (at 50 robots in a jam, one QP instead of batches of
  16: ~2 QPs a tick instead of 4, DAQP's own time the same, the filter ~35 % faster).
  The loops run over rounds and batches, never over robots or pairs.

Solver: DAQP (dual active-set; Arnstrom, Bemporad, Axehill 2022), chosen with
``benchmarks/bench_qp.py`` on this filter's own QPs at 5, 50 and 200 robots against OSQP,
Clarabel, quadprog and ProxQP (dense and sparse), warm-started where they can be. On the
QPs of a component or a batch (up to tens of variables) it is the fastest by far: ~8 us
for the 5-robot swap, where quadprog takes ~13 us, Clarabel ~90 us, ProxQP ~140 us and
OSQP ~360 us (setup dominates them all); it is exact to machine precision (an active-set
method; the ADMM and interior-point solutions differ from it by up to 1e-3 at their
tolerances) and reports infeasibility reliably. It is solved cold: its primal warm start
(``primal_start``) did not pay. Handed one stacked QP of a 200-robot jam (400 variables,
~1100 rows) it is slower than the sparse OSQP and Clarabel (~30-60 ms against ~5-10 ms);
the lazy rows and components above are what keep the filter's own QPs small (the same
jam: ~7 ms per tick for the whole filter).

Infeasible or failed QP: every solution is also checked against its rows here; when a
batch fails, its components are solved one by one, and the robots of a component that
has no solution are stopped, (v1, v2) = (0, 0), and counted in the statistics. (A
component's QP is a relaxation of the full one, so no solution there means none at all.)
A stopped robot is within its wheel limits and closes no gap by itself; in the next
rounds it stays fixed at rest and its neighbours' rows with it are enforced, so they
brake or steer around it rather than stop. Only the robots involved stop, not the fleet:
one overlap does not freeze everybody. A barrier filter can also deadlock without
failing: two robots head-on, or a symmetric swap, come to rest D apart (safe, not live;
breaking the symmetry is the law's business).

Units: lengths given to the constructor (distance, projection, neighbourhood,
wheel_radius, half_track) are metres, as in the scenario's ``safety`` block and the robot's
parameters, and are divided by ``scale`` (metres per scenario unit, ``physics.scale``)
here; ``arena``, the poses and v1 are scenario units, headings rad, v2 rad/s. Statistics
report distances in metres.

The arithmetic of a tick (the constraints, the QP's rows, the solution check, the map
back to (v1, v2)) is compiled, in :mod:`coopsim.control.safety_kernels` (numba): as numpy
it was ~100 calls a tick in a jam whose fixed cost, not their arithmetic, was the
filter's time (at 50 robots, replaying a jam's inputs: 104 against 224 us a tick, the
commands within 5e-15 of the numpy ones). The logic (lazy rows, components, batches,
fallbacks) stays here, in numpy over robots and pairs.

Imports: numpy, scipy, numba and the QP library (daqp); no mujoco.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import daqp
import numpy as np
from scipy.spatial import cKDTree

from coopsim.control import safety_kernels as kernels
from coopsim.errors import ConfigError

DENSE_PAIRS_UP_TO = 32  # robots; above, the neighbourhood pairs come from a k-d tree
FEASIBILITY_TOL = 1e-7  # relative tolerance of the check of a QP solution
WHEEL_TOL = 1e-9  # relative: a law at the wheel limit up to rounding is not filtered
QP_BATCH_ROBOTS = 16  # binding components are solved in QPs of about this many robots
ONE_QP_UP_TO = 64  # robots: up to this many to solve, one QP holds them all (no batches)
WARM_TOL = 1e-6  # relative slack under which a row counts as binding (warm rows)
MAX_ROUNDS = 20  # lazy-row rounds before one with every row (the full QP)
_INF = 1e30  # DAQP's infinity
_NO_POINTS = np.empty(0, dtype=complex)
CLASS_K = ("linear", "cubic")


@dataclass(slots=True)
class SafetyQP:
    """The QP of one tick: minimise |x - target|^2 subject to lower <= A x <= upper and
    lb <= x <= ub (x = (u_x, u_y) of each robot in ``robots``, stacked; scenario units/s).
    ``A`` is dense (rows, 2 len(robots)); ``pairs`` is the number of pair rows (the first
    rows of A; the wheel rows follow, two per robot: left, right). ``stacked_lower`` and
    ``stacked_upper`` are the bounds as DAQP takes them, (lb, lower) and (ub, upper) end
    to end; the four bound fields are views into them."""

    robots: np.ndarray
    target: np.ndarray
    A: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    pairs: int
    stacked_lower: np.ndarray
    stacked_upper: np.ndarray
    walls: bool  # lb, ub are wall bounds (else +-1e30, DAQP's infinity)
    row_size: np.ndarray  # each row's size: between its sum of |entries| and sqrt 2 times it


class SafetyFilter:
    """Barrier-certificate filter of the unicycle commands of ``m`` robots (module docstring).

    distance            m       D between two robots' safety points (footprint default)
    projection          m       l, the safety point's signed offset along the heading
    gain                1/s     k of dh/dt >= -alpha(h)
    neighbourhood       m       pairs farther apart get no constraint (None: 4 distance)
    wheel_radius        m       r;  half_track  m  half the wheel track
    scale               m/unit  metres per scenario unit (physics.scale)
    wheel_speed_limit   rad/s   w_max
    arena               units   [x_min, x_max, y_min, y_max] walls, or None
    class_k             "linear" or "cubic" alpha

    The attributes ``distance``, ``projection`` and ``neighbourhood`` hold D, l and the
    radius converted to scenario units; ``arena`` is in scenario units as given;
    ``scale``, ``half_track`` and ``gain`` as given, ``cubic`` for class_k "cubic", and
    ``wheel_check`` the rim speed (m/s) above which the law's command is filtered (r w_max,
    plus 1e-9).
    """

    def __init__(
        self,
        m: int,
        *,
        distance: float,
        projection: float,
        gain: float,
        neighbourhood: float | None = None,
        wheel_radius: float,
        half_track: float,
        scale: float,
        wheel_speed_limit: float,
        arena: list[float] | tuple[float, ...] | np.ndarray | None = None,
        class_k: str = "linear",
    ):
        if isinstance(m, bool) or not isinstance(m, int | np.integer) or m < 1:
            raise ConfigError("agents.m", "the number of robots must be an integer >= 1", value=m)
        _positive("physics.scale", scale, "metres per scenario unit")
        _positive("safety.distance", distance, "metres between two robots' safety points")
        _positive("safety.gain", gain, "the barrier gain k in 1/s")
        _positive("robot.wheel_radius", wheel_radius, "metres")
        _positive("robot.track", half_track, "half the track in metres")
        _positive("robot.wheel_speed_limit", wheel_speed_limit, "rad/s")
        if not _finite(projection) or projection == 0.0:
            raise ConfigError(
                "safety.projection",
                "the safety point's offset along the heading must be a non-zero number",
                value=projection,
                hint="at l = 0 the point cannot move sideways; the default is the "
                "footprint centre (coopsim.physics.footprint)",
            )
        if class_k not in CLASS_K:
            raise ConfigError("safety.class_k", f"must be one of {CLASS_K}", value=class_k)
        if neighbourhood is None:
            neighbourhood = 4.0 * float(distance)
        _positive("safety.neighbourhood", neighbourhood, "metres")
        if neighbourhood <= distance:
            raise ConfigError(
                "safety.neighbourhood",
                f"must exceed safety.distance = {distance:g} m, or pairs get no constraint "
                "before they touch",
                value=neighbourhood,
                hint="leave it null for 4 distance",
            )
        self.m = int(m)
        self.scale = float(scale)
        self.distance = float(distance) / self.scale  # D, units
        self.projection = float(projection) / self.scale  # l, units
        self.neighbourhood = float(neighbourhood) / self.scale
        self.gain = float(gain)
        self.cubic = class_k == "cubic"
        self.arena = None if arena is None else _check_arena(arena, self.distance, self.scale)
        # wheel rate times r = cmd @ _wheels (columns left, right), in m/s
        self._wheels = np.array([[self.scale, self.scale], [-half_track, half_track]])
        self.half_track = float(half_track)  # m
        self._wheel_lim = float(wheel_speed_limit) * float(wheel_radius)  # m/s at the rim
        self.wheel_check = self._wheel_lim * (1.0 + WHEEL_TOL)
        self._wheel_inside = self._wheel_lim * (1.0 - WHEEL_TOL)
        # the fastest a safety point moves within the wheel limits (units/s): |u| is convex
        # in (v1, v2), so its maximum over the wheel-limit diamond is at a corner
        self._u_max = max(
            self._wheel_lim / self.scale, abs(self.projection) * self._wheel_lim / half_track
        )
        self._b_over_l = float(half_track) / self.projection  # m per unit
        # every wheel row's size for the solution check (_build): one entry of modulus
        # |scale e -/+ i bl e| = hypot(scale, bl), times sqrt 2
        self._wheel_row_size = math.sqrt(2.0) * math.hypot(self.scale, self._b_over_l)
        self._wheel_coef = np.array(
            [complex(self.scale, -self._b_over_l), complex(self.scale, self._b_over_l)]
        )
        self._no_box = np.zeros((self.m, 2))  # kernels.build's box where there are no walls
        if self.m <= DENSE_PAIRS_UP_TO:
            self._dense = np.triu_indices(self.m, 1)
        else:
            self._dense = None
        self._reach = 0.25 * self.neighbourhood  # how far a point may move before a new list
        # the k-d tree path's candidate pairs and the points they were found at; at first
        # none, found at infinity: any point has moved beyond reach, so the first tick
        # finds them
        self._verlet = None
        if self._dense is None:
            empty = np.empty(0, dtype=np.int64)
            self._verlet = (empty, empty, np.full(self.m, np.inf, dtype=complex))
        # kernels.evaluate's parameters and the arrays it writes: (p, e, u) (3, m) complex,
        # the robots' wheel flags, and the pairs that get a row (sized for the candidates)
        self._par = np.array(
            [
                self._reach,
                self.projection,
                self.distance**2,
                self.gain,
                float(self.cubic),
                self.neighbourhood**2,
                self.wheel_check,
                4.04 * self._u_max,
            ]
        )
        self._points = np.zeros((3, self.m), dtype=complex)
        self._bad = np.zeros(self.m, dtype=bool)
        self._pair_out = _pair_buffers(0 if self._dense is None else self._dense[0].size)
        self._eye = {}  # the QP's Hessian (identity) by size, read-only to DAQP
        # (tick, keys): the pair rows binding at that tick's solution, by pair key i m + j;
        # the first round of the next tick, and of no later one, starts from them (warm
        # rows), or None
        self._warm = None
        self.shared = None  # (SafetyBatch, run): it counts this run's fast-path ticks
        if self.arena is not None:
            half = 0.5 * self.distance
            a = self.arena
            self._wall_hi = np.array([a[1] - half, a[3] - half])  # p < this
            self._wall_lo = np.array([a[0] + half, a[2] + half])  # p > this
        self._reset_stats()

    # --- the per-tick path -----------------------------------------------------------

    def filter(self, poses: np.ndarray, cmd: np.ndarray) -> np.ndarray:
        """Safe commands (m, 2) (v1 units/s, v2 rad/s), a new array, for poses (m, 3)
        (x, y units, theta rad) and the law's commands ``cmd`` (m, 2); ``cmd`` itself,
        copied bit for bit, when it already satisfies every constraint."""
        t0 = time.perf_counter()
        poses, cmd = self._check(poses, cmd)
        tick = self._evaluate(poses, cmd)
        self._ticks += 1
        if tick is None:  # the fast path
            out = cmd.copy()
        else:
            out = self._solve_tick(cmd, tick)
            d = out - cmd
            change = math.sqrt(float((d[:, 0] ** 2 + d[:, 1] ** 2).max()))
            self._changed += 1
            self._max_change = max(self._max_change, change)
        self._filter_time += time.perf_counter() - t0
        return out

    def qp(self, poses: np.ndarray, cmd: np.ndarray) -> SafetyQP | None:
        """The QP whose solution :meth:`filter` returns this tick, stacked over every robot
        of a binding component with every pair row, or None on the fast path (for the
        benchmark and tests; it records no statistics). The filter itself reaches the same
        optimum through smaller QPs (:meth:`_solve_tick`)."""
        poses, cmd = self._check(poses, cmd)
        saved = self._min_h
        tick = self._evaluate(poses, cmd)
        self._min_h = saved
        if tick is None:
            return None
        labels = self._components(tick.i, tick.j)
        bad = tick.flagged.copy()
        bad[tick.i[tick.violated]] = bad[tick.j[tick.violated]] = True
        hit = np.zeros(self.m, dtype=bool)
        hit[labels[bad]] = True
        every = np.ones(tick.i.size, dtype=bool)
        return self._build(tick, hit[labels], every, np.zeros(self.m, dtype=bool))

    def _check(self, poses, cmd) -> tuple[np.ndarray, np.ndarray]:
        poses = np.asarray(poses, dtype=float)
        cmd = np.asarray(cmd, dtype=float)
        if poses.shape != (self.m, 3) or cmd.shape != (self.m, 2):
            raise ValueError(
                f"SafetyFilter.filter: expected poses ({self.m}, 3) and cmd ({self.m}, 2); "
                f"got {poses.shape} and {cmd.shape}"
            )
        return poses, cmd

    def _evaluate(self, poses: np.ndarray, cmd: np.ndarray) -> _Tick | None:
        """Every constraint at the law's command; None when all hold (kernels.evaluate:
        the pair rows within the neighbourhood, the wheel rows; the walls here)."""
        while True:
            if self._dense is not None:
                (i, j), since = self._dense, _NO_POINTS
            else:
                i, j, since = self._verlet
            status, min_d2, kept = kernels.evaluate(
                poses, cmd, i, j, since, self._par, self._wheels, self._points, self._bad,
                *self._pair_out,
            )  # fmt: skip
            if status != kernels.STALE:
                break
            self._find_pairs(self._points[0])
        self._min_h = min(self._min_h, min_d2)
        p, e, u = self._points
        bad = self._bad
        if self.arena is not None:
            pw = p.view(float).reshape(self.m, 2)
            uw = u.view(float).reshape(self.m, 2)
            hi = self._alpha(self._wall_hi - pw, self.distance)
            lo = -self._alpha(pw - self._wall_lo, self.distance)
            walls = ((uw > hi) | (uw < lo)).any(axis=1)
            if status == kernels.FAST and not walls.any():
                return None
            bad |= walls
        elif status == kernels.FAST:
            return None
        else:
            hi = lo = None
        # The pairs that get a row (kept): within the neighbourhood and not implied by the
        # wheel rows. |dh/dt| <= 4 |dp| u_max for any u within the wheel limits, so where
        # alpha(h) exceeds that (with 1 % to spare) the row holds whatever the robots do.
        # (A law beyond its wheel limits may violate such a row: its robot is flagged.)
        ends, dp, values, violated = self._pair_out
        return _Tick(
            e, u, ends[0, :kept], ends[1, :kept], dp[:kept], values[0, :kept],
            values[1, :kept], hi, lo, bad, violated[:kept],
        )  # fmt: skip

    def _find_pairs(self, p: np.ndarray) -> None:
        """The Verlet list for more than DENSE_PAIRS_UP_TO robots at safety points p (m,)
        complex: the candidate pairs (i < j, sorted) within 1.5 neighbourhoods, from a k-d
        tree, and p; they hold every pair within the neighbourhood until a point has moved
        a quarter neighbourhood (``_reach``) since (kernels.evaluate checks; the k-d tree
        each tick cost more than the pair arithmetic at 50 robots)."""
        xy = p.view(float).reshape(self.m, 2)
        reach = 1.5 * self.neighbourhood
        found = cKDTree(xy).query_pairs(reach, output_type="ndarray")
        i, j = found[np.lexsort((found[:, 1], found[:, 0]))].T
        self._verlet = (np.ascontiguousarray(i), np.ascontiguousarray(j), p.copy())
        self._pair_out = _pair_buffers(i.size)

    def _labels(self, tick: _Tick, rows: np.ndarray, free: np.ndarray) -> np.ndarray:
        """The component labels of the graph of ``rows`` between ``free`` robots."""
        link = rows & free[tick.i] & free[tick.j]
        return self._components(tick.i[link], tick.j[link])

    def _components(self, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """A label per robot (m,), the lowest-numbered robot of its connected component of
        the graph with edges (i, j): each edge's ends take the lower of their labels, then
        every label jumps to its own label's, until nothing changes (a few rounds: binding
        components are small). 20-35 us at 50 and 200 robots, where scipy's sparse graph
        search cost 115-175 us and squaring the reach matrix 25 ms at 200."""
        labels = np.arange(self.m)
        while i.size:
            low = np.minimum(labels[i], labels[j])
            new = labels.copy()
            np.minimum.at(new, i, low)
            np.minimum.at(new, j, low)
            new = new[new]
            if np.array_equal(new, labels):
                break
            labels = new
        return labels

    def _alpha(self, h: np.ndarray, h0: float) -> np.ndarray:
        if self.cubic:
            return (self.gain / (h0 * h0)) * h * h * h
        return self.gain * h

    def _build(
        self, tick: _Tick, members: np.ndarray, rows: np.ndarray, stopped: np.ndarray
    ) -> SafetyQP:
        """The QP over the robots in the mask ``members`` (whole components) with the pair
        rows in the mask ``rows`` that touch them; a pair's other robot is a member or one
        of the ``stopped`` robots, whose u is fixed at 0 (kernels.build: the layout of A
        and of the bounds, and each row's size for the solution check: sqrt 2 times the
        sum of its complex entries' moduli, within sqrt 2 above the sum of |entries| of
        A's row, since |re| + |im| <= sqrt 2 |z|)."""
        walls = tick.hi is not None
        robots, target, A, lower, upper, row_size, npairs = kernels.build(
            members, rows, stopped, tick.i, tick.j, tick.dp, tick.dist, tick.alpha,
            tick.e, tick.u, self._wheel_coef, self._wheel_row_size, self._wheel_lim,
            tick.lo if walls else self._no_box, tick.hi if walls else self._no_box,
            walls, _INF,
        )  # fmt: skip
        n = target.size
        return SafetyQP(
            robots,
            target,
            A,
            lower[n:],
            upper[n:],
            lower[:n],
            upper[:n],
            npairs,
            lower,
            upper,
            walls,
            row_size,
        )

    def _solve_tick(self, cmd: np.ndarray, tick: _Tick) -> np.ndarray:
        """The QP's solution by lazy rows: solve with the pair rows the law violates, add
        the rows that solution violates, and again, until none is (2-3 rounds in a jam).
        Each round's rows couple few robots, so its QP splits into small components that
        are solved apart (:meth:`_solve_components`); only those a new row touches are
        solved again. The end result is the full QP's optimum: the optimum of a relaxation
        that satisfies every row. Stopped robots (no solution) are fixed at 0."""
        i, j = tick.i, tick.j
        u = tick.u.copy()
        rows = tick.violated.copy()
        key = i * self.m + j
        now = self._seen()  # this tick's number (1, 2, ...) among every tick of the run
        warm = self._warm
        if warm is not None and warm[0] == now - 1 and warm[1].size:  # last tick's binding
            # pairs; warm keys are sorted (a subset of sorted keys), so a binary search finds
            # them (np.isin sorted both lists each tick: ~30 us more a tick at 50 robots)
            at = np.searchsorted(warm[1], key)
            np.minimum(at, warm[1].size - 1, out=at)
            rows |= warm[1][at] == key
        stopped = np.zeros(self.m, dtype=bool)
        solved = np.zeros(self.m, dtype=bool)
        todo = tick.flagged.copy()
        todo[i[rows]] = todo[j[rows]] = True
        for round_ in range(MAX_ROUNDS + 1):
            # round 0's rows are the violated and warm ones and todo holds both their
            # ends, so its components are the todo robots themselves
            self._solve_components(tick, u, rows, stopped, solved, todo, closed=round_ == 0)
            slack = kernels.pair_slack(u, i, j, tick.dp, tick.alpha)
            new = (slack < 0.0) & ~rows  # the tolerance is positive: test those only
            if np.count_nonzero(stopped):
                new &= ~(stopped[i] & stopped[j])
            if not np.count_nonzero(new):
                break
            dp, du, alpha = tick.dp[new], u[i[new]] - u[j[new]], tick.alpha[new]
            tol = FEASIBILITY_TOL * (1.0 + 2.0 * np.abs(dp) * np.abs(du) + alpha)
            new[new] = slack[new] < -tol
            if not np.count_nonzero(new):
                break
            if round_ == MAX_ROUNDS - 1:
                new |= ~rows  # one last round with every row: the full QP
            rows |= new
            todo[:] = False
            todo[i[new]] = todo[j[new]] = True
        self._rounds = max(self._rounds, round_ + 1)
        # binding rows: at (or within rounding of) equality at the solution
        self._warm = (now, key[rows & (slack <= WARM_TOL * (1.0 + np.abs(tick.alpha)))])
        out = cmd.copy()
        # The solver meets the wheel rows to ~1e-9: a solution over by that much is scaled
        # back inside, so that the drive never clamps (nor counts as saturated) a command
        # that only rounding put beyond the limit.
        kernels.to_commands(
            out, tick.e, u, solved, self.projection, self._wheels, self._wheel_inside
        )
        if np.count_nonzero(stopped):
            out[stopped] = 0.0
            self._fallbacks += 1
            self._stopped += int(stopped.sum())
        return out

    def _solve_components(self, tick, u, rows, stopped, solved, todo, closed=False) -> None:
        """Solve, in place in ``u``, the components (over ``rows`` between free robots)
        that hold a ``todo`` robot: in one QP up to ONE_QP_UP_TO robots, else in batches
        of whole components of about QP_BATCH_ROBOTS robots (a loop over batches, not
        robots: DAQP's cost grows faster than linearly with the active rows, so one
        block-diagonal QP of very many small components costs more than its blocks
        solved apart; module docstring). The robots of a component
        without a solution are stopped. ``closed``: every row's two ends are todo robots
        (and none is stopped), so those components are the todo robots and their labels
        are needed only to cut batches or to find a failing component."""
        free = ~stopped
        labels = None
        if closed:
            active = todo.copy()
        else:
            labels = self._labels(tick, rows, free)
            hit = np.zeros(self.m, dtype=bool)
            hit[labels[todo & free]] = True
            active = hit[labels] & free
        act = active.nonzero()[0]
        if act.size == 0:
            return
        if act.size <= ONE_QP_UP_TO:  # the common case: one QP
            batches = (active,)
        else:  # whole components, in order, cut into batches of about QP_BATCH_ROBOTS
            if labels is None:
                labels = self._labels(tick, rows, free)
            lab = labels[act]  # np.unique(lab, return_inverse, return_counts) by counting:
            per_label = np.bincount(lab, minlength=self.m)  # labels are robots, 0..m-1
            counts = per_label[per_label > 0]
            inverse = (np.cumsum(per_label > 0) - 1)[lab]
            batch_of_comp = (np.cumsum(counts) - 1) // QP_BATCH_ROBOTS
            batch = np.full(self.m, -1)
            batch[act] = batch_of_comp[inverse]
            batches = (batch == b for b in np.unique(batch_of_comp))
        for members in batches:
            x = self._solve(self._build(tick, members, rows, stopped))
            if x is not None:
                u[members], solved[members] = x.view(complex), True
                continue
            if labels is None:
                labels = self._labels(tick, rows, free)
            labels_b = np.unique(labels[members])
            for label in labels_b:  # which component fails (rare: a loop over components)
                part = (labels == label) & free
                x = (
                    None
                    if labels_b.size == 1
                    else self._solve(self._build(tick, part, rows, stopped))
                )
                if x is None:
                    u[part], stopped[part], solved[part] = 0.0, True, False
                else:
                    u[part], solved[part] = x.view(complex), True

    def _solve(self, qp: SafetyQP) -> np.ndarray | None:
        """DAQP on ``qp`` (cold: its primal warm start cost more than it saved in
        benchmarks/bench_qp.py); the solution, or None if it failed or violates a row."""
        n = qp.target.size
        eye = self._eye.get(n)
        if eye is None:
            eye = self._eye[n] = np.eye(n)
        t0 = time.perf_counter()
        x, _, flag, _ = daqp.solve(
            eye,
            -qp.target,
            qp.A,
            qp.stacked_upper,
            qp.stacked_lower,
            np.zeros(qp.stacked_lower.size, dtype=np.int32),
        )
        self._solve_time += time.perf_counter() - t0
        self._solves += 1
        x = np.asarray(x, dtype=float)
        if flag < 1 or np.count_nonzero(np.isfinite(x)) < x.size or _violation(qp, x) > 0.0:
            self._failures += 1
            return None
        return x

    # --- statistics ------------------------------------------------------------------

    def _seen(self) -> int:
        """Ticks seen so far: this filter's own and those a SafetyBatch let through for
        this run without calling it (a fast-path tick there ends warm rows as one here
        does, so that a run in a batch is solved exactly as alone)."""
        if self.shared is None:
            return self._ticks
        batch, b = self.shared
        return self._ticks + int(batch.ticks[b])

    def _reset_stats(self) -> None:
        self._ticks = self._changed = self._solves = self._failures = 0
        self._fallbacks = self._stopped = self._rounds = 0
        self._max_change = 0.0
        self._solve_time = self._filter_time = 0.0
        self._min_h = math.inf  # smallest squared pair distance seen, units^2

    def stats(self) -> dict:
        """What the filter did over the run so far, as plain numbers (distances in m).

        min_distance_m / min_margin_m: the smallest distance between two safety points
        seen at a tick (pairs within the neighbourhood, or all pairs up to 32 robots), and
        it minus D; None if no pair was ever that close. changed_fraction: ticks the
        command was changed (a QP or a fallback) over ticks. max_change: the largest
        |(dv1, dv2)| of one robot at one tick (units/s and rad/s in one norm).
        qp_rounds_max: the most lazy-row rounds one tick needed (:meth:`_solve_tick`).
        fallbacks: ticks some robots were stopped; stopped_robot_ticks: robots x ticks.
        """
        ticks, min_h, filter_time = self._seen(), self._min_h, self._filter_time
        if self.shared is not None:  # what a SafetyBatch let through for this run
            batch, b = self.shared
            min_h = min(min_h, float(batch.min_h[b]))
            filter_time += float(batch.time[b])
        d = None if math.isinf(min_h) else math.sqrt(min_h) * self.scale
        return {
            "ticks": ticks,
            "changed_ticks": self._changed,
            "changed_fraction": self._changed / ticks if ticks else 0.0,
            "max_change": self._max_change,
            "qp_solves": self._solves,
            "qp_failures": self._failures,
            "qp_rounds_max": self._rounds,
            "fallbacks": self._fallbacks,
            "stopped_robot_ticks": self._stopped,
            "solve_time_total_s": self._solve_time,
            "solve_time_mean_s": self._solve_time / self._solves if self._solves else 0.0,
            "filter_time_total_s": filter_time,
            "distance_m": self.distance * self.scale,
            "min_distance_m": d,
            "min_margin_m": None if d is None else d - self.distance * self.scale,
        }


@dataclass(slots=True)
class _Tick:
    """One tick's evaluated constraints (the slow path's input)."""

    e: np.ndarray  # (m,) e^{i th}
    u: np.ndarray  # (m,) the law's u, complex
    i: np.ndarray  # (P,) the pairs that get a row (near, not implied by the wheel rows)
    j: np.ndarray
    dp: np.ndarray  # (P,) p_i - p_j
    dist: np.ndarray  # (P,) |p_i - p_j|
    alpha: np.ndarray  # (P,) alpha(h) of the pair: the row is 2 dp.(u_i - u_j) >= -alpha
    hi: np.ndarray | None  # (m, 2) wall bounds on u (None: no arena)
    lo: np.ndarray | None
    flagged: np.ndarray  # (m,) bool: the law breaks the robot's wheel or wall rows
    violated: np.ndarray  # (P,) bool: the law breaks the pair row


def _pair_buffers(n: int) -> tuple[np.ndarray, ...]:
    """kernels.evaluate's pair outputs for n candidate pairs: ends (2, n), p_i - p_j (n,),
    (distance, alpha) (2, n), violated (n,)."""
    return (
        np.zeros((2, n), dtype=np.int64),
        np.zeros(n, dtype=complex),
        np.zeros((2, n)),
        np.zeros(n, dtype=bool),
    )


def _violation(qp: SafetyQP, x: np.ndarray) -> float:
    """How far ``x`` is outside the rows and bounds, beyond a relative tolerance
    (kernels.violation)."""
    return kernels.violation(
        qp.A, x, qp.stacked_lower, qp.stacked_upper, qp.row_size, qp.walls, FEASIBILITY_TOL
    )


def _finite(value) -> bool:
    return (
        not isinstance(value, bool)
        and isinstance(value, int | float | np.integer | np.floating)
        and math.isfinite(value)
    )


def _positive(field: str, value, what: str) -> None:
    if not _finite(value) or value <= 0:
        raise ConfigError(field, f"must be a positive number ({what})", value=value)


def _check_arena(arena, distance: float, scale: float) -> np.ndarray:
    values = list(arena) if isinstance(arena, list | tuple | np.ndarray) else None
    if values is None or len(values) != 4 or not all(_finite(v) for v in values):
        raise ConfigError(
            "safety.arena", "must be 4 numbers [x_min, x_max, y_min, y_max]", value=arena
        )
    a = np.array(values, dtype=float)
    if not (a[0] < a[1] and a[2] < a[3]):
        raise ConfigError("safety.arena", "needs x_min < x_max and y_min < y_max", value=arena)
    narrow = min(a[1] - a[0], a[3] - a[2])
    if narrow <= distance:
        raise ConfigError(
            "safety.arena",
            f"is {narrow:g} units across, not wider than safety.distance "
            f"({distance:g} units = {distance * scale:g} m): no robot fits",
            value=arena,
            hint="the arena is in scenario units; safety.distance in metres",
        )
    return a
