"""The stage metrics: the padded, jit-compiled IoU and break check equal the plain kernels,
compile once per padded size, and success follows threshold, no-break and split."""

import dataclasses

import numpy as np
import pytest

from jaxvl import geom
from jaxvl.eval import metrics as M


def _blob(rng, n, centre, half=0.08):
    return (np.asarray(centre, np.float32) + rng.uniform(-half, half, (n, 3))).astype(np.float32)


@pytest.mark.parametrize("n, m", [(1, 1), (255, 256), (257, 700), (1000, 999)])
def test_padded_iou_is_the_plain_iou(n, m):
    # Exact equality: the padding has weight 0, so every node's mass and the unit mass are
    # the same sums as without it (the occupancy counts are integers).
    rng = np.random.default_rng(n)
    x, g = _blob(rng, n, (0.45, 0.3, 0.5)), _blob(rng, m, (0.5, 0.3, 0.5))
    for n_grid in (16, 32):
        want = float(geom.iou(x, None, g, None, n_grid=n_grid))
        assert M.scene_iou(x, g, n_grid) == want
    if n > 100:  # (one particle's mass, spread over 27 nodes, occupies none)
        assert M.scene_iou(x, x, 32) == 1.0


def test_iou_refuses_positions_it_cannot_measure():
    """A NaN splats to no node, so the IoU of a diverged state would read as a plain 0;
    a wrong shape would fail inside a reshape. Both are named instead."""
    rng = np.random.default_rng(0)
    x = _blob(rng, 50, (0.5, 0.3, 0.5))
    bad = x.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="x holds 1 NaN or inf values"):
        M.scene_iou(bad, x, 32)
    with pytest.raises(ValueError, match=r"x_goal must be \(n, 3\) positions, got shape "
                                         r"\(50, 2\)"):
        M.scene_iou(x, x[:, :2], 32)


def test_one_compile_per_padded_size():
    rng = np.random.default_rng(0)
    M._iou_jit.clear_cache()
    for n in (300, 400, 511, 512):  # all pad to 512
        M.scene_iou(_blob(rng, n, (0.5, 0.3, 0.5)), _blob(rng, 1024 - n, (0.5, 0.3, 0.5)), 32)
    assert M._iou_jit._cache_size() == 2  # (512, 1024) and (512, 512)


def test_padded_break_check_is_the_plain_one():
    x0 = np.stack(np.meshgrid(*[np.linspace(0.4, 0.6, 9)] * 3, indexing="ij"), -1)
    x0 = x0.reshape(-1, 3).astype(np.float32)  # spacing 0.025 < the ball-query radius
    mask = np.ones(len(x0), bool)
    stretched = x0 * np.float32([1.2, 1.0, 1.0])  # plastic stretch: no pair grows by 0.058
    torn = x0 + np.where(x0[:, :1] > 0.5, np.float32([0.1, 0, 0]), 0.0).astype(np.float32)
    pairs, valid = geom.neighbour_pairs(x0, mask)
    for x, broken in ((x0, False), (stretched, False), (torn, True)):
        assert bool(geom.is_broken(x, pairs, valid)) is broken
        assert M.object_broken(x0, x, mask) is broken


@dataclasses.dataclass
class Stage:  # the fields of a task's Stage that the metrics read
    threshold: float
    check_no_break: bool = False
    check_split: int | None = None


def test_success_needs_threshold_no_break_and_split():
    rng = np.random.default_rng(2)
    x0 = _blob(rng, 600, (0.5, 0.3, 0.5), half=0.06)
    two = x0 + np.where(x0[:, :1] > 0.5, np.float32([0.15, 0, 0]), 0.0).astype(np.float32)
    ids = np.zeros(len(x0), np.int32)
    m = M.stage_metrics(x0, two, two, ids, Stage(0.9, check_split=2), n_grid=32)
    assert m.iou == 1.0 and m.pieces == 2 and m.success
    m = M.stage_metrics(x0, two, two, ids, Stage(0.9, check_no_break=True), n_grid=32)
    assert m.broken and not m.success
    m = M.stage_metrics(x0, x0, two, ids, Stage(0.9, check_split=2), n_grid=32)
    assert m.pieces == 1 and not m.success and m.initial_iou == m.iou < 0.9


def test_success_is_at_least_the_threshold_and_initial_iou_is_the_start_s():
    """A stage passes at IoU >= threshold (an IoU equal to it passes), and `initial_iou` is
    the start's IoU with the goal, not the end's."""
    rng = np.random.default_rng(5)
    x0 = _blob(rng, 600, (0.45, 0.3, 0.5), half=0.06)
    goal = x0 + np.float32([0.06, 0, 0])
    x_end = x0 + np.float32([0.03, 0, 0])  # half way
    ids = np.zeros(len(x0), np.int32)
    iou_end, iou_start = M.scene_iou(x_end, goal, 32), M.scene_iou(x0, goal, 32)
    assert 0 < iou_start < iou_end < 1
    m = M.stage_metrics(x0, x_end, goal, ids, Stage(iou_end), n_grid=32)
    assert m.iou == iou_end and m.success and m.initial_iou == iou_start
    assert not M.stage_metrics(x0, x_end, goal, ids, Stage(np.nextafter(iou_end, 1.0)),
                               n_grid=32).success
