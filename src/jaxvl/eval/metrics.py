"""Metrics of a solved stage: IoU against the goal key frame, success, no-break, split.

IoU is `jaxvl.geom.iou` over all particles of the scene (the particles of the result
against the particles of the next key frame, one binarisation rule for both). A stage
succeeds when its IoU reaches the stage's threshold and, where the instruction asks
for it, no object broke (`check_no_break`) and the cut object ends in the required
number of pieces (`check_split`).
"""

from __future__ import annotations

import dataclasses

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


def scene_iou(x: np.ndarray, x_goal: np.ndarray, n_grid: int = 64) -> float:
    """IoU of two particle sets on the n_grid^3 mass grid (uniform particle weights)."""
    x = np.asarray(x, np.float32)
    x_goal = np.asarray(x_goal, np.float32)
    wa = np.ones(len(x), np.float32)
    wb = np.ones(len(x_goal), np.float32)
    return float(geom.iou(x, wa, x_goal, wb, n_grid=n_grid))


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
            m = object_ids == oid
            pairs, valid = geom.neighbour_pairs(x0, m)
            broken |= bool(geom.is_broken(x_final, pairs, valid))
        ok &= not broken
    pieces = None
    want = getattr(stage, "check_split", None)
    if want:
        pieces = count_pieces(x_final)
        ok &= pieces >= int(want)
    return StageMetrics(iou=iou, initial_iou=iou0, success=bool(ok), broken=broken, pieces=pieces)
