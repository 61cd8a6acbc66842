"""Particle -> grid mass splatting and grid IoU metrics.

Conventions. Positions x: (n, 3) in the unit cube; a grid of n_grid^3 nodes with spacing
dx = 1 / n_grid, node (i, j, k) at (i, j, k) dx (the MPM convention, so the same index as
the simulator's grid). Weights w: (n,) are particle masses; 0 marks a padding slot.

Splatting uses the simulator's quadratic B-spline (MLS-MPM P2G): base = floor(x/dx - 0.5),
fx = x/dx - base in [0.5, 1.5), 1-D weights 0.5 (1.5 - fx)^2, 0.75 - (fx - 1)^2,
0.5 (fx - 0.5)^2 on nodes base, base + 1, base + 2; the 3-D weight of each of the 27 nodes
is the product. Each particle's weights sum to 1, so the grid mass sums to sum(w) while the
stencil stays inside the grid (nodes outside are dropped).

Binarisation (`iou`). A node is occupied when its mass exceeds `threshold` times one
particle's mass (the mean positive weight over both sets), with threshold = 0.5 by
default, and the same rule applies to both sets. The original DiffVL used 1e-8 for the
goal and 1e-5 for the state, i.e. "any mass at all" for the goal, which dilates the goal by
the whole 1.5-cell stencil while the state is dilated less. Why half a particle: in a
filled region of rho particles per cell a node at distance s cells outside the surface
gets rho F(s) particle masses, F(0) = 1/2, F(0.5) = 1/6, F(1) = 1/48, F(1.5) = 0; with
rho ~ 8 a half-particle threshold puts the occupied boundary about 0.75 cells outside the
surface for both sets alike, ignores the thin stencil tails of stray particles, and keeps
thin objects (ropes and mats one or two cells thick) that a density-relative threshold
(say half the interior node mass) would erase.

`soft_iou` relaxes the same rule: soft occupancy o = clip(m / (2 threshold unit), 0, 1),
which crosses 1/2 exactly at the hard threshold, and IoU = sum min(o_a, o_b) /
sum max(o_a, o_b) (weighted Jaccard). It is 1 for identical sets, 0 for disjoint ones,
equal to `iou` wherever occupancies are 0 or 1, and differentiable almost everywhere.
PlasticineLab's soft IoU (grids divided by their max, sum(a b) / sum(a + b - a b)) is not
1 for identical sets (0.27 for a blob in the tests), so it is not used.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

# The 27 stencil offsets, (27, 3), in the order (i, j, k) = ((0,0,0), (0,0,1), ...).
_OFFSETS = np.stack(np.meshgrid(*(np.arange(3),) * 3, indexing="ij"), -1).reshape(27, 3)


def _check(x, w, n_grid, name="x"):
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"{name} must be (n, 3) positions; got shape {x.shape}")
    if w is not None and w.shape != x.shape[:1]:
        raise ValueError(f"weights of {name} must have shape {x.shape[:1]}; got {w.shape}")
    if int(n_grid) != n_grid or n_grid < 3:
        raise ValueError(f"n_grid must be an int >= 3; got {n_grid!r}")


def bspline_weights(x: jax.Array, n_grid: int = 64) -> tuple[jax.Array, jax.Array]:
    """Quadratic B-spline stencil of each particle.

    Args:
        x: (n, 3) positions in the unit cube.
        n_grid: nodes per axis; dx = 1 / n_grid.

    Returns:
        base: (n, 3) int32 index of the stencil's first node per axis;
        w: (n, 3, 3) 1-D weights, w[p, a, o] for axis a and node base[p, a] + o.
    """
    inv_dx = float(n_grid)
    xg = x * inv_dx
    base = jnp.floor(xg - 0.5)
    fx = xg - base
    w = jnp.stack([0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1.0) ** 2, 0.5 * (fx - 0.5) ** 2], -1)
    return base.astype(jnp.int32), w


def splat(x: jax.Array, w: jax.Array | None = None, n_grid: int = 64) -> jax.Array:
    """Mass grid of particles under the quadratic B-spline (MPM P2G of mass).

    Args:
        x: (n, 3) positions in the unit cube.
        w: (n,) particle masses (None = 1 each); 0 marks padding.
        n_grid: nodes per axis (static).

    Returns:
        (n_grid, n_grid, n_grid) node masses, differentiable in x and w. Stencil nodes
        outside the grid are dropped (the simulator keeps particles 3 cells inside).
    """
    x = jnp.asarray(x)
    _check(x, w, n_grid)
    w = jnp.ones(x.shape[:1], x.dtype) if w is None else jnp.asarray(w, x.dtype)
    base, wq = bspline_weights(x, n_grid)
    offs = jnp.asarray(_OFFSETS, jnp.int32)
    idx = base[:, None, :] + offs[None, :, :]  # (n, 27, 3)
    # product of the three 1-D weights for each stencil node: (n, 27)
    w3 = wq[:, 0, offs[:, 0]] * wq[:, 1, offs[:, 1]] * wq[:, 2, offs[:, 2]]
    inside = jnp.all((idx >= 0) & (idx < n_grid), axis=-1)
    flat = (idx[..., 0] * n_grid + idx[..., 1]) * n_grid + idx[..., 2]
    dump = n_grid**3  # one extra segment collects dropped stencil nodes
    flat = jnp.where(inside, flat, dump)
    mass = w[:, None] * w3
    grid = jax.ops.segment_sum(mass.reshape(-1), flat.reshape(-1), num_segments=dump + 1)
    return grid[:dump].reshape(n_grid, n_grid, n_grid)


def _unit_mass(w_a, w_b):
    w = jnp.concatenate([w_a, w_b])
    pos = w > 0
    return jnp.sum(jnp.where(pos, w, 0.0)) / jnp.maximum(jnp.sum(pos), 1)


def occupancy(grid: jax.Array, unit: jax.Array, threshold: float = 0.5) -> jax.Array:
    """Boolean occupancy of a mass grid: mass > threshold * unit (one particle's mass)."""
    return grid > threshold * unit


def iou(
    x_a: jax.Array,
    w_a: jax.Array | None,
    x_b: jax.Array,
    w_b: jax.Array | None,
    n_grid: int = 64,
    threshold: float = 0.5,
) -> jax.Array:
    """3-D IoU of two particle sets on the mass grid, one binarisation rule for both.

    Args:
        x_a: (n, 3) positions of set a; w_a: (n,) masses or None (1 each); 0 = padding.
        x_b: (m, 3) positions of set b; w_b: (m,) as w_a.
        n_grid: nodes per axis (static).
        threshold: a node is occupied when its mass exceeds threshold x one particle's
            mass (the mean positive weight over both sets); see the module docstring.

    Returns:
        () |A and B| / |A or B| over occupied nodes, in [0, 1]; 0 if both are empty.
    """
    x_a, x_b = jnp.asarray(x_a), jnp.asarray(x_b)
    _check(x_a, w_a, n_grid, "x_a")
    _check(x_b, w_b, n_grid, "x_b")
    w_a = jnp.ones(x_a.shape[:1], x_a.dtype) if w_a is None else jnp.asarray(w_a, x_a.dtype)
    w_b = jnp.ones(x_b.shape[:1], x_b.dtype) if w_b is None else jnp.asarray(w_b, x_b.dtype)
    unit = _unit_mass(w_a, w_b)
    occ_a = occupancy(splat(x_a, w_a, n_grid), unit, threshold)
    occ_b = occupancy(splat(x_b, w_b, n_grid), unit, threshold)
    inter = jnp.sum(occ_a & occ_b)
    union = jnp.sum(occ_a | occ_b)
    return jnp.where(union > 0, inter / jnp.maximum(union, 1), 0.0).astype(x_a.dtype)


def soft_iou(
    x_a: jax.Array,
    w_a: jax.Array | None,
    x_b: jax.Array,
    w_b: jax.Array | None,
    n_grid: int = 64,
    threshold: float = 0.5,
) -> jax.Array:
    """Differentiable IoU: weighted Jaccard of soft occupancies (see the module docstring).

    Args: as `iou`.

    Returns:
        () sum min(o_a, o_b) / sum max(o_a, o_b) in [0, 1]; 0 if both are empty.
    """
    x_a, x_b = jnp.asarray(x_a), jnp.asarray(x_b)
    _check(x_a, w_a, n_grid, "x_a")
    _check(x_b, w_b, n_grid, "x_b")
    w_a = jnp.ones(x_a.shape[:1], x_a.dtype) if w_a is None else jnp.asarray(w_a, x_a.dtype)
    w_b = jnp.ones(x_b.shape[:1], x_b.dtype) if w_b is None else jnp.asarray(w_b, x_b.dtype)
    scale = 1.0 / (2.0 * threshold * jax.lax.stop_gradient(_unit_mass(w_a, w_b)))
    o_a = jnp.clip(splat(x_a, w_a, n_grid) * scale, 0.0, 1.0)
    o_b = jnp.clip(splat(x_b, w_b, n_grid) * scale, 0.0, 1.0)
    union = jnp.sum(jnp.maximum(o_a, o_b))
    return jnp.where(union > 0, jnp.sum(jnp.minimum(o_a, o_b)) / jnp.maximum(union, 1e-30), 0.0)
