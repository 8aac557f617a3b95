"""metrics.series without faults (its transposed fast path) against the plain formulas of
the module docstring, bit for bit: each robot count, with and without a batch axis, long
records (blocks of ticks), non-finite poses, signed zeros and exact agreement."""

import numpy as np
import pytest

from coopsim.analysis import metrics


def plain(q, state, offsets, c) -> dict:
    r = state[..., :2]
    dev = (r - r.mean(axis=-2, keepdims=True)) - (offsets - offsets.mean(axis=-2, keepdims=True))
    th = state[..., 2]
    return {
        "disagreement": np.abs(q - q.mean(axis=-2, keepdims=True)).max(axis=(-1, -2)),
        "formation_error": np.sqrt((dev**2).sum(axis=-1).mean(axis=-1)),
        "heading_spread": th.max(axis=-1) - th.min(axis=-1),
        "limit_error": np.abs(q - c).max(axis=(-1, -2)),
    }


@pytest.mark.parametrize("m", [1, 2, 3, 5, 7, 8, 9, 13])
@pytest.mark.parametrize("lead", [(40,), (40, 3), (3000, 2)])
def test_series_equals_the_plain_formulas(m, lead):
    rng = np.random.default_rng(m * 7 + len(lead))
    state = rng.normal(size=(*lead, m, 3)) * 10.0 ** rng.integers(-3, 5, size=(*lead, m, 1))
    q = rng.normal(size=(*lead, m, 3))
    state.flat[rng.integers(0, state.size, 3)] = [np.nan, np.inf, -np.inf]
    q.flat[rng.integers(0, q.size, 2)] = [np.nan, -np.inf]
    state[-1, ..., :2] = 1e200  # squares overflow: inf
    offsets = rng.normal(size=(*lead[1:], m, 2))
    c = rng.normal(size=(*lead[1:], 1, 3))
    q[1] = -0.0  # agreement on signed zeros, then on a value, then on the limit: zeros
    q[2, ..., 0] = 0.0
    q[3] = q[3, ..., :1, :]
    q[4] = c
    state[5, ..., 2] = -0.0
    with np.errstate(all="ignore"):
        want = plain(q, state, offsets, c)
        got = metrics.series({"q": q, "state": state}, offsets=offsets, c=c)
    assert list(got) == list(want)
    for name, x in want.items():
        assert got[name].tobytes() == x.tobytes(), name
