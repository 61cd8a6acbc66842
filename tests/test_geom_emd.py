"""Sinkhorn divergence: ott-jax values and gradients, POT exact EMD, finite differences,
invariants (self-divergence 0, positivity, padding), vmap, float32, memory scaling.

Every call is jitted: an eager call re-traces and re-compiles the solver's loops each time.
"""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import ot
import pytest
from jax.test_util import check_grads
from ott.geometry import costs, pointcloud
from ott.solvers import linear
from ott.tools.sinkhorn_divergence import sinkdiv

from jaxvl.geom import emd as E
from jaxvl.geom import sinkhorn_divergence, sinkhorn_potentials

# converged settings: refine at the last eps until the marginal error is below 1e-11
TIGHT = {"tol": 1e-11, "max_iter": 2000}
OTT_SOLVE = {"threshold": 1e-12, "max_iterations": 100_000}


def _clouds(n, m, seed=0, shift=0.1):
    rng = np.random.default_rng(seed)
    x = rng.uniform(0.3, 0.6, (n, 3))
    y = rng.uniform(0.3, 0.6, (m, 3)) + np.array([shift, 0.05, -0.05])
    return x, y


def _lenient(fn):
    """ott-jax broadcasts ranks implicitly: allow that inside ott calls only."""

    def wrapped(*args, **kwargs):
        with jax.numpy_rank_promotion("allow"):
            return fn(*args, **kwargs)

    return wrapped


def _ott_div(x, y, p, blur, a=None, b=None):
    """ott-jax 0.6.0 dense Sinkhorn divergence with our cost convention."""
    kw = {"solve_kwargs": OTT_SOLVE, "a": a, "b": b}
    if p == 1:
        return sinkdiv(x, y, cost_fn=costs.Euclidean(), epsilon=blur, **kw)[0]
    # cost |x-y|^2 / 2 at eps: the same plan as |x-y|^2 at 2 eps, half the value
    return 0.5 * sinkdiv(x, y, cost_fn=costs.SqEuclidean(), epsilon=2 * blur**2, **kw)[0]


@pytest.mark.parametrize("p,blur", [(1, 0.01), (2, 0.05)])
def test_value_and_grad_match_ott(p, blur):
    with jax.enable_x64(True):
        x, y = _clouds(40, 33)
        rng = np.random.default_rng(3)
        wx, wy = rng.uniform(0.2, 1.0, 40), rng.uniform(0.2, 1.0, 33)
        a, b = wx / wx.sum(), wy / wy.sum()
        ours = jax.jit(
            jax.value_and_grad(
                partial(sinkhorn_divergence, p=p, blur=blur, **TIGHT), argnums=(0, 1)
            )
        )
        v, (gx, gy) = ours(x, y, wx, wy)
        # ott's value is read from a plain call: under jax.value_and_grad ott-jax 0.6.0
        # reports a value a few % off for the p = 1 cost (its gradient is right)
        v_ott = _lenient(jax.jit(partial(_ott_div, p=p, blur=blur)))(x, y, a=a, b=b)
        gx_ott, gy_ott = _lenient(
            jax.jit(jax.grad(lambda x, y: _ott_div(x, y, p, blur, a, b), argnums=(0, 1)))
        )(x, y)
        # both solvers converged (marginal error 1e-11 / 1e-12) in float64
        assert abs(float(v) - float(v_ott)) < 1e-9 * max(1.0, abs(float(v_ott)))
        scale = float(jnp.max(jnp.abs(gx_ott)))
        np.testing.assert_allclose(gx, gx_ott, atol=1e-7 * scale)
        np.testing.assert_allclose(gy, gy_ott, atol=1e-7 * scale)


