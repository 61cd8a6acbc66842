"""Debiased Sinkhorn divergence ("EMD") between weighted point clouds, O(n + m) memory.

Conventions. Clouds are x: (n, d) and y: (m, d) with non-negative weights wx: (n,),
wy: (m,); the weights are normalised to sum 1 (a = wx / sum wx, b = wy / sum wy), and a
weight of exactly 0 marks a padding slot that takes no part in anything, so clouds of
different real sizes share one fixed shape under `jit`. The ground cost is
C(x, y) = |x - y| for p = 1 (DiffVL's `similar`) or |x - y|^2 / 2 for p = 2, and the
entropic blur is eps = blur^p, all as in geomloss' `SamplesLoss("sinkhorn")`.

What is computed. With OT_eps(a, b) = min_P <P, C> + eps KL(P | a x b),

    S(a, b) = OT_eps(a, b) - (OT_eps(a, a) + OT_eps(b, b)) / 2,

the debiased Sinkhorn divergence: S(a, a) = 0 and S > 0 otherwise. Four dual potentials
are needed: f_ba, g_ab for the cross problem and f_aa, g_bb for the symmetric ones.
- Cross pair: epsilon-scaling as in geomloss, eps from diameter^p down to blur^p by a
  factor scaling^p, one log-domain Gauss-Seidel sweep per value (~10 sweeps at the
  defaults instead of the hundreds a fixed small eps needs). That alone leaves the value a
  few % off at blur 0.01 (more when the clouds overlap), so over-relaxed sweeps at blur^p
  follow until the L1 marginal error is below `tol` (typically 8 - 20 sweeps).
- Symmetric pairs: averaged updates f <- (f + T f) / 2 (plain ones oscillate), which
  converge in a handful of sweeps even from a cold start at blur^p, so they skip the
  annealing.
- A last, plain "extrapolation" update of all four, as geomloss does, whose soft-min pass
  also yields the gradient.

Memory. Every soft-min f_i = -eps log sum_j b_j exp((g_j - C_ij) / eps) is evaluated over
row blocks of `block` points (`lax.map`), so the largest temporary is (block, m), never
(n, m): memory is O(block * max(n, m)) = O(n + m) for a fixed block.

Gradient. By the envelope theorem, at converged potentials the derivative of OT_eps is
that of the dual objective with the potentials held fixed. So the backward pass runs no
Sinkhorn iterations: it reuses the final soft-min pass, which, besides the potentials,
accumulates G_i = sum_j P_ij grad_x C(x_i, y_j) with P the row-softmax of that soft-min
(a_i P_ij is the transport plan). Then dS/dx_i = a_i (G^xy_i - G^xx_i), likewise for y,
and dS/da = f_ba - f_aa, dS/db = g_ab - g_bb. Each potential is differentiated through
its own point set only (one argument of C): differentiating every soft-min through both
of its arguments, the naive way, doubles the gradient.
"""

from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

_LOG_ZERO = -1e30  # log-weight of an absent point: exp underflows to exactly 0, no inf - inf
_D2_TINY = 1e-20  # squared distances below this count as 0 for the p = 1 gradient
_OVER_RELAX = 1.5  # relaxation of the refining cross updates; in (1, 2), 1.3 - 1.6 fastest here


class _Cfg(NamedTuple):
    """Static settings of one divergence; hashable, so it can be a nondiff argument."""

    p: int
    blur: float
    scaling: float
    block: int
    diameter: float | None
    tol: float
    max_iter: int


def _check_inputs(x, y, wx, wy, p, blur, scaling, block, diameter):
    if x.ndim != 2 or y.ndim != 2 or x.shape[1] != y.shape[1]:
        raise ValueError(
            f"x and y must be (n, d) and (m, d) point clouds; got x {x.shape}, y {y.shape}"
        )
    if x.shape[0] == 0 or y.shape[0] == 0:
        raise ValueError(f"x and y must hold at least one point each (a distance to an empty "
                         f"set is undefined); got x {x.shape}, y {y.shape}")
    for name, w, pts in (("wx", wx, x), ("wy", wy, y)):
        if w is not None and w.shape != pts.shape[:1]:
            raise ValueError(f"{name} must have shape {pts.shape[:1]}; got {w.shape}")
    if p not in (1, 2):
        raise ValueError(f"p must be 1 (cost |x-y|) or 2 (cost |x-y|^2/2); got {p!r}")
    if not blur > 0:
        raise ValueError(f"blur must be > 0; got {blur!r}")
    if not 0 < scaling < 1:
        raise ValueError(f"scaling must be in (0, 1); got {scaling!r}")
    if int(block) != block or block < 1:
        raise ValueError(f"block must be a positive int; got {block!r}")
    if diameter is not None and not diameter > 0:
        raise ValueError(f"diameter must be > 0 or None; got {diameter!r}")


