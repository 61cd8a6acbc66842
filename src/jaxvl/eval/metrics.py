"""Metrics of a solved stage: IoU against the goal key frame, success, no-break, split.

IoU is `jaxvl.geom.iou` over all particles of the scene (the particles of the result
against the particles of the next key frame, one binarisation rule for both). A stage
succeeds when its IoU reaches the stage's threshold and, where the instruction asks
for it, no object broke (`check_no_break`) and the cut object ends in the required
number of pieces (`check_split`).
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import numpy as np

from jaxvl import geom

# Two particles farther apart than this are not neighbours for the split check:
# about 1.5 times the particle spacing of the task set's CPU-scale objects.
SPLIT_RADIUS = 0.03


@dataclasses.dataclass
class StageMetrics:
    iou: float
    initial_iou: float
    success: bool
    broken: bool | None
    pieces: int | None

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def _bucket(n: int) -> int:
    """Padded length for n points: the next power of two, at least 256. The metrics are
    jit-compiled once per bucket rather than once per particle count, which matters when
    a table evaluates every task of the set (each with its own count)."""
    return max(256, 1 << max(int(n) - 1, 0).bit_length())


def _padded(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(bucket, 3) positions and (bucket,) weights: 1 for the points, 0 for the padding,
    which sits at the first point (or the origin) so that it stays inside the grid."""
    x = np.asarray(x, np.float32).reshape(-1, 3)
    n, m = len(x), _bucket(len(x))
    fill = x[:1] if n else np.zeros((1, 3), np.float32)
    xp = np.concatenate([x, np.repeat(fill, m - n, 0)])
    return xp, (np.arange(m) < n).astype(np.float32)


@functools.partial(jax.jit, static_argnames="n_grid")
def _iou_jit(xa, wa, xb, wb, n_grid):
    return geom.iou(xa, wa, xb, wb, n_grid=n_grid)


@functools.partial(jax.jit, static_argnames="tol")
def _broken_jit(x, pairs, valid, tol):
    return geom.is_broken(x, pairs, valid, tol=tol)


def scene_iou(x: np.ndarray, x_goal: np.ndarray, n_grid: int = 64) -> float:
    """IoU of two particle sets on the n_grid^3 mass grid (uniform particle weights).

    Exactly `geom.iou` with unit weights: zero-weight padding adds no mass to any node
    and is left out of the unit mass (tested against the unpadded call)."""
    for name, a in (("x", x), ("x_goal", x_goal)):
        a = np.asarray(a)
        if a.ndim != 2 or a.shape[1] != 3:
            raise ValueError(f"scene_iou: {name} must be (n, 3) positions, got shape {a.shape}")
        if not np.isfinite(a).all():  # a NaN splats nowhere: the IoU would read as a figure
            raise ValueError(f"scene_iou: {name} holds {int((~np.isfinite(a)).sum())} NaN or "
                             "inf values")
    xa, wa = _padded(x)
    xb, wb = _padded(x_goal)
    return float(_iou_jit(xa, wa, xb, wb, n_grid=int(n_grid)))


def object_broken(x0: np.ndarray, x_final: np.ndarray, mask: np.ndarray) -> bool:
    """Whether the masked object broke between x0 and x_final (`geom.is_broken` over the
    t = 0 neighbour pairs), compiled once per padded size."""
    pairs, valid = geom.neighbour_pairs(x0, mask)
    n, k = len(x0), len(pairs) // max(len(x0), 1)
    xp, _ = _padded(x_final)
    m = len(xp)
    # padded pairs join a padding point to itself and are not valid
    pp = np.concatenate([pairs, np.repeat(np.arange(n, m, dtype=np.int32), k)[:, None]
                         .repeat(2, axis=1)]).astype(np.int32)
    vp = np.concatenate([valid, np.zeros((m - n) * k, bool)])
    return bool(_broken_jit(xp, pp, vp, tol=float(2 * geom.NO_BREAK_RADIUS)))


def count_pieces(x: np.ndarray, radius: float = SPLIT_RADIUS) -> int:
    labels = np.asarray(geom.connected_components(np.asarray(x, np.float64), radius))
    return len(np.unique(labels))


def stage_metrics(
    x0: np.ndarray,
    x_final: np.ndarray,
    x_goal: np.ndarray,
    object_ids: np.ndarray,
    stage,
    n_grid: int = 64,
) -> StageMetrics:
    """Metrics of one stage.

    Args:
        x0: (n, 3) positions at the stage's start.
        x_final: (n, 3) positions at its end.
        x_goal: (n, 3) positions of the next key frame.
        object_ids: (n,) object index of each particle.
        stage: the task's `Stage` (threshold, check_no_break, check_split).
    """
    iou = scene_iou(x_final, x_goal, n_grid)
    iou0 = scene_iou(x0, x_goal, n_grid)
    ok = iou >= float(stage.threshold)
    broken = None
    if getattr(stage, "check_no_break", False):
        broken = False
        for oid in np.unique(object_ids):
            broken |= object_broken(x0, x_final, object_ids == oid)
        ok &= not broken
    pieces = None
    want = getattr(stage, "check_split", None)
    if want:
        pieces = count_pieces(x_final)
        ok &= pieces >= int(want)
    return StageMetrics(iou=iou, initial_iou=iou0, success=bool(ok), broken=broken, pieces=pieces)
