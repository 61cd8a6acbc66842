"""The JAX substep against an independent NumPy implementation of the same equations.

The reference below is written from the equations in the docstring of `jaxvl.sim.mpm`
(PlasticineLab's MLS-MPM), not from the JAX code: a loop over the 27 stencil offsets with
`np.add.at`, LAPACK's SVD made rotation-variant, an analytic box normal instead of autodiff.
Both run in float64, so they must agree to round-off.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxvl import sim


def _np_euler(r):
    cx, cy, cz = np.cos(r)
    sx, sy, sz = np.sin(r)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


def _np_svd(F):
    U, s, Vt = np.linalg.svd(F)
    V = np.swapaxes(Vt, -1, -2).copy()
    U = U.copy()
    for M in (U, V):
        neg = np.linalg.det(M) < 0
        M[neg, :, 2] *= -1
        s[neg, 2] *= -1
    return U, s, V


def _np_box_sdf_normal(p_local, half):
    q = np.abs(p_local) - half
    out = np.linalg.norm(np.maximum(q, 0), axis=-1)
    inside = np.minimum(q.max(-1), 0)
    d = out + inside
    sgn = np.where(p_local >= 0, 1.0, -1.0)
    n_out = np.maximum(q, 0) * sgn
    n_out /= np.maximum(np.linalg.norm(n_out, axis=-1, keepdims=True), 1e-30)
    n_in = np.zeros_like(p_local)
    k = q.argmax(-1)
    n_in[np.arange(len(k)), k] = sgn[np.arange(len(k)), k]
    n = np.where((q.max(-1) > 0)[:, None], n_out, n_in)
    return d, n


def np_substep(cfg, half, mu_f, q0, q1, E, nu, ys, x, v, F, C):
    n, dx, dt = cfg.n_grid, cfg.dx, cfg.dt
    m, vol = (0.5 * dx) ** 2, (0.5 * dx) ** 2
    mu = E / (2 * (1 + nu))
    lam = E * nu / ((1 + nu) * (1 - 2 * nu))
    # stress
    F = (np.eye(3) + dt * C) @ F
    U, s, V = _np_svd(F)
    eps = np.log(np.maximum(s, 0.05))
    eh = eps - eps.mean(-1, keepdims=True)
    nh = np.linalg.norm(eh, axis=-1)
    dg = nh - ys / (2 * mu)
    for p in np.flatnonzero(dg > 0):
        e = eps[p] - dg[p] / nh[p] * eh[p]
        F[p] = U[p] @ np.diag(np.exp(e)) @ V[p].T
    J = np.linalg.det(F)
    R = U @ np.swapaxes(V, -1, -2)
    tau = 2 * mu[:, None, None] * (F - R) @ np.swapaxes(F, -1, -2) + (lam * J * (J - 1))[
        :, None, None
    ] * np.eye(3)
    affine = -dt * vol * 4 / dx**2 * tau + m * C
    # P2G
    X = x / dx
    base = np.floor(X - 0.5).astype(int)
    fx = X - base
    w = [0.5 * (1.5 - fx) ** 2, 0.75 - (fx - 1) ** 2, 0.5 * (fx - 0.5) ** 2]
    gm = np.zeros((n, n, n))
    gp = np.zeros((n, n, n, 3))
    for i in range(3):
        for j in range(3):
            for k in range(3):
                o = np.array([i, j, k])
                wt = w[i][:, 0] * w[j][:, 1] * w[k][:, 2]
                dpos = (o - fx) * dx
                node = tuple((base + o).T)
                np.add.at(gm, node, wt * m)
                np.add.at(gp, node, wt[:, None] * (m * v + np.einsum("pab,pb->pa", affine, dpos)))
    # grid update
    has = gm > 1e-10
    gv = np.where(has[..., None], gp / np.where(has, gm, 1)[..., None], 0) + dt * np.array(
        cfg.gravity
    )
    I = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1).reshape(-1, 3)
    gv = gv.reshape(-1, 3)
    P = I * dx
    R0, R1 = _np_euler(q0[3:]), _np_euler(q1[3:])
    local = (P - q0[:3]) @ R0
    d, nl = _np_box_sdf_normal(local, half)
    nw = nl @ R0.T
    bv = (local @ R1.T + q1[:3] - P) / dt
    infl = np.minimum(np.exp(-cfg.softness * d), 1)
    for a in np.flatnonzero((infl > 0.1) | (d <= 0)):
        rel = gv[a] - bv[a]
        vn = rel @ nw[a]
        vt = rel - min(vn, 0) * nw[a]
        lt = np.linalg.norm(vt)
        if vn < 0 and lt > 1e-30:
            vt = vt / lt * max(0, lt + mu_f * vn)
        gv[a] = bv[a] + rel * (1 - infl[a]) + vt * infl[a]
    for a in range(len(gv)):
        for dd in range(3):
            if I[a, dd] < cfg.bound and gv[a, dd] < 0:
                if dd == 1:
                    vt = gv[a].copy()
                    lin = vt[1]
                    vt[1] = 0
                    lt = np.linalg.norm(vt)
                    gv[a] = max(1 + cfg.floor_friction * lin / lt, 0) * vt if lt > 0 else 0
                else:
                    gv[a, dd] = 0
            if I[a, dd] > n - cfg.bound and gv[a, dd] > 0:
                gv[a, dd] = 0
    gv = np.where(has.reshape(-1)[:, None], gv, 0).reshape(n, n, n, 3)
    # G2P
    nv = np.zeros_like(v)
    nC = np.zeros_like(C)
    for i in range(3):
        for j in range(3):
            for k in range(3):
                o = np.array([i, j, k])
                wt = w[i][:, 0] * w[j][:, 1] * w[k][:, 2]
                g = gv[tuple((base + o).T)]
                nv += wt[:, None] * g
                nC += 4 / dx * wt[:, None, None] * np.einsum("pa,pb->pab", g, o - fx)
    x = np.clip(x + dt * nv, cfg.bound * dx, (n - cfg.bound) * dx)
    return x, nv, F, nC


@pytest.mark.parametrize("tool", ["pusher", "knife"])
def test_substeps_match_numpy_reference(tool):
    """The pusher (friction 1) mostly sticks, where the grid velocity becomes the body's
    whatever the contact normal is; the knife (friction 0) slides, where the normal sets
    the result, so a normal left in the tool's frame shows only there."""
    rng = np.random.default_rng(3)
    n_p = 120
    with jax.enable_x64(True):
        cfg = sim.SimConfig(n_grid=16, dt=2e-4, substeps=3, dtype="float64")
        spec = sim.get_tool(tool)
        # Particles in a block the pusher sweeps through (so contact, friction and both
        # branches of the return mapping are exercised), some touching the floor band.
        x = rng.uniform([0.3, cfg.lower, 0.3], [0.6, 0.45, 0.6], size=(n_p, 3))
        v = rng.normal(scale=0.5, size=(n_p, 3))
        F = np.eye(3) + 0.05 * rng.normal(size=(n_p, 3, 3))
        C = rng.normal(scale=2.0, size=(n_p, 3, 3))
        E = rng.uniform(2000, 6000, n_p)
        nu = rng.uniform(0.1, 0.35, n_p)
        ys = rng.choice([5.0, 1e4], n_p)
        q = np.array([0.45, 0.38, 0.45, 0.1, 0.2, 0.3])
        a = np.array([0.5, -1.0, 0.3, 0.4, -0.2, 0.1])
        st = sim.init_state(x, spec, q, dtype=jnp.float64).replace(
            v=jnp.asarray(v), F=jnp.asarray(F), C=jnp.asarray(C)
        )
        mat = sim.Materials(E=jnp.asarray(E), nu=jnp.asarray(nu), yield_stress=jnp.asarray(ys))
        out = jax.jit(lambda s, a: sim.step(cfg, spec, mat, s, a))(st, jnp.asarray(a))
        out = jax.device_get(out)

    q1 = q + np.asarray(spec.action_scale) * a
    half = np.asarray(spec.bodies[0].size)
    ref = (x, v, F, C)
    for k in range(cfg.substeps):
        qa, qb = q + k / 3 * (q1 - q), q + (k + 1) / 3 * (q1 - q)
        ref = np_substep(cfg, half, spec.friction, qa, qb, E, nu, ys, *ref)
    assert int(out.error) == 0
    # float64 on both sides; errors of 1e-9 relative would already mean a different formula.
    for got, want, name in zip((out.x, out.v, out.F, out.C), ref, "xvFC"):
        scale = np.abs(want).max()
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9 * scale, err_msg=name)
    # The scene really exercised the tool: the same substeps with the tool far away end
    # elsewhere (by more than 0.1, against 1e-9 agreement), so the match covers contact.
    far = np.array([10.0, 0, 0, 0, 0, 0])
    ref_far = (x, v, F, C)
    for k in range(cfg.substeps):
        qa, qb = q + k / 3 * (q1 - q), q + (k + 1) / 3 * (q1 - q)
        ref_far = np_substep(cfg, half, spec.friction, qa + far, qb + far, E, nu, ys, *ref_far)
    assert np.abs(ref[1] - ref_far[1]).max() > 0.1
    np.testing.assert_allclose(out.tool_q, q1, rtol=1e-12)


