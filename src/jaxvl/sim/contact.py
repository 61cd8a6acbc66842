"""Grid-node contact with the rigid tool bodies (the original's soft collision rule).

For one grid node at position p with velocity v (after gravity), and each body in turn
(bodies are applied one after the other, as in the original):

    d    = sdf(p)                       signed distance in unit-cube lengths
    infl = min(exp(-softness d), 1)     = exp(-softness max(d, 0)) (same value, finite grad)
    act only where infl > 0.1 or d <= 0
    n    = analytic SDF normal (closed form; autodiff of the SDF for the cylinder)
    bv   = body velocity at p: (pose at the substep's end applied to p's body-frame
           coordinates - p) / dt
    rel  = v - bv;  vn = rel . n;  vt = rel - min(vn, 0) n
    if vn < 0 and |vt| > 0:  vt <- vt / |vt| * max(0, |vt| + mu vn)     (Coulomb friction)
    v    = bv + rel (1 - infl) + vt infl

Layout: node positions and velocities are (M, 3) arrays, rotations are applied as (M, 3) x
(3, 3) products and dot products are reductions over the last axis. This pass runs on every
grid node, so its shape matters to XLA's CPU fusion: a version written on separate x / y / z
component arrays ran fast forward but, once components were re-assembled (a stack, or the
transpose of a slice in the backward pass), the fusion emitted every component's expression
tree separately and the backward pass got ~300x slower. Whole-array ops avoid that.

Where it runs (`SimConfig.contact`): "window" applies the rule to every node of a static
cube around each body (`window_size`); "band" first picks, under `stop_gradient`, the
window's nodes that have mass and pass the `act` test, at most `band_capacity` of them (a
bound that no pose can exceed, so nothing is ever dropped), and applies the rule to those
alone. Both give the same velocities up to float rounding; "band" is cheaper where a body
is large and its window mostly empty (benchmarks/bench_tools.py).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxvl.geom import safe_norm
from jaxvl.sim.tools import BodySpec, ToolSpec, body_sdf_local, tool_body_poses

_TINY = 1e-12
CONTACT_MODES = ("window", "band")


def _unit(v):
    n = safe_norm(v)
    ok = n > _TINY
    return jnp.where(ok[:, None], v / jnp.where(ok, n, 1.0)[:, None], 0.0), n


def _row(values, dtype):
    return jnp.asarray(values, dtype)[None, :]


def sdf_and_normal(body: BodySpec, p: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Signed distance and outward unit normal of one body at body-frame points p (M, 3).

    Box, sphere and capsule use closed forms on whole arrays (a vmapped `jax.grad` of the
    per-point SDF costs several times more, forward and backward); the cylinder falls back
    to autodiff of `jaxvl.geom`. Returns d (M,), n (M, 3) in the body frame.
    """
    dtype = p.dtype
    if body.kind == "box":
        sgn = jnp.where(p >= 0.0, 1.0, -1.0).astype(dtype)
        q = jnp.abs(p) - _row(body.size, dtype)
        qpos = jnp.maximum(q, 0.0)
        n_out, out = _unit(sgn * qpos)
        qmax = jnp.max(q, axis=-1)
        d = out + jnp.minimum(qmax, 0.0)
        # Inside: the face of the largest q (a tie, of measure zero, gets the mean normal).
        face = (q >= qmax[:, None]).astype(dtype)
        n_in, _ = _unit(face * sgn)
        return d, jnp.where((qmax > 0.0)[:, None], n_out, n_in)
    if body.kind == "sphere":
        n, r = _unit(p)
        return r - body.size[0], n
    if body.kind == "capsule":
        r, h = body.size
        ey = _row((0.0, 1.0, 0.0), dtype)
        q = p - jnp.clip(p[:, 1:2], -h, h) * ey
        n, dist = _unit(q)
        return dist - r, n
    d, g = jax.vmap(jax.value_and_grad(lambda x: body_sdf_local(body, x)))(p)
    return d, _unit(g)[0]


