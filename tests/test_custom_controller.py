"""A controller of the user's own goes into the loop through the documented interface."""

from __future__ import annotations

import numpy as np

from coopsim.model.graphs import Digraph
from coopsim.sim.comms import ChannelSpec, FixedTopology, Network
from coopsim.sim.loop import simulate
from coopsim.sim.plants import ChainedAgents, kinematic_chained
from user_laws import DriftConsensus


def test_user_controller_runs_in_the_loop():
    g = Digraph.cycle(4)
    q0 = np.array([[0.0, 1.0, 0.0], [1.0, -1.0, 0.0], [2.0, 0.5, 0.0], [-1.0, 0.0, 0.0]])
    net = Network(
        [FixedTopology(g)],
        n_nodes=4,
        m=4,
        channels=[ChannelSpec()],
        rngs=[np.random.default_rng(0)],
    )
    out = simulate(
        kinematic_chained(q0, 0.01),
        ChainedAgents(),
        DriftConsensus(),
        net,
        steps=2000,
        dt=0.01,
        bound=1e6,
    )
    assert out.status == "completed"
    q = out.record.arrays()["q"]
    assert np.ptp(q[-1, :, 0]) < 1e-8 and np.ptp(q[-1, :, 1]) < 1e-8  # consensus
    # balanced graph: the mean of q1 drifts at exactly 0.5 per second
    assert abs(np.mean(q[-1, :, 0]) - (np.mean(q0[:, 0]) + 10.0)) < 1e-9
