"""The comms layer on tiny inline inputs: delays, switching, jitter, loss, proximity."""

from __future__ import annotations

import numpy as np
import pytest

from coopsim.errors import ConfigError
from coopsim.model.graphs import Digraph
from coopsim.sim.comms import (
    ChannelSpec,
    FixedTopology,
    Network,
    ProximityTopology,
    paper64_rule,
    steps_of,
    times_rule,
)

G = Digraph.from_edges(2, [(0, 1)])  # agent 1 hears agent 0


def net(channel, graph=G, seed=0):
    return Network(
        [FixedTopology(graph)],
        n_nodes=graph.n_nodes,
        m=graph.n_nodes,
        channels=[channel],
        rngs=[np.random.default_rng(seed)],
    )


def feed(network, ticks, run=0):
    """Agent 0 broadcasts its tick number, agent 1 broadcasts 0; returns run ``run``'s
    (r[1], age[1]) per tick."""
    out = []
    for k in range(ticks):
        y = np.zeros((network.B, 2, 1))
        y[:, 0, 0] = float(k)
        r, _, age = network.exchange(k, y)
        out.append((r[run, 1, 0], age[run, 1]))
    return out


CHANNELS = [
    (ChannelSpec(delay=3), 0),
    (ChannelSpec(delay=2, jitter=3), 1),
    (ChannelSpec(delay=0, loss="bernoulli", p=0.5), 2),
    (ChannelSpec(loss="gilbert_elliott", p_gb=0.05, p_bg=0.2, loss_bad=1.0), 3),
    (ChannelSpec(delay=3, jitter=4, loss="bernoulli", p=0.3), 4),
]


def test_a_batch_delivers_to_each_run_what_it_would_get_alone():
    graph = Digraph.from_edges(2, [(0, 1)], [2.5])
    batch = Network(
        [FixedTopology(graph)] * len(CHANNELS),
        n_nodes=2,
        m=2,
        channels=[c for c, _ in CHANNELS],
        rngs=[np.random.default_rng(seed) for _, seed in CHANNELS],
    )
    y = np.zeros((len(CHANNELS), 2, 1))
    alone = [net(c, graph, seed) for c, seed in CHANNELS]
    for k in range(300):
        y[:, 0, 0] = np.sin(0.1 * k) + np.arange(len(CHANNELS))
        r, g, age = batch.exchange(k, y)
        for b, one in enumerate(alone):
            r1, g1, age1 = one.exchange(k, y[b : b + 1])
            assert (r[b] == r1[0]).all() and (age[b] == age1[0]).all() and g[b] == g1[0]


def test_constant_delay_uses_the_message_of_k_minus_n_and_initial_history():
    got = feed(net(ChannelSpec(delay=3)), 8)
    # r_1 = b (y_1 - y_0) at stamp k-3, with the history constant (= tick 0) before t = 0
    assert [g[0] for g in got] == [0, 0, 0, 0, -1, -2, -3, -4]
    assert [g[1] for g in got[3:]] == [3] * 5


def test_general_path_equals_ideal_path_without_jitter_or_loss():
    ideal = feed(net(ChannelSpec(delay=2)), 10)
    general = feed(net(ChannelSpec(delay=2, link_delay=np.full((2, 2), 2))), 10)
    assert ideal == general


def test_jitter_bounds_the_age_and_never_goes_back_in_time():
    got = feed(net(ChannelSpec(delay=2, jitter=3), seed=1), 200)
    ages = np.array([g[1] for g in got[10:]])
    assert ages.min() >= 2 and ages.max() <= 5
    stamps = np.array([k - g[1] for k, g in enumerate(got)])
    assert (np.diff(stamps) >= 0).all()  # the newest message is kept
    assert len(set(ages)) > 1


def test_bernoulli_loss_keeps_the_last_message():
    got = feed(net(ChannelSpec(delay=0, loss="bernoulli", p=0.5), seed=2), 400)
    ages = np.array([g[1] for g in got])
    assert 0.4 < (ages > 0).mean() < 0.6  # half the messages lost
    assert (ages[1:] <= ages[:-1] + 1).all()  # age grows by one per lost tick
    assert ages.max() > 3  # older than the (one-tick) history ring: held values matter
    # what is used is the held message itself: r_1 = y_1(s) - y_0(s) = 0 - s, s = k - age
    r = np.array([g[0] for g in got])
    np.testing.assert_array_equal(r, -(np.arange(400) - ages))


def test_total_loss_keeps_the_initial_history():
    got = feed(net(ChannelSpec(delay=1, loss="bernoulli", p=1.0)), 50)
    assert [g[0] for g in got] == [0.0] * 50  # y_0(0) = 0 forever
    assert [g[1] for g in got] == list(range(50))


def test_jitter_values_match_their_stamps():
    got = feed(net(ChannelSpec(delay=3, jitter=4, loss="bernoulli", p=0.3), seed=4), 300)
    r = np.array([g[0] for g in got])
    ages = np.array([g[1] for g in got])
    np.testing.assert_array_equal(r[10:], -(np.arange(10, 300) - ages[10:]))


def test_gilbert_elliott_losses_come_in_bursts():
    ch = ChannelSpec(loss="gilbert_elliott", p_gb=0.05, p_bg=0.2, loss_good=0.0, loss_bad=1.0)
    ages = np.array([g[1] for g in feed(net(ch, seed=3), 4000)])
    lost = ages > 0
    # stationary bad-state share p_gb / (p_gb + p_bg) = 0.2; bursts last ~1/p_bg = 5 ticks
    assert 0.12 < lost.mean() < 0.3
    runs = np.diff(np.flatnonzero(np.diff(np.r_[0, lost.astype(int), 0])))[::2]
    assert runs.mean() > 3


def test_paper64_rule_and_times_rule():
    rule = paper64_rule(0.01)
    assert [rule(k) for k in (0, 49, 50, 99, 100, 150)] == [0, 0, 1, 1, 0, 1]
    tr = times_rule([1.0, 2.5], 0.5)
    assert [tr(k) for k in (0, 1, 2, 4, 5, 9)] == [0, 0, 1, 1, 2, 2]


def test_steps_of_rejects_off_grid_values():
    assert steps_of(0.1, 0.01, "x") == 10
    with pytest.raises(ConfigError, match=r"x: 0\.015 s is not a whole number"):
        steps_of(0.015, 0.01, "x")


def test_proximity_graph_is_symmetric_and_follows_positions():
    topo = ProximityTopology(3, radius=2.0, weight=1.0, virtual=None)
    pos = np.array([[0.0, 0, 0], [1.5, 0, 0], [5.0, 0, 0]])
    _, es = topo.at(0, pos)
    assert np.allclose(es.laplacian, es.laplacian.T)
    assert sorted(zip(es.src.tolist(), es.dst.tolist(), strict=True)) == [(0, 1), (1, 0)]
    pos[2, 0] = 3.0
    _, es = topo.at(1, pos)
    assert es.laplacian[2, 2] == 1.0 and es.laplacian[1, 1] == 2.0


def test_a_batchs_streams_are_each_seeds_children_made_on_first_use():
    from coopsim.batch import Streams

    seeds = [3, 7, 3]
    for which in (0, 1):
        streams = Streams(seeds, which)
        assert len(streams) == 3 and not streams._made
        for b, seed in enumerate(seeds):
            child = np.random.SeedSequence(seed).spawn(2)[which]
            want = np.random.default_rng(child).random(5)
            assert np.array_equal(streams[b].random(5), want)
        assert streams[-1] is streams[2] and streams[0] is not streams[2]
        with pytest.raises(IndexError):
            streams[3]