def collide_body(body, pos0, rot0, pos1, rot1, friction, softness, dt, p, v):
    """Contact of nodes against one body.

    Args:
        body: `BodySpec`.
        pos0, rot0: (3,), (3, 3) body pose at the substep's start.
        pos1, rot1: the pose at its end.
        friction: Coulomb coefficient; softness: contact softness; dt: substep.
        p: (M, 3) node positions (world frame).
        v: (M, 3) node velocities.

    Returns:
        (M, 3) new node velocities.
    """
    local = (p - pos0[None, :]) @ rot0  # rows: R0^T (p - pos0)
    d, n_local = sdf_and_normal(body, local)
    n = n_local @ rot0.T
    bv = (local @ rot1.T + pos1[None, :] - p) / dt
    infl = jnp.exp(-softness * jnp.maximum(d, 0.0))
    active = (infl > 0.1) | (d <= 0.0)
    rel = v - bv
    vn = jnp.sum(rel * n, axis=-1)
    vt = rel - jnp.minimum(vn, 0.0)[:, None] * n
    vt_norm = safe_norm(vt)
    slide = (vn < 0.0) & (vt_norm > _TINY)
    ratio = vn / jnp.where(slide, vt_norm, 1.0)
    scale = jnp.where(slide, jnp.maximum(0.0, 1.0 + friction * ratio), 1.0)
    v_new = bv + rel * (1.0 - infl)[:, None] + vt * (scale * infl)[:, None]
    return jnp.where(active[:, None], v_new, v)


def body_radius(body: BodySpec) -> float:
    """Radius of a sphere around the body's origin that contains the body."""
    if body.kind == "box":
        return float(np.linalg.norm(body.size))
    if body.kind == "sphere":
        return float(body.size[0])
    r, h = body.size
    return float(np.hypot(r, h)) if body.kind == "cylinder" else float(r + h)


def window_size(body: BodySpec, n_grid: int) -> int:
    """Side, in nodes, of the cube of grid nodes the body can touch in one substep.

    The body's bounding sphere plus two cells: one for the contact band (influence > 0.1
    needs d < ln(10) / softness, 0.0035 at softness 666, under a cell) and one for the
    rounding of the window's corner and the body's motion within the substep.
    """
    return int(min(n_grid, np.ceil(2.0 * body_radius(body) * n_grid) + 4))


def _dilated_volume(body: BodySpec, r: float) -> float:
    """Volume of the body grown by r (every point within r of it), in closed form.

    Box (Steiner's formula for a convex body: volume + area r + mean-width term r^2 + ball),
    sphere and capsule are exact; a cylinder lies inside the capsule of its radius and
    half height, so that capsule's grown volume bounds it.
    """
    if body.kind == "box":
        a, b, c = (2.0 * s for s in body.size)
        return (a * b * c + 2.0 * (a * b + b * c + c * a) * r + math.pi * (a + b + c) * r**2
                + 4.0 / 3.0 * math.pi * r**3)
    if body.kind == "sphere":
        return 4.0 / 3.0 * math.pi * (body.size[0] + r) ** 3
    rad, h = body.size  # capsule, or the capsule around a cylinder
    return math.pi * (rad + r) ** 2 * 2.0 * h + 4.0 / 3.0 * math.pi * (rad + r) ** 3


def band_capacity(body: BodySpec, n_grid: int, softness: float) -> int:
    """Most grid nodes of one body's window that the contact rule can act on, for any pose.

    A node acts when it is inside the body or its influence exceeds 0.1, i.e. when its
    distance to the body is under ln(10) / softness (every SDF here is an exact distance).
    The cubes of side dx centred on such nodes do not overlap and lie within the body grown
    by ln(10) / softness + (sqrt(3) / 2) dx, so their number is at most that volume / dx^3.
    A hundredth of a cell more covers the float rounding of the distance test.
    """
    dx = 1.0 / n_grid
    r = math.log(10.0) / softness + (0.5 * math.sqrt(3.0) + 0.01) * dx
    bound = math.ceil(_dilated_volume(body, r) / dx**3)
    return int(min(window_size(body, n_grid) ** 3, bound))