def test_naive_gradient_through_both_potentials_is_twice_too_large():
    """Differentiating each soft-min through both point sets doubles the gradient."""
    with jax.enable_x64(True):
        x, y = _clouds(25, 20, seed=1)
        n, m = len(x), len(y)
        la, lb = jnp.full(n, -np.log(n)), jnp.full(m, -np.log(m))
        a, b = jnp.exp(la), jnp.exp(lb)
        cfg = E._Cfg(1, 0.02, 0.5, 8, None, 1e-12, 2000)
        (f, g, _, _), eps = jax.jit(E._sinkhorn_loop, static_argnums=4)(x, y, la, lb, cfg)
        sm = partial(E._softmin, eps=eps, p=1, block=8)

        def naive_ot(x):  # <a, f(x, y; g)> + <b, g(y, x; f)>, potentials frozen, C through x
            return jnp.sum(a * sm(x, y, lb + g / eps)) + jnp.sum(b * sm(y, x, la + f / eps))

        def envelope_ot(x):  # x enters through its own potential's soft-min only
            return jnp.sum(a * sm(x, y, lb + g / eps))

        g_naive = jax.jit(jax.grad(naive_ot))(x)
        g_env = jax.jit(jax.grad(envelope_ot))(x)
        np.testing.assert_allclose(g_naive, 2 * g_env, rtol=1e-9, atol=1e-12)
        # the envelope gradient of OT_eps(a, b) agrees with ott-jax's (implicit diff.)
        g_ott = _lenient(jax.jit(jax.grad(_ott_reg_ot)))(x, y, 0.02)
        np.testing.assert_allclose(g_env, g_ott, atol=1e-7 * float(jnp.max(jnp.abs(g_ott))))


def _ott_reg_ot(x, y, eps):
    geom = pointcloud.PointCloud(x, y, cost_fn=costs.Euclidean(), epsilon=eps)
    return linear.solve(geom, **OTT_SOLVE).reg_ot_cost


def test_grad_matches_finite_differences_float64():
    with jax.enable_x64(True):
        x, y = _clouds(20, 17, seed=2)
        rng = np.random.default_rng(2)
        wx, wy = rng.uniform(0.5, 1.5, 20), rng.uniform(0.5, 1.5, 17)
        f = jax.jit(partial(sinkhorn_divergence, blur=0.02, **TIGHT))
        grads = jax.jit(jax.grad(f, argnums=(0, 1, 2, 3)))(x, y, wx, wy)
        args = [x, y, wx, wy]
        h = 1e-5
        for i, g in enumerate(grads):
            d = rng.normal(size=args[i].shape)
            up, dn = list(args), list(args)
            up[i] = args[i] + h * d
            dn[i] = args[i] - h * d
            fd = (f(*up) - f(*dn)) / (2 * h)
            # central differences, h = 1e-5: truncation ~h^2 f''' ~ 1e-10 * 1/blur ~ 1e-8 at
            # worst, rounding ~1e-16 / h ~ 1e-11
            assert abs(float(jnp.sum(g * d)) - float(fd)) < 1e-8, (i, float(jnp.sum(g * d)), fd)


def test_check_grads_float64():
    with jax.enable_x64(True):
        x, y = _clouds(6, 5, seed=4)
        for p in (1, 2):
            fn = jax.jit(partial(sinkhorn_divergence, p=p, blur=0.05, **TIGHT))
            # step 1e-6 (check_grads' default 1e-4 has truncation error ~1e-5 here, since
            # f''' ~ 1/blur^2); rounding error ~1e-16 / 1e-6 = 1e-10
            check_grads(fn, (x, y), order=1, modes=("rev",), atol=1e-6, rtol=1e-6, eps=1e-6)


