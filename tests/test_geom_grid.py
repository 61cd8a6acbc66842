"""Mass splatting and IoU against plain NumPy references."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from jaxvl.geom import iou, soft_iou, splat


def _splat_np(x, w, n_grid):
    """P2G of mass written as the textbook triple loop."""
    grid = np.zeros((n_grid,) * 3)
    dx = 1.0 / n_grid
    for p in range(len(x)):
        base = np.floor(x[p] / dx - 0.5).astype(int)
        fx = x[p] / dx - base
        wq = [0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1) ** 2, 0.5 * (fx - 0.5) ** 2]
        for i in range(3):
            for j in range(3):
                for k in range(3):
                    node = base + np.array([i, j, k])
                    if np.all(node >= 0) and np.all(node < n_grid):
                        grid[tuple(node)] += w[p] * wq[i][0] * wq[j][1] * wq[k][2]
    return grid


def _iou_np(xa, wa, xb, wb, n_grid, threshold):
    ga, gb = _splat_np(xa, wa, n_grid), _splat_np(xb, wb, n_grid)
    unit = np.concatenate([wa, wb])
    unit = unit[unit > 0].mean()
    oa, ob = ga > threshold * unit, gb > threshold * unit
    return (oa & ob).sum() / (oa | ob).sum()


def _blob(n, centre, half, seed):
    rng = np.random.default_rng(seed)
    return np.asarray(centre) + rng.uniform(-1, 1, (n, 3)) * np.asarray(half)


def test_splat_matches_numpy_loop():
    with jax.enable_x64(True):
        rng = np.random.default_rng(0)
        x = rng.uniform(0.0, 1.0, (60, 3))  # some stencils cross the grid's edge
        w = rng.uniform(0.5, 2.0, 60)
        ours = np.asarray(jax.jit(splat, static_argnums=2)(x, w, 16))
        np.testing.assert_allclose(ours, _splat_np(x, w, 16), atol=1e-13)  # float64 sums


def test_splat_conserves_mass_and_differentiates():
    rng = np.random.default_rng(1)
    x = jnp.asarray(rng.uniform(0.2, 0.8, (200, 3)), jnp.float32)
    w = jnp.asarray(rng.uniform(0.5, 2.0, 200), jnp.float32)
    g = splat(x, w, 32)
    assert g.shape == (32, 32, 32)
    # B-spline weights sum to 1 per particle: mass kept to float32 summation error
    assert abs(float(g.sum()) - float(w.sum())) < 1e-4 * float(w.sum())
    with jax.enable_x64(True):
        xs = jnp.asarray(rng.uniform(0.3, 0.7, (5, 3)))
        ws = jnp.asarray(rng.uniform(0.5, 2.0, 5))
        probe = jnp.asarray(rng.normal(size=(16, 16, 16)))
        # piecewise quadratic in x, smooth away from cell borders (random points miss them)
        check_grads(jax.jit(lambda x, w: jnp.sum(probe * splat(x, w, 16))), (xs, ws), order=1,
                    modes=("rev",), atol=1e-6, rtol=1e-6, eps=1e-6)


def test_iou_matches_numpy_reference():
    xa = _blob(400, [0.45, 0.5, 0.5], [0.15, 0.1, 0.1], 2)
    xb = _blob(300, [0.55, 0.5, 0.5], [0.1, 0.1, 0.15], 3)
    wa, wb = np.full(400, 2.0), np.full(300, 2.0)
    for thr in (0.1, 0.5, 1.0):
        ours = float(iou(xa, wa, xb, wb, n_grid=16, threshold=thr))
        ref = _iou_np(xa, wa, xb, wb, 16, thr)
        # float32 grid vs float64 reference: a node within 1e-6 of the threshold could flip;
        # none does for this data, so equal to float32 round-off of the ratio
        assert abs(ours - ref) < 1e-6, (thr, ours, ref)


def test_iou_defaults_and_unequal_weights_match_the_reference():
    """The default threshold (0.5 of one particle's mass: ANCHORS.md), behind every
    reported IoU and success, and the unit mass taken over both sets' particles: masses
    1 (400 of them) and 3 (300) give a unit of 1300 / 700, which one set's alone is not."""
    xa = _blob(400, [0.45, 0.5, 0.5], [0.15, 0.1, 0.1], 12)
    xb = _blob(300, [0.55, 0.5, 0.5], [0.1, 0.1, 0.15], 13)
    one, three = np.ones(400), np.full(300, 3.0)
    ref = _iou_np(xa, one, xb, three, 16, 0.5)
    assert abs(float(iou(xa, one, xb, three, n_grid=16)) - ref) < 1e-6  # as above
    assert abs(float(iou(xa, None, xb, None, n_grid=16))
               - _iou_np(xa, one, xb, np.ones(300), 16, 0.5)) < 1e-6
    # The data tells the rules apart: another threshold, or a unit from set a alone.
    assert abs(_iou_np(xa, one, xb, three, 16, 0.25) - ref) > 0.01
    ga, gb = _splat_np(xa, one, 16), _splat_np(xb, three, 16)
    oa, ob = ga > 0.5, gb > 0.5
    assert abs((oa & ob).sum() / (oa | ob).sum() - ref) > 0.01


def test_iou_identity_disjoint_and_padding():
    xa = _blob(300, [0.3, 0.5, 0.5], [0.1, 0.1, 0.1], 4)
    xb = _blob(300, [0.75, 0.5, 0.5], [0.1, 0.1, 0.1], 5)
    f = jax.jit(iou, static_argnums=4)
    assert float(f(xa, None, xa, None, 32)) == 1.0
    assert float(f(xa, None, xb, None, 32)) == 0.0
    # padding slots (weight 0) anywhere change nothing
    xp = np.concatenate([xa, np.full((50, 3), 0.75)])
    wp = np.concatenate([np.ones(300), np.zeros(50)])
    assert float(f(xp, wp, xa, None, 32)) == 1.0


def test_one_rule_for_both_sets():
    """Swapping the roles of state and goal gives the same IoU (no goal dilation)."""
    xa = _blob(300, [0.45, 0.5, 0.5], [0.12, 0.1, 0.1], 6)
    xb = _blob(250, [0.5, 0.48, 0.5], [0.1, 0.12, 0.1], 7)
    assert float(iou(xa, None, xb, None, 32)) == float(iou(xb, None, xa, None, 32))


def test_soft_iou():
    xa = _blob(300, [0.4, 0.5, 0.5], [0.1, 0.1, 0.1], 8)
    xb = _blob(300, [0.45, 0.5, 0.5], [0.1, 0.1, 0.1], 9)
    xc = _blob(300, [0.8, 0.5, 0.5], [0.05, 0.05, 0.05], 10)
    f = jax.jit(soft_iou, static_argnums=4)
    assert float(f(xa, None, xa, None, 32)) == 1.0
    assert float(f(xa, None, xc, None, 32)) == 0.0
    s = float(f(xa, None, xb, None, 32))
    assert 0.0 < s < 1.0
    # NumPy reference: clipped occupancy m / (2 * 0.5 * unit), weighted Jaccard
    a = np.clip(_splat_np(xa, np.ones(300), 32), 0, 1)
    b = np.clip(_splat_np(xb, np.ones(300), 32), 0, 1)
    assert abs(s - np.minimum(a, b).sum() / np.maximum(a, b).sum()) < 1e-5  # float32 sums
    # a relaxation of iou: close to it (only partly occupied boundary nodes differ)
    assert abs(s - float(iou(xa, None, xb, None, 32))) < 0.15
    g = jax.grad(lambda x: soft_iou(x, None, xb, None, 32))(jnp.asarray(xa, jnp.float32))
    assert np.all(np.isfinite(g)) and float(jnp.abs(g).max()) > 0


def test_bad_input():
    with pytest.raises(ValueError, match="n, 3"):
        splat(jnp.zeros((4, 2)), None, 16)
    with pytest.raises(ValueError, match="weights"):
        splat(jnp.zeros((4, 3)), jnp.ones(3), 16)