def _normalise(w, n, dtype):
    if w is None:
        return jnp.full((n,), 1.0 / n, dtype)
    w = jnp.asarray(w, dtype)
    return w / jnp.sum(w)


def _log_weights(a):
    return jnp.where(a > 0, jnp.log(jnp.where(a > 0, a, 1.0)), _LOG_ZERO)


def _pairwise(xb, y, p):
    """Cost block C (B, m) and squared distances d2 (B, m) of rows xb (B, d) against y."""
    d2 = jnp.zeros((xb.shape[0], y.shape[0]), xb.dtype)
    for k in range(xb.shape[1]):
        diff = xb[:, k : k + 1] - y[None, :, k]
        d2 = d2 + diff * diff
    cost = jnp.sqrt(d2) if p == 1 else 0.5 * d2
    return cost, d2


def _softmin(x, y, h, eps, p, block, with_grad=False):
    """Blocked soft-min f_i = -eps LSE_j(h_j - C(x_i, y_j) / eps), optionally with G.

    Args:
        x: (n, d) rows; y: (m, d) columns; h: (m,) column log-weights (log b + g / eps).
        eps: () temperature; p, block: static.
        with_grad: also return G: (n, d), G_i = sum_j P_ij grad_{x_i} C(x_i, y_j) with
            P the row-softmax of the same exponent (rows of P sum to 1).

    Returns:
        f: (n,), and G: (n, d) when `with_grad`.
    """
    n, d = x.shape
    block = min(block, n)
    nb = -(-n // block)
    xp = jnp.concatenate([x, jnp.zeros((nb * block - n, d), x.dtype)]) if nb * block > n else x
    inv_eps = 1.0 / eps

    def one_block(xb):
        cost, d2 = _pairwise(xb, y, p)
        s = h[None, :] - cost * inv_eps
        mx = jnp.max(s, axis=1)
        e = jnp.exp(s - mx[:, None])
        z = jnp.sum(e, axis=1)
        f = -eps * (mx + jnp.log(z))
        if not with_grad:
            return f
        if p == 1:
            # grad_x |x - y| = (x - y) / |x - y|; 0 at x = y (the subgradient a safe norm takes)
            big = d2 > _D2_TINY
            e = jnp.where(big, e * jax.lax.rsqrt(jnp.where(big, d2, 1.0)), 0.0)
        wsum = jnp.sum(e, axis=1)
        g = (xb * wsum[:, None] - e @ y) / z[:, None]
        return f, g

    out = jax.lax.map(one_block, xp.reshape(nb, block, d))
    if not with_grad:
        return out.reshape(-1)[:n]
    f, g = out
    return f.reshape(-1)[:n], g.reshape(-1, d)[:n]


def _diameter(x, y, a, b, cfg):
    if cfg.diameter is not None:
        return jnp.asarray(cfg.diameter, x.dtype)
    pts = jnp.concatenate([x, y])
    valid = jnp.concatenate([a > 0, b > 0])[:, None]
    lo = jnp.min(jnp.where(valid, pts, jnp.inf), axis=0)
    hi = jnp.max(jnp.where(valid, pts, -jnp.inf), axis=0)
    return jnp.sqrt(jnp.sum((hi - lo) ** 2))


def _sinkhorn_loop(x, y, la, lb, cfg):
    """Potentials (f_ba, g_ab, f_aa, g_bb) at eps = blur^p, before the extrapolation step."""
    p, block = cfg.p, cfg.block
    dtype = x.dtype
    a, b = jnp.exp(la), jnp.exp(lb)
    diam = jnp.maximum(_diameter(x, y, a, b, cfg), cfg.blur)
    # geomloss' schedule: [diam^p] + [diam^p s^(pk) while > blur^p] + [blur^p]
    log_ratio = jnp.log(diam) - math.log(cfg.blur)
    n_anneal = jnp.ceil(log_ratio / -math.log(cfg.scaling)).astype(jnp.int32)
    eps = jnp.asarray(cfg.blur**p, dtype)

    def eps_at(k):
        e = diam**p * jnp.asarray(cfg.scaling, dtype) ** (p * k.astype(dtype))
        return jnp.where(k < n_anneal, e, eps)

    sm = partial(_softmin, p=p, block=block)
    w = _OVER_RELAX

    def anneal(k, fg):  # one Gauss-Seidel sweep per eps value
        f, g = fg
        e = eps_at(k)
        f = sm(x, y, lb + g / e, e)
        return f, sm(y, x, la + f / e, e)

    def refine_cross(state):
        k, _, f, g = state
        t_f = sm(x, y, lb + g / eps, eps)
        f_new = (1 - w) * f + w * t_f
        t_g = sm(y, x, la + f_new / eps, eps)
        err = (jnp.sum(a * jnp.abs(t_f - f)) + jnp.sum(b * jnp.abs(t_g - g))) / eps
        return k + 1, err, f_new, (1 - w) * g + w * t_g

    def refine_self(state):
        k, _, f, g = state
        t_f = sm(x, x, la + f / eps, eps)
        t_g = sm(y, y, lb + g / eps, eps)
        err = (jnp.sum(a * jnp.abs(t_f - f)) + jnp.sum(b * jnp.abs(t_g - g))) / eps
        return k + 1, err, 0.5 * (f + t_f), 0.5 * (g + t_g)

    def keep_going(state):
        return (state[0] < cfg.max_iter) & (state[1] > cfg.tol)

    zero, inf = jnp.asarray(0, jnp.int32), jnp.asarray(jnp.inf, dtype)
    # Cross pair: epsilon-scaling from diam^p down to blur^p, one sweep per value (a few %
    # off at the end, more when the clouds overlap), then over-relaxed Gauss-Seidel sweeps at
    # blur^p until the marginal error is below tol (far fewer sweeps than plain ones).
    eps0 = diam**p
    f0 = sm(x, y, lb, eps0)
    f_ba, g_ab = jax.lax.fori_loop(0, n_anneal + 1, anneal, (f0, sm(y, x, la + f0 / eps0, eps0)))
    _, _, f_ba, g_ab = jax.lax.while_loop(keep_going, refine_cross, (zero, inf, f_ba, g_ab))
    # Symmetric pair: averaged updates (plain ones oscillate) converge in a handful of sweeps
    # even from a cold start at blur^p, so they skip the annealing.
    f_aa, g_bb = sm(x, x, la, eps), sm(y, y, lb, eps)
    _, _, f_aa, g_bb = jax.lax.while_loop(keep_going, refine_self, (zero, inf, f_aa, g_bb))
    return (f_ba, g_ab, f_aa, g_bb), eps


def _extrapolate(x, y, la, lb, pots, eps, cfg, with_grad):
    f_ba, g_ab, f_aa, g_bb = pots
    sm = partial(_softmin, p=cfg.p, block=cfg.block, with_grad=with_grad)
    return (
        sm(x, y, lb + g_ab / eps, eps),
        sm(y, x, la + f_ba / eps, eps),
        sm(x, x, la + f_aa / eps, eps),
        sm(y, y, lb + g_bb / eps, eps),
    )


def _solve(x, y, a, b, cfg, with_grad):
    la, lb = _log_weights(a), _log_weights(b)
    pots, eps = _sinkhorn_loop(x, y, la, lb, cfg)
    return _extrapolate(x, y, la, lb, pots, eps, cfg, with_grad)


def _value(a, b, f_ba, g_ab, f_aa, g_bb):
    return jnp.sum(a * (f_ba - f_aa)) + jnp.sum(b * (g_ab - g_bb))


@partial(jax.custom_vjp, nondiff_argnums=(4,))
def _divergence(x, y, a, b, cfg):
    return _value(a, b, *_solve(x, y, a, b, cfg, with_grad=False))


def _divergence_fwd(x, y, a, b, cfg):
    (f_ba, gx_xy), (g_ab, gy_yx), (f_aa, gx_xx), (g_bb, gy_yy) = _solve(
        x, y, a, b, cfg, with_grad=True
    )
    value = _value(a, b, f_ba, g_ab, f_aa, g_bb)
    dx = a[:, None] * (gx_xy - gx_xx)
    dy = b[:, None] * (gy_yx - gy_yy)
    return value, (dx, dy, f_ba - f_aa, g_ab - g_bb)


def _divergence_bwd(cfg, res, ct):
    dx, dy, da, db = res
    return ct * dx, ct * dy, ct * da, ct * db


_divergence.defvjp(_divergence_fwd, _divergence_bwd)


def _check_static(**settings):
    """The solver's settings shape the compiled loops, so they are Python numbers, never
    traced values (JAX's own error would be a TracerBoolConversionError deep in here)."""
    for name, v in settings.items():
        if isinstance(v, jax.core.Tracer):
            raise TypeError(
                f"{name} is a setting of the solver, fixed when it is compiled: give a "
                f"Python number, not a traced value ({type(v).__name__}); under jit, close "
                f"over it or mark it static (jax.jit(..., static_argnames=({name!r},)))")


def _prepare(x, y, wx, wy, p, blur, scaling, block, diameter, tol, max_iter):
    _check_static(p=p, blur=blur, scaling=scaling, block=block, diameter=diameter, tol=tol,
                  max_iter=max_iter)
    x = jnp.asarray(x)
    dtype = jnp.result_type(x.dtype, jnp.asarray(y).dtype, jnp.float32)
    x, y = jnp.asarray(x, dtype), jnp.asarray(y, dtype)
    _check_inputs(x, y, wx, wy, p, blur, scaling, block, diameter)
    if not tol >= 0 or int(max_iter) != max_iter or max_iter < 0:
        raise ValueError(f"tol must be >= 0 and max_iter an int >= 0; got {tol!r}, {max_iter!r}")
    a = _normalise(wx, x.shape[0], dtype)
    b = _normalise(wy, y.shape[0], dtype)
    dia = None if diameter is None else float(diameter)
    cfg = _Cfg(int(p), float(blur), float(scaling), int(block), dia, float(tol), int(max_iter))
    return x, y, a, b, cfg


def sinkhorn_divergence(
    x: jax.Array,
    y: jax.Array,
    wx: jax.Array | None = None,
    wy: jax.Array | None = None,
    p: int = 1,
    blur: float = 0.01,
    scaling: float = 0.5,
    block: int = 256,
    diameter: float | None = None,
    tol: float = 1e-3,
    max_iter: int = 100,
) -> jax.Array:
    """Debiased Sinkhorn divergence S(a, b) between two weighted point clouds.

    Args:
        x: (n, d) first cloud (positions, same unit as `blur`).
        y: (m, d) second cloud.
        wx: (n,) non-negative weights of x, or None for uniform; 0 marks a padding slot.
            Normalised to sum 1 inside (the gradient flows through that normalisation).
        wy: (m,) weights of y, as wx.
        p: 1 for the cost |x - y| (DiffVL), 2 for |x - y|^2 / 2. Static.
        blur: entropic blur; eps = blur^p. Static.
        scaling: epsilon-scaling factor per step (eps shrinks by scaling^p). Static.
        block: rows per block of the online log-sum-exp; peak temporary (block, max(n, m)).
        diameter: start of the eps schedule (diameter^p); None = the diagonal of the
            bounding box of the real points of both clouds.
        tol: stop refining at eps = blur^p once sum_i a_i |df_i| / eps (+ the same for the
            other potentials), a bound on the L1 marginal error as ott-jax measures it,
            is below tol. Static.
        max_iter: most refining sweeps at the last eps; 0 stops after the annealing
            (faster, a few % off at blur 0.01; symmetric terms then one update). 100 is
            ample for p = 1 down to blur 1e-3; p = 2 with blur far below the point spacing
            (eps = blur^2 ~ 1e-6) converges slowly and needs ~1000 to be within 0.1 %. Static.

    Returns:
        () the divergence, differentiable in x, y, wx, wy (envelope-theorem VJP). NaN when
        a cloud has no point of positive weight.
    """
    x, y, a, b, cfg = _prepare(x, y, wx, wy, p, blur, scaling, block, diameter, tol, max_iter)
    return _divergence(x, y, a, b, cfg)


def sinkhorn_potentials(
    x: jax.Array,
    y: jax.Array,
    wx: jax.Array | None = None,
    wy: jax.Array | None = None,
    p: int = 1,
    blur: float = 0.01,
    scaling: float = 0.5,
    block: int = 256,
    diameter: float | None = None,
    tol: float = 1e-3,
    max_iter: int = 100,
    debias: bool = True,
) -> tuple[jax.Array, jax.Array]:
    """Dual potentials of the Sinkhorn problem between x and y (no gradient flows).

    With `debias` (the default, as geomloss' `potentials=True`), returns the debiased
    potentials F = f_ba - f_aa on x and G = g_ab - g_bb on y, which are the first
    variations dS/da, dS/db of the divergence; CPDeform ranks particles by F. Without it,
    returns the plain OT_eps(a, b) potentials (f_ba, g_ab), for which
    OT_eps(a, b) = <a, f_ba> + <b, g_ab>.

    Args: as `sinkhorn_divergence`, plus `debias`.

    Returns:
        f: (n,) potential on x, g: (m,) potential on y (same unit as the cost).
    """
    x, y, a, b, cfg = _prepare(x, y, wx, wy, p, blur, scaling, block, diameter, tol, max_iter)
    x, y, a, b = jax.lax.stop_gradient((x, y, a, b))
    f_ba, g_ab, f_aa, g_bb = _solve(x, y, a, b, cfg, with_grad=False)
    if debias:
        return f_ba - f_aa, g_ab - g_bb
    return f_ba, g_ab
