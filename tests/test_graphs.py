"""Graph facts on small graphs whose Laplacian spectra are known in closed form."""

from __future__ import annotations

import numpy as np
import pytest

from coopsim.errors import ConfigError
from coopsim.model.graphs import Digraph


def _sorted(z):
    z = np.asarray(z, dtype=complex)
    return z[np.lexsort((np.round(z.imag, 9), np.round(z.real, 9)))]


def _assert_spectrum(graph: Digraph, expected) -> None:
    np.testing.assert_allclose(_sorted(graph.eigenvalues()), _sorted(expected), atol=1e-10)


# --------------------------------------------------------------------- matrices
def test_adjacency_and_laplacian_follow_the_paper_convention():
    # edge (l, j) = (0, 2): agent 0's state reaches agent 2, so B[2, 0] = b_20.
    g = Digraph.from_edges(3, [(0, 2), (1, 2), (2, 1)], weights=[2.0, 3.0, 5.0])
    expected_b = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 5.0], [2.0, 3.0, 0.0]])
    np.testing.assert_array_equal(g.adjacency(), expected_b)
    lap = g.laplacian()
    np.testing.assert_array_equal(np.diag(lap), [0.0, 5.0, 5.0])
    np.testing.assert_allclose(lap @ np.ones(3), 0.0)
    src, dst, w = g.edge_arrays()
    np.testing.assert_array_equal(src, [0, 1, 2])
    np.testing.assert_array_equal(dst, [2, 2, 1])
    np.testing.assert_array_equal(w, [2.0, 3.0, 5.0])


def test_graph_is_immutable_and_compares_by_weights():
    g = Digraph.path(4)
    with pytest.raises(ValueError):
        g.edges[0, 0] = 3
    with pytest.raises(AttributeError):
        g.n_nodes = 7  # type: ignore[misc]
    reordered = Digraph.from_edges(4, g.edges[::-1], 1.0)
    assert reordered == g and hash(reordered) == hash(g)
    assert Digraph.path(4, weight=2.0) != g
    assert Digraph.path(4, directed=True) != g


# --------------------------------------------------------------------- spectra in closed form
@pytest.mark.parametrize("m", [2, 3, 5, 8])
def test_undirected_path_spectrum(m):
    g = Digraph.path(m)
    k = np.arange(m)
    _assert_spectrum(g, 2.0 - 2.0 * np.cos(k * np.pi / m))
    assert g.lambda2() == pytest.approx(2.0 - 2.0 * np.cos(np.pi / m))
    assert g.lambda_max() == pytest.approx(2.0 - 2.0 * np.cos((m - 1) * np.pi / m))
    assert g.is_balanced() and g.eigenvalues_distinct_real()


@pytest.mark.parametrize("m", [3, 4, 7])
def test_undirected_cycle_spectrum(m):
    g = Digraph.cycle(m, weight=1.5)
    k = np.arange(m)
    _assert_spectrum(g, 1.5 * (2.0 - 2.0 * np.cos(2.0 * np.pi * k / m)))
    assert g.lambda2() == pytest.approx(1.5 * (2.0 - 2.0 * np.cos(2.0 * np.pi / m)))
    assert not g.eigenvalues_distinct_real()  # cos(2πk/m) = cos(2π(m-k)/m)


@pytest.mark.parametrize("m", [3, 4, 6])
def test_directed_cycle_spectrum(m):
    g = Digraph.cycle(m, directed=True)
    k = np.arange(m)
    _assert_spectrum(g, 1.0 - np.exp(2j * np.pi * k / m))
    assert g.lambda2() == pytest.approx(1.0 - np.cos(2.0 * np.pi / m))
    assert g.is_balanced() and g.has_spanning_tree()
    assert not g.eigenvalues_distinct_real()
    np.testing.assert_allclose(g.left_eigenvector(), np.full(m, 1.0 / m))


@pytest.mark.parametrize("m", [2, 3, 6])
def test_complete_graph_spectrum(m):
    g = Digraph.complete(m)
    _assert_spectrum(g, [0.0] + [float(m)] * (m - 1))
    assert g.lambda2() == pytest.approx(m) and g.lambda2_sym() == pytest.approx(m)


def test_star_spectra():
    m = 5
    und = Digraph.star(m, center=2)
    _assert_spectrum(und, [0.0, 1.0, 1.0, 1.0, float(m)])
    directed = Digraph.star(m, center=2, directed=True)
    _assert_spectrum(directed, [0.0, 1.0, 1.0, 1.0, 1.0])
    assert directed.has_spanning_tree() and list(directed.roots()) == [2]
    assert not directed.is_balanced()
    np.testing.assert_allclose(directed.left_eigenvector(), np.eye(m)[2], atol=1e-12)


