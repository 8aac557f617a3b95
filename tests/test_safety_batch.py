"""SafetyBatch, the safety filters' fast path for a batch of runs at once: every run's
command and statistics equal its filter's alone, bit for bit, whether the pass lets the
run through or hands it to its filter (runs differing in gain, class K, distance and
scale; one with walls; one ended)."""

from __future__ import annotations

import numpy as np
import pytest

from coopsim.control.safety_batch import SafetyBatch, batch_of
from coopsim.model.chained import unicycle_arc_step
from test_safety import V_MAX, D, circle, go_to_goal, make

VARIANTS = [
    dict(),
    dict(class_k="cubic"),
    dict(gain=5.0),
    dict(distance=0.3),
    dict(scale=0.03),
    dict(arena=[-40.0, 40.0, -40.0, 40.0]),  # walls: always its own filter
]


def test_each_run_gets_what_its_filter_gives_alone():
    m, ticks = 5, 600
    alone = [make(m, **kw) for kw in VARIANTS]
    batch = SafetyBatch([make(m, **kw) for kw in VARIANTS])
    B = len(VARIANTS)
    starts = [circle(m, r) for r in (30.0, 26.0, 34.0, 22.0, 30.0, 28.0)]
    poses = np.stack([p for p, _ in starts])
    goals = [g for _, g in starts]
    active = np.ones(B, dtype=bool)
    let_through = 0
    for k in range(ticks):
        if k == ticks // 2:
            active[2] = False  # an ended run: its row passes unfiltered and uncounted
        cmd = np.stack([go_to_goal(poses[b], goals[b]) for b in range(B)])
        out = batch.filter(poses, cmd, active)
        let_through += int(batch.ticks.sum())
        for b in range(B):
            if active[b]:
                np.testing.assert_array_equal(out[b], alone[b].filter(poses[b], cmd[b]))
            else:
                np.testing.assert_array_equal(out[b], cmd[b])
        poses = np.stack([unicycle_arc_step(poses[b], out[b], 0.01) for b in range(B)])
    assert let_through > 0  # the pass did let runs through
    for b in range(B):
        mine, theirs = batch.filters[b].stats(), alone[b].stats()
        assert theirs["changed_ticks"] > 0  # every run's filter acted at some ticks
        for key in ("ticks", "changed_ticks", "qp_solves", "min_distance_m", "max_change"):
            assert mine[key] == theirs[key], (b, key)
    assert batch.ticks[5] == 0  # the walled run never went through the pass


def test_only_filters_of_one_small_m_are_batched():
    assert batch_of([make(5), make(5)]) is not None
    assert batch_of([make(5), make(4)]) is None
    assert batch_of([make(40), make(40)]) is None  # the k-d tree path: their own loop
    with pytest.raises(ValueError, match="one number of robots"):
        SafetyBatch([make(5), make(4)])


def test_a_tick_let_through_ends_warm_rows_as_alone():
    # a filter's first round starts from the rows that bound its last tick (warm rows);
    # a tick the batch lets through is a tick without them, as the filter's own fast path
    # is, or the next QP holds stale rows and differs from the run alone in the last bit
    th = 0.3
    ahead = 1.05 * D * np.array([np.cos(th), np.sin(th)])

    def pair(y: float) -> list:  # two robots 1.05 D apart, facing each other
        return [[0.0, y, th], [ahead[0], y + ahead[1], th + np.pi]]

    close = np.array(pair(0.0) + pair(200.0))
    apart = close.copy()
    apart[[1, 3], :2] += 100 * D
    towards = np.tile([0.9 * V_MAX, 0.1], (4, 1))
    away = np.array([[-0.5 * V_MAX, 0.2], [-0.5 * V_MAX, -0.3], *towards[2:]])
    alone, batch = make(4), SafetyBatch([make(4)])
    for poses, cmd in ((close, towards), (apart, 0.0 * towards), (close, away)):
        out = batch.filter(poses[None], cmd[None], np.ones(1, dtype=bool))[0]
        np.testing.assert_array_equal(out, alone.filter(poses, cmd))
    assert out[:2].tobytes() == away[:2].tobytes()  # the pair moving apart: not solved
    assert batch.ticks[0] == 1  # the middle tick went through the pass
    assert alone.stats()["qp_solves"] == batch.filters[0].stats()["qp_solves"] == 2