def _collide_band(body, pos0, rot0, pos1, rot1, mu, softness, dt, p, win, win_has, cap):
    """`collide_body` on the window's acting nodes alone, at most `cap` of them.

    The nodes are chosen on the pose's value (`stop_gradient`): the choice is a step
    function of the pose, whose derivative is zero wherever it is defined, so the gradient
    is the whole window's, where the nodes left out keep their velocity either way.
    """
    n_win = p.shape[0]
    local = jax.lax.stop_gradient((p - pos0[None, :]) @ rot0)
    d, _ = sdf_and_normal(body, local)
    infl = jnp.exp(-softness * jnp.maximum(d, 0.0))
    act = (infl > 0.1) | (d <= 0.0)  # collide_body's test, on the same values
    if win_has is not None:
        act = act & win_has
    (sel,) = jnp.nonzero(act, size=cap, fill_value=0)
    got = collide_body(body, pos0, rot0, pos1, rot1, mu, softness, dt, p[sel], win[sel])
    # the slots past the acting nodes' count hold node 0 again: their writes are dropped
    slot = jnp.where(jnp.arange(cap) < jnp.sum(act), sel, n_win)
    return win.at[slot].set(got, mode="drop")


def collide_tool(spec: ToolSpec, q0, q1, softness: float, dt: float, v, has=None,
                 contact: str = "window"):
    """Apply every body of the tool in turn to the grid velocities.

    Contact only happens near a body, so each body is applied to a static-size window of
    nodes around it (`window_size`, cut out with `lax.dynamic_slice` at the body's current
    position and written back): a few percent of the grid for most tools, which makes the
    contact pass one to two orders of magnitude cheaper than on every node, forward and
    backward. Nodes outside every window are out of the contact band by construction.

    Args:
        spec: the tool.
        q0, q1: (pose_dim,) tool pose at the substep's start and end.
        softness, dt: contact softness and substep length.
        v: (n, n, n, 3) node velocities; node (i, j, k) sits at (i, j, k) / n.
        has: optional (n, n, n) bool, nodes with mass; the others are left at 0 (the original
            skips empty nodes entirely).
        contact: "window" (the rule on every node of each body's window) or "band" (on the
            window's acting nodes alone; see the module docstring).

    Returns:
        (n, n, n, 3) new node velocities.
    """
    if contact not in CONTACT_MODES:
        raise ValueError(f"contact {contact!r} is unknown; expected one of {list(CONTACT_MODES)}")
    n = v.shape[0]
    dtype = v.dtype
    pos0, rot0 = tool_body_poses(spec, q0)
    pos1, rot1 = tool_body_poses(spec, q1)
    mu = jnp.asarray(spec.friction, dtype)
    for b, body in enumerate(spec.bodies):
        w = window_size(body, n)
        corner = jnp.floor(jax.lax.stop_gradient(pos0[b]) * n).astype(jnp.int32) - w // 2
        corner = jnp.clip(corner, 0, n - w)  # the same clamp dynamic_slice applies
        start = (corner[0], corner[1], corner[2], jnp.int32(0))
        win = jax.lax.dynamic_slice(v, start, (w, w, w, 3)).reshape(-1, 3)
        ii = jnp.stack(
            jnp.meshgrid(*[jnp.arange(w, dtype=jnp.int32)] * 3, indexing="ij"), -1
        ).reshape(-1, 3)
        p = (ii + corner[None, :]).astype(dtype) / n
        win_has = (None if has is None
                   else jax.lax.dynamic_slice(has, start[:3], (w, w, w)).reshape(-1))
        if contact == "band":
            win = _collide_band(body, pos0[b], rot0[b], pos1[b], rot1[b], mu, softness, dt, p,
                                win, win_has, band_capacity(body, n, softness))
        else:
            win = collide_body(body, pos0[b], rot0[b], pos1[b], rot1[b], mu, softness, dt, p,
                               win)
        if win_has is not None:
            win = jnp.where(win_has[:, None], win, 0.0)
        v = jax.lax.dynamic_update_slice(v, win.reshape(w, w, w, 3), start)
    return v