def test_close_to_exact_emd_for_small_blur():
    """Debiased S_eps -> W_1 as eps -> 0; POT's network simplex gives W_1 exactly."""
    with jax.enable_x64(True):
        rng = np.random.default_rng(1)
        n, m = 200, 220
        x = rng.uniform(0.2, 0.5, (n, 3))
        y = rng.normal(0.45, 0.08, (m, 3))
        w1 = ot.emd2(np.full(n, 1 / n), np.full(m, 1 / m), ot.dist(x, y, metric="euclidean"))
        s_fine = float(jax.jit(partial(sinkhorn_divergence, blur=0.001))(x, y))
        s_coarse = float(jax.jit(partial(sinkhorn_divergence, blur=0.005))(x, y))
        # the entropic bias shrinks with blur: measured -0.7 % at 1e-3, -6.4 % at 5e-3 here;
        # 2 % leaves room for other seeds while still failing a wrong cost or a wrong scale
        assert abs(s_fine - w1) < 0.02 * w1
        assert abs(s_fine - w1) < abs(s_coarse - w1)


def test_self_divergence_zero_and_positive_otherwise():
    x, y = _clouds(300, 280, seed=5)
    x = jnp.asarray(x, jnp.float32)
    f = jax.jit(sinkhorn_divergence)
    # x vs x runs the same float ops for the cross and the symmetric potentials
    assert abs(float(f(x, x))) < 1e-6
    for shift in (0.002, 0.02, 0.2):
        assert float(f(x, x + shift)) > 0
    assert float(f(x, jnp.asarray(y[:300], jnp.float32))) > 0


def test_padding_invariance():
    with jax.enable_x64(True):
        x, y = _clouds(50, 40, seed=6)
        rng = np.random.default_rng(6)
        # padding slots anywhere, even far outside (they must not widen the eps schedule)
        xp = np.concatenate([x, rng.uniform(-5, 5, (13, 3))])
        yp = np.concatenate([rng.uniform(-5, 5, (7, 3)), y])
        wx = np.concatenate([np.ones(50), np.zeros(13)])
        wy = np.concatenate([np.zeros(7), np.ones(40)])
        fn = jax.jit(jax.value_and_grad(sinkhorn_divergence, argnums=(0, 1)))
        v, (gx, gy) = fn(x, y, np.ones(50), np.ones(40))
        vp, (gxp, gyp) = fn(xp, yp, wx, wy)
        # only the summation order and the block layout change: float64 round-off
        assert abs(float(v) - float(vp)) < 1e-12
        np.testing.assert_allclose(gxp[:50], gx, atol=1e-12)
        np.testing.assert_allclose(gyp[7:], gy, atol=1e-12)
        assert np.all(gxp[50:] == 0) and np.all(gyp[:7] == 0)


def test_vmap_equals_loop_and_float32_dtype():
    xs = np.stack([_clouds(64, 48, seed=s)[0] for s in range(3)]).astype(np.float32)
    ys = np.stack([_clouds(64, 48, seed=s)[1] for s in range(3)]).astype(np.float32)
    fn = jax.value_and_grad(sinkhorn_divergence)
    vb, gb = jax.jit(jax.vmap(fn))(xs, ys)
    assert vb.dtype == jnp.float32 and gb.dtype == jnp.float32
    one = jax.jit(fn)
    for i in range(3):
        v, g = one(xs[i], ys[i])
        # the batched while loops run to the slowest member: extra refining sweeps move the
        # others by less than tol (1e-3 marginal error) -> ~1e-4 relative in the value
        np.testing.assert_allclose(vb[i], v, rtol=2e-4)
        np.testing.assert_allclose(gb[i], g, atol=2e-3 * float(jnp.abs(g).max()))


