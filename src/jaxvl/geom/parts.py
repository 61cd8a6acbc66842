"""Part selectors: boolean masks over a point cloud for the DSL's part words.

Conventions (those of the original DiffVL): x runs left -> right, y is up, z runs
front -> back (front = small z). `mask` selects the object the part is taken of; every
statistic (centroid, bounding box) is over the masked points only, and the result is always
a subset of `mask`. Shapes never depend on the data, so everything is jit-able; `which` is
a static string.

Two kinds of part:
- halves, split at the masked centroid: leftpart x < mean, rightpart x > mean,
  frontpart z < mean, backpart z > mean, toppart (= uppart) y > mean, bottompart y < mean;
- ends, the outer `end_fraction` (10 %) of the masked bounding box along one axis:
  leftend x < lo + 0.1 (hi - lo), rightend x > hi - 0.1 (hi - lo), frontend, backend on z,
  topend (= the original's uppersurface) and bottomend on y.
An empty mask gives an empty part.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

# name -> (kind, axis, side): side +1 selects the high side of the axis, -1 the low side
_PARTS = {
    "leftpart": ("half", 0, -1),
    "rightpart": ("half", 0, +1),
    "bottompart": ("half", 1, -1),
    "toppart": ("half", 1, +1),
    "frontpart": ("half", 2, -1),
    "backpart": ("half", 2, +1),
    "leftend": ("end", 0, -1),
    "rightend": ("end", 0, +1),
    "bottomend": ("end", 1, -1),
    "topend": ("end", 1, +1),
    "frontend": ("end", 2, -1),
    "backend": ("end", 2, +1),
}
_ALIASES = {"uppart": "toppart", "uppersurface": "topend"}
PART_NAMES = tuple(sorted(_PARTS)) + tuple(sorted(_ALIASES))


def part_mask(x: jax.Array, mask: jax.Array, which: str, end_fraction: float = 0.1) -> jax.Array:
    """Mask of the named part of the masked points.

    Args:
        x: (n, 3) positions.
        mask: (n,) bool, the object's points.
        which: one of PART_NAMES (static).
        end_fraction: width of an "end" as a fraction of the bounding box (static).

    Returns:
        (n,) bool, a subset of mask.
    """
    name = _ALIASES.get(which, which)
    if name not in _PARTS:
        raise ValueError(f"part {which!r} is unknown; expected one of {sorted(PART_NAMES)}")
    x = jnp.asarray(x)
    mask = jnp.asarray(mask, bool)
    if x.ndim != 2 or x.shape[1] != 3 or mask.shape != x.shape[:1]:
        raise ValueError(f"need x (n, 3) and mask (n,); got x {x.shape}, mask {mask.shape}")
    kind, axis, side = _PARTS[name]
    c = x[:, axis]
    if kind == "half":
        count = jnp.maximum(jnp.sum(mask), 1)
        mean = jnp.sum(jnp.where(mask, c, 0.0)) / count
        inside = c > mean if side > 0 else c < mean
    else:
        lo = jnp.min(jnp.where(mask, c, jnp.inf))
        hi = jnp.max(jnp.where(mask, c, -jnp.inf))
        width = end_fraction * (hi - lo)
        inside = c > hi - width if side > 0 else c < lo + width
    return mask & inside
