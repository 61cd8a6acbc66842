"""MLS-MPM substep, env step and rollout.

Symbols: x (n, 3) particle positions, v (n, 3) velocities, F (n, 3, 3) deformation
gradients, C (n, 3, 3) APIC affine matrices, dx = 1 / n_grid the cell size, dt the substep.
Grid node I = (i, j, k) sits at I dx. Quadratic B-splines: a particle with grid coordinate
X = x / dx touches the 3^3 nodes from base = floor(X - 0.5); with fx = X - base in
[0.5, 1.5) its weights per axis are 0.5 (1.5 - fx)^2, 0.75 - (fx - 1)^2, 0.5 (fx - 0.5)^2.

One substep (the equations of PlasticineLab / DiffVL):
1. F <- (I + dt C) F; SVD F = U diag(s) V^T; von Mises return mapping on log(max(s, 0.05));
   fixed-corotated Kirchhoff stress tau = 2 mu (F - U V^T) F^T + lambda J (J - 1) I.
2. P2G: node momentum += w (m v + A (x_I - x_p)), mass += w m, with the MLS affine term
   A = -dt p_vol 4 / dx^2 tau + m C.
3. Grid: v = momentum / mass + dt g; tool contact (`contact.py`); wall bands (zero outward
   velocity, the floor with Coulomb friction); empty nodes (mass <= 1e-10) get v = 0.
4. G2P: v_p = sum w v_I; C_p = 4 / dx^2 sum w v_I (x_I - x_p)^T; x += dt v_p; x clamped to
   [bound dx, (n_grid - bound) dx].

Performance (see PERF_NOTES.md): the 27 stencil contributions go into the grid with one
flattened `segment_sum` over n * 27 indices; the affine products against the 27 offsets are
GEMMs against the constant (27, 3) offset table; the SVD is the vectorised Jacobi of
`svd.py`; the grid update is one fused elementwise pass.

Tool motion: an env step moves the tool pose from q to apply_action(q, a), linearly over
its substeps; contact in substep k uses the pose at k / S and the body velocity from the
pose change between k / S and (k + 1) / S.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from jaxvl.geom import safe_norm
from jaxvl.sim.config import SimConfig
from jaxvl.sim.contact import collide_tool
from jaxvl.sim.materials import Materials
from jaxvl.sim.state import (
    ERROR_CFL,
    ERROR_NAN,
    ERROR_OUT_OF_DOMAIN,
    SimState,
    Trajectory,
)
from jaxvl.sim.svd import svd3
from jaxvl.sim.tools import ToolSpec, apply_action

_MASS_EPS = 1e-10  # nodes lighter than this are empty (the original's threshold)
_SIG_MIN = 0.05  # singular values are clipped here before the log (the original's value)

# (27, 3) stencil offsets, i-major: row o = (i, j, k) with o = 9 i + 3 j + k.
OFFSETS = np.stack(np.meshgrid(np.arange(3), np.arange(3), np.arange(3), indexing="ij"), -1)
OFFSETS = OFFSETS.reshape(27, 3)


def _dtype(cfg: SimConfig):
    return jnp.dtype(cfg.dtype)


def stencil(cfg: SimConfig, x: jax.Array):
    """Stencil of each particle.

    Returns:
        idx: (n, 27) int32 flat node indices ((i n_grid + j) n_grid + k).
        w: (n, 27) B-spline weights.
        fx: (n, 3) offset of the particle from its base node, in cells, in [0.5, 1.5).
    """
    n = cfg.n_grid
    X = x * n
    base = jnp.clip(jnp.floor(X - 0.5).astype(jnp.int32), 0, n - 3)
    fx = X - base.astype(x.dtype)
    # Per-axis weights (n, 3), then the (n, 27) products w_x[i] w_y[j] w_z[k] built in two
    # rank-3 steps: the same product as one rank-5 broadcast had a ~4x slower backward pass
    # on the CPU (its transpose reduces over non-minor axes).
    wa = [
        jnp.stack([0.5 * (1.5 - f) ** 2, 0.75 - (f - 1.0) ** 2, 0.5 * (f - 0.5) ** 2], axis=1)
        for f in (fx[:, 0], fx[:, 1], fx[:, 2])
    ]
    wxy = (wa[0][:, :, None] * wa[1][:, None, :]).reshape(-1, 9)
    wijk = wxy[:, :, None] * wa[2][:, None, :]
    flat_off = jnp.asarray((OFFSETS[:, 0] * n + OFFSETS[:, 1]) * n + OFFSETS[:, 2], jnp.int32)
    base_flat = (base[:, 0] * n + base[:, 1]) * n + base[:, 2]
    idx = base_flat[:, None] + flat_off[None, :]
    return idx, wijk.reshape(-1, 27), fx


def stress_update(cfg: SimConfig, mu, lam, yield_stress, F, C):
    """F <- (I + dt C) F, return mapping, stress. Returns (F_new (n,3,3), tau (n,3,3))."""
    dtype = F.dtype
    F = F + cfg.dt * (C @ F)
    U, s, V = svd3(F)
    sc = jnp.maximum(s, _SIG_MIN)
    eps = jnp.log(sc)
    eps_hat = eps - jnp.mean(eps, axis=-1, keepdims=True)
    norm = safe_norm(eps_hat)
    dgamma = norm - yield_stress / (2.0 * mu)
    yielded = dgamma > 0.0
    ratio = jnp.where(yielded, dgamma / jnp.where(yielded, norm, 1.0), 0.0)
    s_new = jnp.exp(eps - ratio[:, None] * eps_hat)
    Vt = jnp.swapaxes(V, -1, -2)
    F_plastic = (U * s_new[:, None, :]) @ Vt
    F = jnp.where(yielded[:, None, None], F_plastic, F)
    J = jnp.linalg.det(F)
    R = U @ Vt
    eye = jnp.eye(3, dtype=dtype)
    tau = (2.0 * mu)[:, None, None] * ((F - R) @ jnp.swapaxes(F, -1, -2)) + (lam * J * (J - 1.0))[
        :, None, None
    ] * eye[None]
    return F, tau


def p2g(cfg: SimConfig, idx, w, fx, v, affine):
    """Scatter particle momentum and mass to the grid with one flattened segment_sum.

    Returns grid (n_grid^3, 4): momentum (3) and mass (1) per node.
    """
    dtype = v.dtype
    n_p = v.shape[0]
    dx, m = cfg.dx, cfg.p_mass
    off = jnp.asarray(OFFSETS, dtype) * dx  # (27, 3) node offsets in world units
    # affine @ ((o - fx) dx) = affine @ o dx - affine @ fx dx; the first term is one GEMM.
    a_o = (affine.reshape(n_p * 3, 3) @ off.T).reshape(n_p, 3, 27)
    lin = m * v - jnp.einsum("nab,nb->na", affine, fx * dx)  # (n, 3)
    mom = w[:, None, :] * (lin[:, :, None] + a_o)  # (n, 3, 27)
    mass = (w * m)[:, None, :]  # (n, 1, 27)
    vals = jnp.concatenate([mom, mass], axis=1)  # (n, 4, 27)
    vals = jnp.swapaxes(vals, 1, 2).reshape(n_p * 27, 4)
    return jax.ops.segment_sum(vals, idx.reshape(-1), num_segments=cfg.n_grid**3)


def _walls_rows(cfg: SimConfig, v: list) -> list:
    """Wall bands on the node velocity rows [vx, vy, vz], each (n, n, n).

    The original, per axis d (x, then y, then z): nodes with I_d < bound lose a negative v_d
    (the floor, d = y, with Coulomb friction on the tangential part), nodes with
    I_d > n - bound lose a positive v_d. Written here as one shallow elementwise pass with
    static band masks, and every mask taken from the incoming velocities: the x walls touch
    only v_x; the floor reads v_y (which the x walls leave alone) and scales v_x, v_z by
    k >= 0, which keeps their signs or zeroes them, so the z walls' test on the incoming v_z
    is the same as the original's test after the floor. (Band slabs written back with
    dynamic_update_slice cost six full-grid copies in the backward pass, and a chain of
    masks each read from the previous stage's output made XLA's fused backward recompute
    the chain again for every mask.)
    """
    n, b = cfg.n_grid, cfg.bound
    idx = np.arange(n)

    def band(d, lo):
        shape = [1, 1, 1]
        shape[d] = n
        return jnp.asarray(((idx < b) if lo else (idx > n - b)).reshape(shape))

    vx, vy, vz = v
    stop_x = (band(0, True) & (vx < 0.0)) | (band(0, False) & (vx > 0.0))
    stop_z = (band(2, True) & (vz < 0.0)) | (band(2, False) & (vz > 0.0))
    floor = band(1, True) & (vy < 0.0)
    vx = jnp.where(stop_x, 0.0, vx)
    if cfg.floor_friction > 0.0:
        # Friction only on the floor band's slab, joined back on by a concatenate (on the
        # whole grid, the square root's backward made the fused pass several times slower).
        fx, fy, fz = (_slab(c, 1, 0, b) for c in (vx, vy, vz))
        sq = fx * fx + fz * fz
        ok = sq > 1e-12  # safe_norm's cut-off, as in the (M, 3) version
        lit = jnp.sqrt(jnp.where(ok, sq, 1.0))
        ratio = fy / jnp.where(ok, lit, 1.0)
        k = jnp.where(ok, jnp.maximum(1.0 + cfg.floor_friction * ratio, 0.0), 0.0)
        k = jnp.where(fy < 0.0, k, 1.0)  # the floor band is the whole slab
        vx = jnp.concatenate([fx * k, _slab(vx, 1, b, n)], axis=1)
        vz = jnp.concatenate([fz * k, _slab(vz, 1, b, n)], axis=1)
    vy = jnp.where(floor | (band(1, False) & (vy > 0.0)), 0.0, vy)
    vz = jnp.where(stop_z, 0.0, vz)
    return [vx, vy, vz]


def _slab(a, axis: int, lo: int, hi: int):
    return jax.lax.slice_in_dim(a, lo, hi, axis=axis)


def _walls(cfg: SimConfig, v):
    """`_walls_rows` on (n, n, n, 3) node velocities."""
    return jnp.stack(_walls_rows(cfg, [v[..., i] for i in range(3)]), axis=-1)


def grid_update(cfg: SimConfig, spec: ToolSpec | None, grid, q0, q1):
    """Grid velocities from momentum / mass, gravity, tool contact and walls.

    One dense pass (momentum / mass + gravity, empty nodes at 0), then the tool contact on
    windows around the bodies (`contact.py`) and the walls as one elementwise pass on
    component rows (`_walls_rows`).

    Args:
        grid: (n_grid^3, 4) momentum and mass per node, from `p2g`.
        q0, q1: (pose_dim,) tool pose at the substep's start and end.

    Returns:
        (n_grid^3, 3) node velocities.
    """
    dtype = grid.dtype
    n = cfg.n_grid
    mass = grid[:, 3]
    has = mass > _MASS_EPS
    inv_m = jnp.where(has, 1.0 / jnp.where(has, mass, 1.0), 0.0)
    g = [cfg.dt * float(gc) for gc in cfg.gravity]
    v = [jnp.where(has, grid[:, c] * inv_m + jnp.asarray(g[c], dtype), 0.0).reshape(n, n, n)
         for c in range(3)]
    if spec is not None and spec.n_bodies > 0:
        vv = collide_tool(spec, q0, q1, cfg.softness, cfg.dt, jnp.stack(v, axis=-1),
                          has.reshape(n, n, n), contact=cfg.contact)
        v = [vv[..., i] for i in range(3)]
    return jnp.stack(_walls_rows(cfg, v), axis=-1).reshape(-1, 3)


def g2p(cfg: SimConfig, idx, w, fx, grid_v):
    """Gather node velocities back.

    Args:
        idx, w, fx: the stencil (`stencil`).
        grid_v: (n_grid^3, 3) node velocities (from `grid_update`).

    Returns:
        v (n, 3) and C (n, 3, 3).
    """
    dtype = grid_v.dtype
    n_p = idx.shape[0]
    g = grid_v[idx]  # (n, 27, 3)
    wg = w[:, :, None] * g
    v = jnp.sum(wg, axis=1)
    off = jnp.asarray(OFFSETS, dtype)
    s = (jnp.swapaxes(wg, 1, 2).reshape(n_p * 3, 27) @ off).reshape(n_p, 3, 3)
    C = (4.0 * cfg.n_grid) * (s - v[:, :, None] * fx[:, None, :])
    return v, C


def substep(cfg: SimConfig, spec: ToolSpec | None, mat: Materials, carry, q01):
    """One MLS-MPM substep. carry = (x, v, F, C, error); q01 = (q0, q1) tool poses."""
    x, v, F, C, error = carry
    q0, q1 = q01
    dtype = x.dtype
    mu, lam = mat.lame()
    idx, w, fx = stencil(cfg, x)
    F, tau = stress_update(cfg, mu, lam, mat.yield_stress, F, C)
    affine = (-cfg.dt * cfg.p_vol * 4.0 * cfg.n_grid**2) * tau + cfg.p_mass * C
    grid = p2g(cfg, idx, w, fx, v, affine)
    grid_v = grid_update(cfg, spec, grid, q0, q1)
    v, C = g2p(cfg, idx, w, fx, grid_v)
    x_free = x + cfg.dt * v
    lo, hi = cfg.lower, cfg.upper
    x = jnp.clip(x_free, lo, hi)
    # Error flags (cheap reductions; the flags never feed back into the physics).
    finite = jnp.all(jnp.isfinite(x_free)) & jnp.all(jnp.isfinite(v)) & jnp.all(jnp.isfinite(F))
    hard = jnp.any(jnp.abs(x_free - x) > 0.5 * cfg.dx)
    vmax2 = jnp.max(jnp.sum(v * v, axis=-1))
    cfl = vmax2 * (cfg.dt / cfg.dx) ** 2 > 1.0
    flags = (jnp.where(finite, 0, ERROR_NAN) | jnp.where(hard, ERROR_OUT_OF_DOMAIN, 0)) | jnp.where(
        cfl, ERROR_CFL, 0
    )
    error = error | flags.astype(jnp.uint8)
    del dtype
    return (x, v, F, C, error), None


def _check_inputs(cfg: SimConfig, spec: ToolSpec, mat: Materials, state: SimState, action):
    if state.x.shape[-1] != 3 or state.x.ndim != 2:
        raise ValueError(f"state.x must have shape (n, 3), got {state.x.shape}")
    n = state.x.shape[0]
    for name in ("E", "nu", "yield_stress"):
        a = getattr(mat, name)
        if a.shape != (n,):
            raise ValueError(f"materials.{name} has shape {a.shape}, expected ({n},) for {n} "
                             "particles")
        if jnp.promote_types(a.dtype, state.x.dtype) != state.x.dtype:
            # a wider field (float64 for a float32 state) would change the scan's carry type
            raise ValueError(f"materials.{name} is {a.dtype} but the state is {state.x.dtype}; "
                             f"build both with one dtype (Materials.uniform(..., dtype=...))")
    if state.tool_q.shape != (spec.pose_dim,):
        raise ValueError(f"the state's tool pose has shape {state.tool_q.shape}, but tool "
                         f"{spec.name!r} has poses of shape ({spec.pose_dim},): the state was "
                         "made for another tool (init_state(x, spec))")
    if action.shape != (spec.action_dim,):
        raise ValueError(
            f"tool {spec.name!r} takes actions of shape ({spec.action_dim},), got {action.shape}"
        )
    if state.x.dtype != _dtype(cfg):
        raise ValueError(
            f"state dtype {state.x.dtype} differs from SimConfig.dtype {cfg.dtype!r}; "
            f"build the state with init_state(..., dtype={cfg.dtype!r})"
        )


def step(cfg: SimConfig, spec: ToolSpec, mat: Materials, state: SimState, action) -> SimState:
    """One env step = cfg.substeps substeps, the tool moving from q to apply_action(q, a).

    Args:
        cfg: static config.
        spec: the tool.
        mat: per-particle materials (n,).
        state: current state.
        action: (action_dim,) in [-1, 1].

    Returns:
        The state after the env step (error flags OR-ed).
    """
    action = jnp.asarray(action, state.x.dtype)
    _check_inputs(cfg, spec, mat, state, action)
    dtype = state.x.dtype
    q_start = state.tool_q
    q_end = apply_action(spec, q_start, action)
    S = cfg.substeps
    frac = jnp.arange(S + 1, dtype=dtype) / S
    qs = q_start[None, :] + frac[:, None] * (q_end - q_start)[None, :]
    sub = functools.partial(substep, cfg, spec, mat)
    if cfg.checkpoint_substeps:
        sub = jax.checkpoint(sub)
    nan_in = ~(jnp.all(jnp.isfinite(state.x)) & jnp.all(jnp.isfinite(action)))
    err = state.error | jnp.where(nan_in, ERROR_NAN, 0).astype(jnp.uint8)
    carry = (state.x, state.v, state.F, state.C, err)
    (x, v, F, C, err), _ = jax.lax.scan(sub, carry, (qs[:-1], qs[1:]))
    return SimState(x=x, v=v, F=F, C=C, tool_q=q_end, error=err)


def rollout(cfg: SimConfig, spec: ToolSpec, mat: Materials, state: SimState, actions):
    """T env steps under lax.scan, each env step rematerialised when cfg.checkpoint.

    Args:
        actions: (T, action_dim).

    Returns:
        (final SimState, Trajectory with frames 0..T; frame 0 is `state`).
    """
    actions = jnp.asarray(actions, state.x.dtype)
    if actions.ndim != 2 or actions.shape[1] != spec.action_dim:
        raise ValueError(
            f"rollout: tool {spec.name!r} needs actions of shape (T, {spec.action_dim}), "
            f"got {actions.shape}"
        )

    def body(st, a):
        st = step(cfg, spec, mat, st, a)
        return st, (st.x, st.tool_q)

    if cfg.checkpoint:
        body = jax.checkpoint(body)
    final, (xs, qs) = jax.lax.scan(body, state, actions)
    traj = Trajectory(
        x=jnp.concatenate([state.x[None], xs], axis=0),
        tool_q=jnp.concatenate([state.tool_q[None], qs], axis=0),
    )
    return final, traj