def test_potentials():
    with jax.enable_x64(True):
        x, y = _clouds(30, 26, seed=7)
        n, m = len(x), len(y)
        eps = 0.01
        f, g = jax.jit(partial(sinkhorn_potentials, debias=False, **TIGHT))(x, y)
        # dense NumPy check of the optimality (marginal) equations of OT_eps(a, b):
        # f_i = -eps log sum_j b_j exp((g_j - C_ij) / eps), and the same for g
        c = np.linalg.norm(x[:, None, :] - y[None, :, :], axis=-1)
        f_np = -eps * np.log(np.mean(np.exp((np.asarray(g)[None, :] - c) / eps), axis=1))
        g_np = -eps * np.log(np.mean(np.exp((np.asarray(f)[:, None] - c) / eps), axis=0))
        np.testing.assert_allclose(f, f_np, atol=1e-10)  # converged to 1e-11 marginal error
        np.testing.assert_allclose(g, g_np, atol=1e-10)
        # debiased potentials are the first variation of S: its gradient in the weights
        F, G = jax.jit(partial(sinkhorn_potentials, **TIGHT))(x, y)
        gwx, gwy = jax.jit(
            jax.grad(partial(sinkhorn_divergence, **TIGHT), argnums=(2, 3))
        )(x, y, jnp.ones(n), jnp.ones(m))
        # through the normalisation a = w / sum(w): dS/dw = (F - <a, F>) / sum(w)
        np.testing.assert_allclose(gwx, (F - jnp.mean(F)) / n, atol=1e-10)
        np.testing.assert_allclose(gwy, (G - jnp.mean(G)) / m, atol=1e-10)


def test_memory_is_linear_in_points():
    """XLA's own buffer plan: the temporaries of value+grad grow like n, not n^2."""

    def temp_bytes(n):
        x = jax.ShapeDtypeStruct((n, 3), jnp.float32)
        fn = jax.jit(jax.value_and_grad(sinkhorn_divergence, argnums=(0, 1)))
        return fn.lower(x, x).compile().memory_analysis().temp_size_in_bytes

    t4, t8 = temp_bytes(4096), temp_bytes(8192)
    dense = 8192 * 8192 * 4  # one float32 (n, m) matrix at n = m = 8192: 256 MiB
    # a handful of (block = 256, m) float32 temporaries, ~8 MiB each at m = 8192
    assert t8 < dense / 8, t8
    assert t8 < 2.5 * t4, (t4, t8)  # linear growth (2x) plus constants, not the dense 4x


def test_bad_input_errors():
    x = jnp.zeros((5, 3))
    with pytest.raises(ValueError, match="p must be"):
        sinkhorn_divergence(x, x, p=3)
    with pytest.raises(ValueError, match="point clouds"):
        sinkhorn_divergence(x, jnp.zeros((5, 2)))
    with pytest.raises(ValueError, match="wx must have shape"):
        sinkhorn_divergence(x, x, jnp.ones(4))
    with pytest.raises(ValueError, match="blur"):
        sinkhorn_divergence(x, x, blur=0.0)
    # an empty cloud (an object selector that matched no particle) once divided by zero
    with pytest.raises(ValueError, match=r"at least one point each .* got x \(0, 3\)"):
        sinkhorn_divergence(jnp.zeros((0, 3)), x)


def test_a_traced_setting_is_a_clear_error():
    """blur, p, scaling ... fix the compiled loops; a traced blur (a jit argument not
    marked static) failed with JAX's TracerBoolConversionError deep inside. It is now
    refused by name, and the two ways out both work."""
    x, y = (jnp.asarray(c, jnp.float32) for c in _clouds(40, 30, seed=2))
    with pytest.raises(TypeError, match=r"blur is a setting .* static_argnames=\('blur',\)"):
        jax.jit(lambda x, y, blur: sinkhorn_divergence(x, y, blur=blur))(x, y, 0.05)
    with pytest.raises(TypeError, match="scaling is a setting"):
        jax.jit(lambda s: sinkhorn_divergence(x, y, scaling=s))(0.5)
    want = float(sinkhorn_divergence(x, y, blur=0.05))
    static = jax.jit(sinkhorn_divergence, static_argnames=("blur",))
    assert float(static(x, y, blur=0.05)) == pytest.approx(want, rel=1e-6)
    assert float(jax.jit(lambda x, y: sinkhorn_divergence(x, y, blur=0.05))(x, y)) == \
        pytest.approx(want, rel=1e-6)
