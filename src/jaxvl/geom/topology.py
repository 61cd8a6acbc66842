"""Topology checks: `no_break` neighbour pairs and penalty, `split` component counts.

Conventions. Positions x: (n, 3) in the unit cube. Neighbour pairs are fixed once, at
t = 0, by a ball query (the original DiffVL: K = 10 neighbours within r = 0.029) over the
masked points, on the host with scipy's cKDTree; they come back as a fixed-size array,
pairs: (n k, 2) int32 indices into x (row i k .. i k + k - 1 holds point i's neighbours)
and valid: (n k,) bool, so shapes depend only on (n, k) and the loss is jit-able.

The penalty (DiffVL's `no_break`) is relu(max over valid pairs of |x_i - x_j| - 0.01):
it pulls the currently farthest pair together. With `rest_len` (from `pair_lengths` at
t = 0) the stretch |x_i - x_j| - rest_len replaces the raw length, so an undeformed object
costs 0. The max passes gradient to one pair only; `smooth=True` uses a log-sum-exp soft
max of temperature `temperature` (an upper bound of the max by at most
temperature log P), which spreads the gradient over all nearly-maximal pairs.

`split` is counted with a radius graph: points closer than r are connected, and the
components of that graph are the pieces (scipy csgraph).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components as _cc
from scipy.spatial import cKDTree

NO_BREAK_K = 10
NO_BREAK_RADIUS = 0.029
NO_BREAK_MARGIN = 0.01


def neighbour_pairs(
    x, mask=None, k: int = NO_BREAK_K, r: float = NO_BREAK_RADIUS
) -> tuple[np.ndarray, np.ndarray]:
    """Ball query on the host: up to k nearest other masked points within r of each point.

    Args:
        x: (n, 3) positions (NumPy or JAX; read on the host).
        mask: (n,) bool, the points taking part (None = all).
        k: neighbours per point; r: query radius.

    Returns:
        pairs: (n k, 2) int32 (i, j) indices into x, padded with (i, i);
        valid: (n k,) bool, True for a real pair.
    """
    x = np.asarray(x, np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"x must be (n, 3) positions; got shape {x.shape}")
    n = x.shape[0]
    mask = np.ones(n, bool) if mask is None else np.asarray(mask, bool)
    if mask.shape != (n,):
        raise ValueError(f"mask must have shape ({n},); got {mask.shape}")
    if k < 1 or not r > 0:
        raise ValueError(f"need k >= 1 and r > 0; got k={k!r}, r={r!r}")
    pairs = np.repeat(np.arange(n, dtype=np.int32), k)[:, None].repeat(2, axis=1)
    valid = np.zeros(n * k, bool)
    idx = np.flatnonzero(mask)
    if idx.size < 2:
        return pairs, valid
    kk = min(k + 1, idx.size)
    dist, nb = cKDTree(x[idx]).query(x[idx], k=kk, distance_upper_bound=r)
    dist, nb = dist.reshape(idx.size, kk)[:, 1:], nb.reshape(idx.size, kk)[:, 1:]
    ok = np.isfinite(dist)  # a missing neighbour has distance inf and index idx.size
    rows = (idx[:, None] * k + np.arange(kk - 1)[None, :])[ok]
    pairs[rows, 1] = idx[nb[ok]]
    valid[rows] = True
    return pairs, valid


def pair_lengths(x: jax.Array, pairs: jax.Array) -> jax.Array:
    """Lengths |x_i - x_j| of the pairs: (P,), the rest lengths when x is the t = 0 state."""
    d = x[pairs[:, 0]] - x[pairs[:, 1]]
    sq = jnp.sum(d * d, axis=-1)
    return jnp.where(sq > 0, jnp.sqrt(jnp.where(sq > 0, sq, 1.0)), 0.0)


def _stretch(x, pairs, valid, rest_len):
    length = pair_lengths(x, pairs)
    s = length if rest_len is None else length - rest_len
    return jnp.where(valid, s, -jnp.inf)


def no_break_loss(
    x: jax.Array,
    pairs: jax.Array,
    valid: jax.Array,
    rest_len: jax.Array | None = None,
    margin: float = NO_BREAK_MARGIN,
    smooth: bool = False,
    temperature: float = 1e-3,
) -> jax.Array:
    """DiffVL's no-break penalty relu(max_pairs length - margin), optionally smooth.

    Args:
        x: (n, 3) current positions.
        pairs, valid: from `neighbour_pairs` at t = 0.
        rest_len: (P,) rest lengths (`pair_lengths` at t = 0) or None for raw lengths.
        margin: allowed length (or stretch); 0.01 as in the original.
        smooth: soft max by log-sum-exp instead of the max (static).
        temperature: soft max temperature, same unit as x.

    Returns:
        () the penalty, 0 when no pair is valid.
    """
    s = _stretch(x, pairs, valid, rest_len)
    if smooth:
        # temperature * LSE(s / temperature), with the max taken out so it cannot overflow
        m = jax.lax.stop_gradient(jnp.max(s))
        m = jnp.where(jnp.isfinite(m), m, 0.0)
        top = m + temperature * jnp.log(jnp.sum(jnp.exp((s - m) / temperature)))
        return jnp.where(jnp.any(valid), jax.nn.relu(top - margin), 0.0)
    top = jnp.max(s)
    return jnp.where(jnp.any(valid), jax.nn.relu(top - margin), 0.0)


def is_broken(
    x: jax.Array,
    pairs: jax.Array,
    valid: jax.Array,
    tol: float = 2 * NO_BREAK_RADIUS,
    rest_len: jax.Array | None = None,
) -> jax.Array:
    """Whether any t = 0 neighbour pair is now longer than tol (stretched by tol with rest_len).

    The default tol (twice the ball-query radius) flags a pair of points that were
    neighbours at t = 0 and are now more than two query radii apart, which a plastic
    stretch of the object does not cause but a tear does.

    Returns:
        () bool.
    """
    return jnp.max(_stretch(x, pairs, valid, rest_len)) > tol


def connected_components(x, r: float) -> np.ndarray:
    """Labels of the pieces of a point set: components of the radius-r graph (host).

    Args:
        x: (n, 3) positions (NumPy or JAX).
        r: points closer than r are connected.

    Returns:
        (n,) int labels 0 .. c - 1, one per piece.
    """
    x = np.asarray(x, np.float64)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"x must be (n, 3) positions; got shape {x.shape}")
    if not r > 0:
        raise ValueError(f"r must be > 0; got {r!r}")
    n = x.shape[0]
    if n == 0:
        return np.zeros(0, np.int64)
    ij = cKDTree(x).query_pairs(r, output_type="ndarray")
    graph = coo_matrix((np.ones(len(ij)), (ij[:, 0], ij[:, 1])), shape=(n, n))
    _, labels = _cc(graph, directed=False)
    return labels.astype(np.int64)


def count_components(x, r: float, min_size: int = 1) -> int:
    """Number of pieces with at least min_size points (stray debris below it is not a piece)."""
    labels = connected_components(x, r)
    return int(np.sum(np.bincount(labels) >= min_size)) if labels.size else 0
