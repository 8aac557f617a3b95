"""Weighted communication digraphs and the Laplacian facts the theorems use.

Paper convention (Section II): edge ``(l, j)`` means agent ``l``'s state is available
to agent ``j`` (``l`` sends, ``j`` receives) with weight ``b_jl > 0``. The weight
matrix has ``B[j, l] = b_jl`` and the Laplacian is ``L = D - B`` with
``D_jj = sum_l b_jl``, so ``L @ 1 = 0``.

Nodes are numbered 0..n_nodes-1 in code. When ``has_virtual`` is True node 0 is the
virtual agent of (19) and, by Assumption 2, receives nothing (row 0 of L is zero).

User numbering (what scenario files and error messages use): robots are 1..m and the
virtual agent is 0. So a code index maps to a user number by adding ``user_offset``,
which is 1 for a graph of robots only and 0 for an augmented graph (code node 0 is
the virtual agent 0, code node j is robot j). :meth:`Digraph.from_edges` takes
0-based code edges and names the user's numbers in its messages.
"""

from __future__ import annotations

import functools
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from coopsim.errors import ConfigError

__all__ = ["Digraph"]


def _agents_text(n_nodes: int, has_virtual: bool, user_offset: int) -> str:
    lo, hi = user_offset, n_nodes - 1 + user_offset
    if has_virtual and user_offset == 0:
        return f"agents are 0..{hi} (0 is the virtual agent)"
    return f"agents are {lo}..{hi}"


def _as_weights(weights: float | Sequence[float] | np.ndarray, n_edges: int, field: str):
    w = np.asarray(weights, dtype=float)
    if w.ndim == 0:
        w = np.full(n_edges, float(w))
    if w.shape != (n_edges,):
        raise ConfigError(
            field,
            f"expected one weight or {n_edges} weights (one per edge)",
            value=w.shape,
            hint="give a single number or a list as long as the edge list",
        )
    return w


