"""Grid-node contact with the rigid tool bodies (the original's soft collision rule).

For one grid node at position p with velocity v (after gravity), and each body in turn
(bodies are applied one after the other, as in the original):

    d    = sdf(p)                       signed distance in unit-cube lengths
    infl = min(exp(-softness d), 1)     = exp(-softness max(d, 0)) (same value, finite grad)
    act only where infl > 0.1 or d <= 0
    n    = analytic SDF normal (autodiff of the SDF, renormalised)
    bv   = body velocity at p: (pose at the substep's end applied to p's body-frame
           coordinates - p) / dt
    rel  = v - bv;  vn = rel . n;  vt = rel - min(vn, 0) n
    if vn < 0 and |vt| > 0:  vt <- vt / |vt| * max(0, |vt| + mu vn)     (Coulomb friction)
    v    = bv + rel (1 - infl) + vt infl

Shapes: node positions (M, 3), velocities (M, 3); poses come from `tools.tool_body_poses`.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxvl.geom import safe_norm
from jaxvl.sim.tools import ToolSpec, body_sdf_local, tool_body_poses


def _safe_div(a, b, tiny):
    ok = b > tiny
    return jnp.where(ok, a / jnp.where(ok, b, 1.0), 0.0)


def collide_body(body, pos0, rot0, pos1, rot1, friction, softness, dt, p, v):
    """Contact of nodes p (M, 3) with velocities v (M, 3) against one body; returns v'."""
    tiny = jnp.asarray(1e-20, v.dtype)
    local = (p - pos0[None, :]) @ rot0  # R0^T (p - pos0), as rows
    d, g_local = jax.vmap(jax.value_and_grad(lambda x: body_sdf_local(body, x)))(local)
    g = g_local @ rot0.T
    n = g / jnp.maximum(safe_norm(g), tiny)[:, None]
    bv = (local @ rot1.T + pos1[None, :] - p) / dt
    infl = jnp.exp(-softness * jnp.maximum(d, 0.0))
    active = (infl > 0.1) | (d <= 0.0)
    rel = v - bv
    vn = jnp.sum(rel * n, axis=-1)
    vt = rel - jnp.minimum(vn, 0.0)[:, None] * n
    vt_norm = safe_norm(vt)
    scale = jnp.maximum(0.0, 1.0 + friction * _safe_div(vn, vt_norm, tiny))
    slide = (vn < 0.0) & (vt_norm > tiny)
    vt = jnp.where(slide[:, None], vt * scale[:, None], vt)
    v_new = bv + rel * (1.0 - infl)[:, None] + vt * infl[:, None]
    return jnp.where(active[:, None], v_new, v)


def collide_tool(spec: ToolSpec, q0, q1, softness: float, dt: float, p, v):
    """Apply every body of the tool in turn. q0, q1: (pose_dim,) pose at the substep's start
    and end; p, v: (M, 3) node positions and velocities. Returns v' (M, 3)."""
    pos0, rot0 = tool_body_poses(spec, q0)
    pos1, rot1 = tool_body_poses(spec, q1)
    mu = jnp.asarray(spec.friction, v.dtype)
    for b, body in enumerate(spec.bodies):
        v = collide_body(body, pos0[b], rot0[b], pos1[b], rot1[b], mu, softness, dt, p, v)
    return v