def _np_walls(cfg, v):
    """The original's wall pass, node by node in axis order (x, then y, then z)."""
    n, b, mu = cfg.n_grid, cfg.bound, cfg.floor_friction
    v = v.copy()
    for i, j, k in np.ndindex(n, n, n):
        I = (i, j, k)
        for d in range(3):
            if I[d] < b and v[i, j, k, d] < 0:
                if d == 1 and mu > 0:
                    vt = v[i, j, k].copy()
                    vt[1] = 0.0
                    lit = np.linalg.norm(vt)
                    scale = max(1.0 + mu * v[i, j, k, 1] / lit, 0.0) if lit > 1e-6 else 0.0
                    v[i, j, k] = vt * scale
                else:
                    v[i, j, k, d] = 0.0
            if I[d] > n - b and v[i, j, k, d] > 0:
                v[i, j, k, d] = 0.0
    return v


def test_walls_match_sequential_numpy_including_corners():
    from jaxvl.sim.mpm import _walls

    rng = np.random.default_rng(8)
    with jax.enable_x64(True):
        cfg = sim.SimConfig(n_grid=12, dtype="float64")
        v = rng.normal(size=(12, 12, 12, 3))
        v[0, 0, 0] = [0.0, -1.0, 0.0]  # floor node with no tangential velocity
        got = np.asarray(jax.jit(lambda v: _walls(cfg, v))(jnp.asarray(v)))
        g = jax.grad(lambda v: jnp.sum(jnp.sin(_walls(cfg, v))))(jnp.asarray(v))
    want = _np_walls(cfg, v)
    # Every node is in some band at n = 12 with bound 3 for half the axes' values, corners
    # included; float64 on both sides, so only round-off may differ.
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert np.all(np.isfinite(np.asarray(g)))  # the zero-tangential floor node included