def test_lambda2_sym_of_a_balanced_directed_graph():
    # (L + Lᵀ)/2 of the directed m-cycle is half the undirected cycle Laplacian.
    m = 6
    assert Digraph.cycle(m, directed=True).lambda2_sym() == pytest.approx(
        0.5 * (2.0 - 2.0 * np.cos(2.0 * np.pi / m))
    )


# --------------------------------------------------------------------- left eigenvector
def test_left_eigenvector_of_balanced_graphs_is_uniform():
    for g in (Digraph.path(5), Digraph.cycle(4), Digraph.complete(3)):
        np.testing.assert_allclose(g.left_eigenvector(), np.full(g.n_nodes, 1.0 / g.n_nodes))


def test_left_eigenvector_of_an_unbalanced_graph():
    # L = [[2, -2, 0], [-1, 1, 0], [0, -1, 1]]; wᵀL = 0 gives w = [1/3, 2/3, 0].
    g = Digraph.from_edges(3, [(1, 0), (0, 1), (1, 2)], weights=[2.0, 1.0, 1.0])
    w = g.left_eigenvector()
    np.testing.assert_allclose(w, [1 / 3, 2 / 3, 0.0], atol=1e-12)
    np.testing.assert_allclose(w @ g.laplacian(), 0.0, atol=1e-12)
    assert not g.is_balanced()
    assert g.eigenvalues_distinct_real()
    _assert_spectrum(g, [0.0, 1.0, 3.0])


# --------------------------------------------------------------------- spanning trees
def test_directed_path_has_spanning_tree_rooted_at_zero():
    g = Digraph.path(4, directed=True)
    assert g.has_spanning_tree() and list(g.roots()) == [0]
    np.testing.assert_allclose(g.left_eigenvector(), [1.0, 0.0, 0.0, 0.0], atol=1e-12)


@pytest.mark.parametrize(
    ("n", "edges"),
    [
        (4, [(0, 1), (1, 0), (2, 3), (3, 2)]),  # two disjoint components
        (3, [(0, 1), (2, 1)]),  # two sources: nobody reaches both 0 and 2
        (3, [(0, 1), (1, 0)]),  # node 2 is isolated
    ],
)
def test_graphs_without_spanning_tree(n, edges):
    g = Digraph.from_edges(n, edges)
    assert not g.has_spanning_tree()
    assert g.lambda2() == 0.0
    assert np.sum(np.abs(g.eigenvalues()) < 1e-9) >= 2  # 0 is repeated
    with pytest.raises(ConfigError, match="no spanning tree"):
        g.left_eigenvector()


# --------------------------------------------------------------------- virtual agent
def test_augment_adds_a_virtual_agent_with_no_neighbours():
    base = Digraph.path(3)
    aug = base.augment([0, 2], weight=[2.0, 0.5])
    assert aug.has_virtual and aug.n_nodes == 4 and aug.n_agents == 3
    lap = aug.laplacian()
    np.testing.assert_array_equal(lap[0], 0.0)  # Assumption 2: row 0 of L is zero
    np.testing.assert_array_equal(aug.adjacency()[:, 0], [0.0, 2.0, 0.0, 0.5])
    np.testing.assert_array_equal(lap[1:, 1:], base.laplacian() + np.diag([2.0, 0.0, 0.5]))
    # Block lower triangular: spectrum = {0} ∪ spectrum(L + diag(b_j0)).
    inner = np.linalg.eigvals(base.laplacian() + np.diag([2.0, 0.0, 0.5]))
    _assert_spectrum(aug, np.concatenate([[0.0], inner]))
    assert aug.has_spanning_tree() and list(aug.roots()) == [0]
    np.testing.assert_allclose(aug.left_eigenvector(), [1.0, 0.0, 0.0, 0.0], atol=1e-12)
    assert aug.lambda2() == pytest.approx(np.min(inner.real))
    assert aug.without_virtual() == base


def test_augment_rejects_bad_receivers():
    g = Digraph.path(5)
    with pytest.raises(ConfigError) as err:
        g.augment([0, 7])
    assert str(err.value) == "graph.virtual_edges[1]: node 8 is not an agent; agents are 1..5"
    with pytest.raises(ConfigError, match=r"virtual_edges\[1\]: duplicate edge \(0, 1\)"):
        g.augment([0, 0])
    with pytest.raises(ConfigError, match="already has a virtual agent"):
        g.augment([0]).augment([0])
    with pytest.raises(ConfigError, match="no virtual agent"):
        g.without_virtual()


def test_edges_into_the_virtual_agent_are_rejected():
    with pytest.raises(ConfigError) as err:
        Digraph.from_edges(4, [(0, 1), (2, 0)], has_virtual=True)
    assert err.value.field == "graph.edges[1]"
    assert "virtual agent 0, which receives nothing (Assumption 2)" in str(err.value)