def _validate(n_nodes, edges, weights, has_virtual, field, user_offset):
    """Coerce and check a graph; returns (n_nodes, edges (E, 2) int, weights (E,))."""
    if isinstance(n_nodes, bool) or not isinstance(n_nodes, int | np.integer) or n_nodes < 1:
        raise ConfigError(field, "the number of nodes must be an integer >= 1", value=n_nodes)
    n_nodes = int(n_nodes)
    if has_virtual and n_nodes < 2:
        raise ConfigError(field, "a graph with a virtual agent needs at least one robot")
    try:
        raw = np.asarray(edges, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(field, "edges must be a list of (sender, receiver) pairs") from None
    if raw.size == 0:
        raw = np.zeros((0, 2))
    if raw.ndim != 2 or raw.shape[1] != 2:
        raise ConfigError(
            field, "edges must be a list of (sender, receiver) pairs", value=np.shape(edges)
        )
    if not np.all(np.isfinite(raw)) or np.any(raw != np.round(raw)):
        bad = int(np.flatnonzero(~np.isfinite(raw).all(1) | (raw != np.round(raw)).any(1))[0])
        raise ConfigError(f"{field}[{bad}]", "node numbers must be integers", value=edges[bad])
    e = raw.astype(np.int64)
    w = _as_weights(weights, len(e), field)
    agents = _agents_text(n_nodes, has_virtual, user_offset)
    seen: dict[tuple[int, int], int] = {}
    for i, (src, dst) in enumerate(e.tolist()):
        where = f"{field}[{i}]"
        pair = (src + user_offset, dst + user_offset)
        for node in (src, dst):
            if not 0 <= node < n_nodes:
                raise ConfigError(where, f"node {node + user_offset} is not an agent; {agents}")
        if src == dst:
            raise ConfigError(where, f"self loop on node {pair[0]}", value=pair)
        if has_virtual and dst == 0:
            raise ConfigError(
                where,
                f"edge {pair} sends to the virtual agent {user_offset}, which receives "
                "nothing (Assumption 2)",
                hint="the virtual agent may only send",
            )
        if (src, dst) in seen:
            raise ConfigError(
                where, f"duplicate edge {pair} (also entry {seen[(src, dst)]})", value=pair
            )
        seen[(src, dst)] = i
        if not (np.isfinite(w[i]) and w[i] > 0):
            raise ConfigError(where, "edge weight must be finite and > 0", value=float(w[i]))
    return n_nodes, e, w


@dataclass(frozen=True, eq=False)
class Digraph:
    """An immutable weighted digraph (see the module docstring for the conventions).

    Construct with :meth:`from_edges` or a named family (:meth:`path`, :meth:`cycle`,
    :meth:`complete`, :meth:`star`). Equality compares node count, ``has_virtual`` and
    the weight matrix (edge order does not matter). Derived matrices are computed on
    demand: graphs are built once per run, not per step.
    """

    n_nodes: int
    edges: np.ndarray  # (E, 2) int: (sender l, receiver j), 0-based code indices
    weights: np.ndarray  # (E,) float > 0: b_jl
    has_virtual: bool = False

    def __post_init__(self):
        n, e, w = _validate(
            self.n_nodes, self.edges, self.weights, self.has_virtual, "Digraph.edges", 0
        )
        e.setflags(write=False)
        w.setflags(write=False)
        object.__setattr__(self, "n_nodes", n)
        object.__setattr__(self, "edges", e)
        object.__setattr__(self, "weights", w)
        object.__setattr__(self, "has_virtual", bool(self.has_virtual))

    # ----------------------------------------------------------------- construction
    @classmethod
    def from_edges(
        cls,
        n_nodes: int,
        edges: Iterable[Sequence[int]],
        weights: float | Sequence[float] = 1.0,
        has_virtual: bool = False,
        field: str = "graph.edges",
        user_offset: int | None = None,
    ) -> Digraph:
        """Build and validate a graph from 0-based (sender, receiver) code indices.

        Raises :class:`ConfigError` naming ``field[i]`` for a node out of range, a self
        loop, a duplicate edge, a weight <= 0 or an edge into the virtual agent.
        Messages show ``node + user_offset``; by default ``user_offset`` is 0 when
        ``has_virtual`` (virtual agent 0, robots 1..m) and 1 otherwise (robots 1..m).
        """
        if user_offset is None:
            user_offset = 0 if has_virtual else 1
        edges = edges if isinstance(edges, np.ndarray) else list(edges)
        n, e, w = _validate(n_nodes, edges, weights, has_virtual, field, user_offset)
        return cls(n, e, w, has_virtual)

    @classmethod
    def path(cls, m: int, directed: bool = False, weight: float = 1.0) -> Digraph:
        """Path 0 - 1 - ... - (m-1); directed: i sends to i+1 (root node 0)."""
        fwd = [(i, i + 1) for i in range(m - 1)]
        bwd = [] if directed else [(i + 1, i) for i in range(m - 1)]
        return cls.from_edges(m, fwd + bwd, weight, field="path")

    @classmethod
    def cycle(cls, m: int, directed: bool = False, weight: float = 1.0) -> Digraph:
        """Cycle on m >= 3 nodes; directed: i sends to (i+1) mod m."""
        if m < 3:
            raise ConfigError("cycle", "a cycle needs at least 3 nodes", value=m)
        fwd = [(i, (i + 1) % m) for i in range(m)]
        bwd = [] if directed else [((i + 1) % m, i) for i in range(m)]
        return cls.from_edges(m, fwd + bwd, weight, field="cycle")

    @classmethod
    def complete(cls, m: int, weight: float = 1.0) -> Digraph:
        """Complete graph: every node sends to every other node."""
        edges = [(i, j) for i in range(m) for j in range(m) if i != j]
        return cls.from_edges(m, edges, weight, field="complete")

    @classmethod
    def star(cls, m: int, center: int = 0, directed: bool = False, weight: float = 1.0):
        """Star on m nodes around ``center``; directed: the centre sends to all others."""
        if not 0 <= center < max(m, 1):
            raise ConfigError("star.center", f"centre must be in 0..{m - 1}", value=center)
        out = [(center, j) for j in range(m) if j != center]
        back = [] if directed else [(j, center) for j in range(m) if j != center]
        return cls.from_edges(m, out + back, weight, field="star")

    def augment(
        self,
        virtual_edges: Iterable[int],
        weight: float | Sequence[float] = 1.0,
        field: str = "graph.virtual_edges",
    ) -> Digraph:
        """Add the virtual agent as node 0 sending to ``virtual_edges`` (Section III).

        ``virtual_edges`` are receivers as 0-based indices of *this* graph; old node i
        becomes node i+1. Node 0 receives nothing (Assumption 2). Messages name robots
        1..m.
        """
        if self.has_virtual:
            raise ConfigError(field, "the graph already has a virtual agent")
        recv = [int(j) for j in virtual_edges]
        for i, j in enumerate(recv):
            if not 0 <= j < self.n_nodes:
                raise ConfigError(
                    f"{field}[{i}]", f"node {j + 1} is not an agent; agents are 1..{self.n_nodes}"
                )
        w = _as_weights(weight, len(recv), field)
        checked = Digraph.from_edges(
            self.n_nodes + 1, [(0, j + 1) for j in recv], w, True, field, user_offset=0
        )
        edges = np.concatenate([checked.edges, self.edges + 1]).reshape(-1, 2)
        return Digraph(self.n_nodes + 1, edges, np.concatenate([w, self.weights]), True)

    def without_virtual(self) -> Digraph:
        """Drop the virtual agent (node 0) and its edges; nodes shift down by one."""
        if not self.has_virtual:
            raise ConfigError("graph", "the graph has no virtual agent to remove")
        keep = (self.edges != 0).all(axis=1)
        return Digraph(self.n_nodes - 1, self.edges[keep] - 1, self.weights[keep], False)

    # ----------------------------------------------------------------- matrices
    @property
    def n_agents(self) -> int:
        """Number of robots (nodes other than the virtual agent)."""
        return self.n_nodes - int(self.has_virtual)

    def edge_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(src, dst, w) copies for vectorised use: ``r[dst] += w * (y[dst] - y[src])``."""
        return self.edges[:, 0].copy(), self.edges[:, 1].copy(), self.weights.copy()

    def adjacency(self) -> np.ndarray:
        """Weight matrix B (n, n) with ``B[j, l] = b_jl`` for edge (l, j)."""
        b = np.zeros((self.n_nodes, self.n_nodes))
        b[self.edges[:, 1], self.edges[:, 0]] = self.weights
        return b

    def laplacian(self) -> np.ndarray:
        """L = D - B with D_jj = sum_l b_jl (in-degree), so ``L @ 1 = 0``."""
        b = self.adjacency()
        return np.diag(b.sum(axis=1)) - b

    # ----------------------------------------------------------------- structure
    def _reachable_from(self, root: int) -> np.ndarray:
        out = [[] for _ in range(self.n_nodes)]
        for src, dst in self.edges.tolist():
            out[src].append(dst)
        seen = np.zeros(self.n_nodes, dtype=bool)
        seen[root] = True
        stack = [root]
        while stack:
            for nxt in out[stack.pop()]:
                if not seen[nxt]:
                    seen[nxt] = True
                    stack.append(nxt)
        return seen

    def roots(self) -> np.ndarray:
        """Nodes from which every node is reachable along edge direction."""
        return _roots(self)

    def has_spanning_tree(self) -> bool:
        """True if some node reaches every other node along edge direction (Assumption 1)."""
        return len(self.roots()) > 0

    def is_balanced(self, rtol: float = 1e-12) -> bool:
        """Weighted in-degree equals out-degree at every node (Assumption 3)."""
        b = self.adjacency()
        d_in, d_out = b.sum(axis=1), b.sum(axis=0)
        scale = max(float(np.abs(self.weights).sum()), 1e-300)
        return bool(np.all(np.abs(d_in - d_out) <= rtol * scale))

    # ----------------------------------------------------------------- spectra
    def eigenvalues(self) -> np.ndarray:
        """Eigenvalues of L (complex), sorted by real part, then imaginary part."""
        return _eigenvalues(self)

    def lambda2(self) -> float:
        """Re(λ2(L)): the smallest real part among the nonzero eigenvalues (Lemma 1).

        With a spanning tree 0 is a simple eigenvalue; the one eigenvalue nearest 0 is
        dropped (no tolerance needed). Without one, 0 is repeated and this is 0.0; a
        single node also gives 0.0.
        """
        lam = self.eigenvalues()
        if self.n_nodes < 2 or not self.has_spanning_tree():
            return 0.0
        rest = np.delete(lam, np.argmin(np.abs(lam)))
        return float(rest.real.min())

    def lambda_max(self) -> float:
        """Largest real part of the eigenvalues of L (λ_m of Theorem 5, eq. (31))."""
        return float(self.eigenvalues().real.max())

    def lambda2_sym(self) -> float:
        """λ2((L + Lᵀ)/2): second smallest eigenvalue of the symmetric part (Theorem 3).

        Meaningful for balanced graphs, where (L + Lᵀ)/2 is a Laplacian with 1 in its
        null space. 0.0 for a single node.
        """
        if self.n_nodes < 2:
            return 0.0
        lap = self.laplacian()
        return float(np.linalg.eigvalsh(0.5 * (lap + lap.T))[1])

    def left_eigenvector(self) -> np.ndarray:
        """w with wᵀL = 0 and wᵀ1 = 1 (Lemma 1; c1 of eq. (9)).

        Raises ConfigError without a spanning tree, where w is not unique. With one, the
        null space of Lᵀ is one-dimensional: w is the right singular vector of Lᵀ for
        the smallest singular value.
        """
        if not self.has_spanning_tree():
            raise ConfigError(
                "graph",
                "the graph has no spanning tree, so the left null vector of L is not unique",
                hint="add edges so one agent reaches every other (Assumption 1)",
            )
        return _left_null(self)

    def eigenvalues_distinct_real(self, tol: float = 1e-9) -> bool:
        """True if the eigenvalues of L are real and distinct (Assumption 4).

        ``tol`` is relative to max(1, |λ|max): imaginary parts and gaps below it count
        as zero.
        """
        lam = self.eigenvalues()
        scale = tol * max(1.0, float(np.abs(lam).max()))
        if np.any(np.abs(lam.imag) > scale):
            return False
        return bool(np.all(np.diff(np.sort(lam.real)) > scale))

    # ----------------------------------------------------------------- dunder
    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Digraph):
            return NotImplemented
        return (
            self.n_nodes == other.n_nodes
            and self.has_virtual == other.has_virtual
            and np.array_equal(self.adjacency(), other.adjacency())
        )

    def __hash__(self) -> int:
        return hash((self.n_nodes, self.has_virtual, self.adjacency().tobytes()))

    def __repr__(self) -> str:
        pairs = ", ".join(f"{s}->{d}" for s, d in self.edges.tolist())
        virt = ", virtual 0" if self.has_virtual else ""
        return f"Digraph(n={self.n_nodes}{virt}, edges=[{pairs}])"


# Graph facts, memoised by the graph's value (Digraph hashes and compares by its weight
# matrix): a sweep builds the same graph for every run, and a batch's theory reports ask
# the same questions of it. Arrays come back read-only.


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@functools.lru_cache(maxsize=1024)
def _roots(g: Digraph) -> np.ndarray:
    return _frozen(
        np.array([r for r in range(g.n_nodes) if g._reachable_from(r).all()], dtype=np.int64)
    )


@functools.lru_cache(maxsize=1024)
def _eigenvalues(g: Digraph) -> np.ndarray:
    lam = np.linalg.eigvals(g.laplacian()).astype(complex)
    return _frozen(lam[np.lexsort((lam.imag, lam.real))])


@functools.lru_cache(maxsize=1024)
def _left_null(g: Digraph) -> np.ndarray:
    _, _, vh = np.linalg.svd(g.laplacian().T)
    w = vh[-1]
    return _frozen(w / w.sum())
