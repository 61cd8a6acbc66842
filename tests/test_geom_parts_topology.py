"""Part selectors, no-break pairs and penalty, connected components."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxvl.geom import (
    PART_NAMES,
    connected_components,
    count_components,
    is_broken,
    neighbour_pairs,
    no_break_loss,
    pair_lengths,
    part_mask,
)


def _part_np(x, mask, which):
    """Reference written from the definitions, one name at a time."""
    xm = x[mask]
    c, lo, hi = xm.mean(0), xm.min(0), xm.max(0)
    w = 0.1 * (hi - lo)
    X, Y, Z = x[:, 0], x[:, 1], x[:, 2]
    cond = {
        "leftpart": X < c[0], "rightpart": X > c[0],
        "frontpart": Z < c[2], "backpart": Z > c[2],
        "toppart": Y > c[1], "uppart": Y > c[1], "bottompart": Y < c[1],
        "leftend": X < lo[0] + w[0], "rightend": X > hi[0] - w[0],
        "frontend": Z < lo[2] + w[2], "backend": Z > hi[2] - w[2],
        "topend": Y > hi[1] - w[1], "uppersurface": Y > hi[1] - w[1],
        "bottomend": Y < lo[1] + w[1],
    }[which]
    return mask & cond


def test_part_masks_match_reference_and_jit():
    rng = np.random.default_rng(0)
    x = rng.uniform(0.1, 0.9, (500, 3)).astype(np.float32)
    mask = rng.uniform(size=500) < 0.6
    assert len(PART_NAMES) == 14
    for which in PART_NAMES:
        ours = np.asarray(jax.jit(part_mask, static_argnums=2)(x, mask, which))
        np.testing.assert_array_equal(ours, _part_np(x, mask, which), err_msg=which)
        assert not np.any(ours & ~mask)
        assert 0 < ours.sum() < mask.sum()
    # ends are 10 % of the box: on uniform data about 10 % of the object
    frac = part_mask(x, mask, "leftend").sum() / mask.sum()
    assert 0.05 < float(frac) < 0.15


def test_part_mask_errors_and_empty():
    x = jnp.zeros((4, 3))
    with pytest.raises(ValueError, match="unknown"):
        part_mask(x, jnp.ones(4, bool), "leftside")
    assert not np.any(part_mask(x, jnp.zeros(4, bool), "leftpart"))
    assert not np.any(part_mask(x, jnp.zeros(4, bool), "topend"))


def _rope(n=200, length=0.3, seed=0):
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0, length, n))
    return np.stack([0.3 + t, 0.1 + rng.uniform(0, 0.02, n), 0.5 + rng.uniform(0, 0.02, n)], 1)


def test_neighbour_pairs_match_brute_force():
    x = _rope()
    mask = np.ones(len(x), bool)
    mask[::7] = False
    k, r = 10, 0.029
    pairs, valid = neighbour_pairs(x, mask, k=k, r=r)
    assert pairs.shape == (len(x) * k, 2) and valid.shape == (len(x) * k,)
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    for i in range(len(x)):
        got = set(pairs[i * k:(i + 1) * k][valid[i * k:(i + 1) * k], 1])
        if not mask[i]:
            assert not got
            continue
        cand = [j for j in np.argsort(d[i]) if j != i and mask[j] and d[i, j] <= r][:k]
        assert got == set(cand), i
    assert np.all(pairs[valid, 0] != pairs[valid, 1])


def test_no_break_loss_and_is_broken():
    x0 = _rope()
    pairs, valid = neighbour_pairs(x0, None)
    lengths = np.linalg.norm(x0[pairs[:, 0]] - x0[pairs[:, 1]], axis=1)
    f = jax.jit(no_break_loss)
    # the original's penalty: relu(max length - 0.01) on raw lengths
    expect = max(lengths[valid].max() - 0.01, 0.0)
    assert abs(float(f(x0, pairs, valid)) - expect) < 1e-6  # float32
    rest = pair_lengths(jnp.asarray(x0), pairs)
    assert float(no_break_loss(x0, pairs, valid, rest)) == 0.0  # undeformed: no stretch
    # tear: move the right half of the rope 0.1 to the right
    xt = x0.copy()
    xt[x0[:, 0] > 0.45, 0] += 0.1
    assert float(no_break_loss(xt, pairs, valid, rest)) > 0.08
    assert bool(is_broken(xt, pairs, valid))
    assert not bool(is_broken(x0, pairs, valid))
    # a uniform 20 % stretch along the rope is a deformation, not a break
    xs = x0.copy()
    xs[:, 0] = 0.3 + 1.2 * (x0[:, 0] - 0.3)
    assert not bool(is_broken(xs, pairs, valid))


def test_smooth_no_break_bounds_and_gradients():
    x0 = _rope()
    pairs, valid = neighbour_pairs(x0, None)
    xt = x0.copy()
    xt[x0[:, 0] > 0.45, 0] += 0.05
    rest = pair_lengths(jnp.asarray(x0), pairs)
    hard = float(no_break_loss(xt, pairs, valid, rest))
    t = 1e-3
    soft = float(no_break_loss(xt, pairs, valid, rest, smooth=True, temperature=t))
    # log-sum-exp soft max: max <= soft <= max + t log(#valid)
    assert hard - 1e-6 <= soft <= hard + t * np.log(valid.sum()) + 1e-6
    gh = jax.grad(lambda x: no_break_loss(x, pairs, valid, rest))(jnp.asarray(xt))
    gs = jax.grad(lambda x: no_break_loss(x, pairs, valid, rest, smooth=True))(jnp.asarray(xt))
    assert np.all(np.isfinite(gh)) and np.all(np.isfinite(gs))
    # the hard max moves one pair (2 points); the soft max spreads over all torn pairs
    assert (np.abs(gh).sum(1) > 0).sum() == 2
    assert (np.abs(gs).sum(1) > 1e-6).sum() > 2


def _components_np(x, r):
    """Reference: flood fill on the dense distance matrix."""
    d = np.linalg.norm(x[:, None] - x[None], axis=-1) < r
    labels = -np.ones(len(x), int)
    c = 0
    for s in range(len(x)):
        if labels[s] >= 0:
            continue
        stack = [s]
        labels[s] = c
        while stack:
            i = stack.pop()
            for j in np.flatnonzero(d[i] & (labels < 0)):
                labels[j] = c
                stack.append(j)
        c += 1
    return labels


def test_connected_components():
    a = _rope(150, seed=1)
    b = _rope(100, seed=2) + np.array([0.0, 0.3, 0.0])
    c = np.array([[0.9, 0.9, 0.9]])
    x = np.concatenate([a, b, c])
    labels = connected_components(x, 0.03)
    ref = _components_np(x, 0.03)
    # same partition up to renaming of labels
    pairs = set(zip(labels.tolist(), ref.tolist()))
    assert len(pairs) == len(set(labels.tolist())) == len(set(ref.tolist())) == 3
    assert count_components(x, 0.03) == 3
    assert count_components(x, 0.03, min_size=2) == 2
    assert count_components(a, 0.03) == 1
    assert list(itertools.islice(np.bincount(labels), 3)) == [150, 100, 1]