# --------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    ("kwargs", "field", "text"),
    [
        (
            {"n_nodes": 5, "edges": [(0, 1), (1, 2), (2, 3), (6, 1)]},
            "graph.edges[3]",
            "graph.edges[3]: node 7 is not an agent; agents are 1..5",
        ),
        (
            {"n_nodes": 3, "edges": [(0, -1)]},
            "graph.edges[0]",
            "node 0 is not an agent; agents are 1..3",
        ),
        (
            {"n_nodes": 4, "edges": [(4, 1)], "has_virtual": True},
            "graph.edges[0]",
            "node 4 is not an agent; agents are 0..3 (0 is the virtual agent)",
        ),
        ({"n_nodes": 3, "edges": [(1, 1)]}, "graph.edges[0]", "self loop on node 2"),
        ({"n_nodes": 3, "edges": [(0, 1), (0, 1)]}, "graph.edges[1]", "duplicate edge (1, 2)"),
        (
            {"n_nodes": 3, "edges": [(0, 1), (1, 2)], "weights": [1.0, 0.0]},
            "graph.edges[1]",
            "weight must be finite and > 0 (got 0.0)",
        ),
        (
            {"n_nodes": 3, "edges": [(0, 1)], "weights": [1.0, 2.0]},
            "graph.edges",
            "expected one weight or 1 weights",
        ),
        ({"n_nodes": 3, "edges": [(0, 1.5)]}, "graph.edges[0]", "node numbers must be integers"),
        ({"n_nodes": 3, "edges": [(0, 1, 2)]}, "graph.edges", "(sender, receiver) pairs"),
        ({"n_nodes": 0, "edges": []}, "graph.edges", "integer >= 1 (got 0)"),
        (
            {"n_nodes": 3, "edges": [(0, 9)], "field": "comms.switching[2].edges"},
            "comms.switching[2].edges[0]",
            "node 10 is not an agent",
        ),
    ],
)
def test_bad_edges_name_the_field_and_value(kwargs, field, text):
    with pytest.raises(ConfigError) as err:
        Digraph.from_edges(**kwargs)
    assert err.value.field == field
    assert text in str(err.value)


def test_named_families_reject_bad_sizes():
    with pytest.raises(ConfigError, match="at least 3 nodes"):
        Digraph.cycle(2)
    with pytest.raises(ConfigError, match=r"centre must be in 0\.\.3"):
        Digraph.star(4, center=4)


def test_empty_graph_and_single_node():
    g = Digraph.from_edges(3, [])
    assert g.edges.shape == (0, 2) and not g.has_spanning_tree()
    one = Digraph.from_edges(1, [])
    assert one.has_spanning_tree() and one.lambda2() == 0.0
    np.testing.assert_allclose(one.left_eigenvector(), [1.0])


@pytest.mark.parametrize("family", ["path", "cycle", "complete", "star"])
@pytest.mark.parametrize("directed", [None, False, True])
def test_a_named_family_is_memoised_by_every_parameter(family, directed):
    from coopsim.build import agent_graph
    from coopsim.config import GraphSpec

    def spec(**kw):
        return GraphSpec(family=family, directed=directed, **kw)

    def direct(m, w, center=1):
        d = bool(directed)
        if family == "path":
            return Digraph.path(m, d, w)
        if family == "cycle":
            return Digraph.cycle(m, d, w)
        if family == "complete":
            return Digraph.complete(m, w)
        return Digraph.star(m, center - 1, d, w)

    for m, w, center in [(4, 1.0, 1), (4, 2.5, 1), (5, 1.0, 1), (5, 1.0, 3)]:
        kw = {"weights": w} | ({"center": center} if family == "star" else {})
        g = agent_graph(spec(**kw), m, "graph")
        assert g == direct(m, w, center)
        assert np.array_equal(g.edges, direct(m, w, center).edges)
        assert agent_graph(spec(**kw), m, "graph") is g  # the same immutable graph again


def test_runs_with_one_fixed_graph_share_its_topology():
    from coopsim.build import build
    from coopsim.config import load_scenario
    from coopsim.sim.topology import FixedTopology

    path = "scenarios/paper/fig05_delay.yaml"
    a, b = (build(load_scenario(path, [f"comms.delay={d}"])) for d in (0.0, 0.05))
    other = build(load_scenario(path, ["graph.weights=2.0"]))
    assert a.topology is b.topology and other.topology is not a.topology
    for built in (a, other):
        alone = FixedTopology(built.graphs[0])
        for x, y in zip(built.topology.links(), alone.links(), strict=True):
            assert np.array_equal(x, y)
        assert built.topology.graphs == [built.graphs[0]]
