"""Signed distance functions of rigid primitives, written for one point.

Conventions: a body frame is centred at the body's position; world point p maps to
the body frame as R^T (p - pos). Capsules and cylinders have their axis along the
body's y. Distances are negative inside. Batch with `jax.vmap` at the call site.
Every norm is a safe norm, so gradients are finite everywhere (at the centre of a
sphere the gradient is 0 instead of NaN); away from the medial axis and the surface's
edges the gradient is the outward unit normal. A rounded box has `half` as its outer half
extents and edges rounded with radius `radius` (<= min(half)). Union / intersection /
difference combine distances (exact outside for a union, a bound elsewhere, as usual).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp


def safe_norm(v: jax.Array, axis: int = -1, eps: float = 1e-12) -> jax.Array:
    """Euclidean norm with a finite gradient at 0 (double-where trick)."""
    sq = jnp.sum(v * v, axis=axis)
    safe = jnp.where(sq > eps, sq, 1.0)
    return jnp.where(sq > eps, jnp.sqrt(safe), 0.0)


def euler_to_matrix(rpy: jax.Array) -> jax.Array:
    """XYZ Euler angles (roll about x, pitch about y, yaw about z) -> R = Rz @ Ry @ Rx."""
    cx, cy, cz = jnp.cos(rpy[0]), jnp.cos(rpy[1]), jnp.cos(rpy[2])
    sx, sy, sz = jnp.sin(rpy[0]), jnp.sin(rpy[1]), jnp.sin(rpy[2])
    one, zero = jnp.ones_like(cx), jnp.zeros_like(cx)
    rx = jnp.stack([one, zero, zero, zero, cx, -sx, zero, sx, cx]).reshape(3, 3)
    ry = jnp.stack([cy, zero, sy, zero, one, zero, -sy, zero, cy]).reshape(3, 3)
    rz = jnp.stack([cz, -sz, zero, sz, cz, zero, zero, zero, one]).reshape(3, 3)
    return rz @ ry @ rx


def sdf_box(p: jax.Array, half: jax.Array) -> jax.Array:
    """SDF of an origin-centred box. p: (3,); half: (3,) half extents > 0. Returns ()."""
    q = jnp.abs(p) - half
    return safe_norm(jnp.maximum(q, 0.0)) + jnp.minimum(jnp.max(q), 0.0)


def sdf_sphere(p: jax.Array, r: jax.Array) -> jax.Array:
    """SDF of an origin-centred sphere of radius r."""
    return safe_norm(p) - r


def sdf_capsule(p: jax.Array, r: jax.Array, h: jax.Array) -> jax.Array:
    """SDF of a capsule: segment from (0,-h,0) to (0,h,0), radius r."""
    q = jnp.stack([p[0], p[1] - jnp.clip(p[1], -h, h), p[2]])
    return safe_norm(q) - r


def sdf_cylinder(p: jax.Array, r: jax.Array, h: jax.Array) -> jax.Array:
    """SDF of a capped cylinder along y: radius r, half height h.

    The original code passed (h, r) swapped into this formula; here r is the radius
    and h the half height, as the names say.
    """
    d = jnp.stack([safe_norm(jnp.stack([p[0], p[2]])) - r, jnp.abs(p[1]) - h])
    return jnp.minimum(jnp.max(d), 0.0) + safe_norm(jnp.maximum(d, 0.0))


def to_body_frame(p: jax.Array, pos: jax.Array, rot: jax.Array) -> jax.Array:
    """World point p (3,) -> body frame of a body at pos (3,) with rotation rot (3,3)."""
    return rot.T @ (p - pos)


def sdf_in_frame(sdf_fn, p: jax.Array, pos: jax.Array, rot: jax.Array, *args) -> jax.Array:
    """Evaluate a body-frame SDF at world point p."""
    return sdf_fn(to_body_frame(p, pos, rot), *args)


def sdf_rounded_box(p: jax.Array, half: jax.Array, radius: jax.Array) -> jax.Array:
    """SDF of an origin-centred box of outer half extents `half` (3,), edges rounded by radius."""
    q = jnp.abs(p) - (half - radius)
    return safe_norm(jnp.maximum(q, 0.0)) + jnp.minimum(jnp.max(q), 0.0) - radius


def sdf_union(*d: jax.Array) -> jax.Array:
    """Union of shapes given their distances (same shapes): the elementwise min."""
    return functools.reduce(jnp.minimum, d)


def sdf_intersection(*d: jax.Array) -> jax.Array:
    """Intersection of shapes given their distances: the elementwise max."""
    return functools.reduce(jnp.maximum, d)


def sdf_difference(d_a: jax.Array, d_b: jax.Array) -> jax.Array:
    """Shape a with shape b cut away: max(d_a, -d_b)."""
    return jnp.maximum(d_a, -d_b)


def sdf_smooth_union(d_a: jax.Array, d_b: jax.Array, k: float) -> jax.Array:
    """Smooth union with blend width k > 0 (polynomial smooth min); equals min when |d_a - d_b| >= k."""
    h = jnp.clip(0.5 + 0.5 * (d_b - d_a) / k, 0.0, 1.0)
    return d_b + (d_a - d_b) * h - k * h * (1.0 - h)


SDF_KINDS = {
    "box": sdf_box,
    "sphere": sdf_sphere,
    "capsule": sdf_capsule,
    "cylinder": sdf_cylinder,
    "rounded_box": sdf_rounded_box,
}
