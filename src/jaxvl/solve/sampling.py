"""Tool-pose sampling, in place of DiffVL's RRT-based sampler.

A stage's `sample(tool, constraints...)` becomes a `SampleSpec`. Here the constraints
narrow a box over the tool's pose vector q (position, XYZ Euler angles, and the
gripper's gap), K candidates are drawn uniformly from the box, and all K are scored
in one jit-compiled `vmap`:

  score(q) = soft(q) + 1e3 * [collision]  + 1e2 * collision depth

where the hard part is "collision-free": the minimum signed distance from every
tool body to every particle must exceed `clearance`, and the soft part is the
spec's own conditions (`score_fn`, e.g. a `touch` written inside `sample`) plus the
distance from the tool to the particles the constraints name. The best candidate is
kept; optionally it is refined by a few gradient steps on the soft score (only while
it stays collision-free).

Sampling works on a small parameter vector p, the same for every tool: p[0:3] the
tool centre, p[3:6] its XYZ Euler angles, and for two-body tools p[6] the opening
(the distance between the bodies' centres along the tool's local x). `params_to_pose`
maps p to the tool's own pose vector q (see `jaxvl.sim.tools`): equal for a rigid
tool and the gripper; for the double pushers (two independent 6-DoF bodies) both
bodies get p's rotation and sit at -/+ p[6]/2 along its local x, facing each other.
"""

from __future__ import annotations

import dataclasses
import itertools

import jax
import jax.numpy as jnp
import numpy as np

from jaxvl.sim import ToolSpec, tool_sdf

# Tool-centre limits, a fixed margin inside the unit box (not the simulator's particle domain
# [bound dx, 1 - bound dx], which is 0.047 at 64^3 and 0.094 at 32^3): tools may reach past it.
_LO, _HI = 0.06, 0.94
COLLISION_PENALTY = 1e3


@dataclasses.dataclass
class PoseBox:
    """Per-coordinate bounds of the tool pose vector; lo == hi fixes a coordinate."""

    lo: np.ndarray
    hi: np.ndarray

    def fix(self, i: int, v: float):
        self.lo[i] = self.hi[i] = v

    def set_range(self, i: int, a: float, b: float):
        self.lo[i], self.hi[i] = min(a, b), max(a, b)


@dataclasses.dataclass
class SampleResult:
    """The chosen pose and how it was found."""

    q: np.ndarray
    score: float
    collision_free: bool
    min_sdf: float
    n_candidates: int
    n_feasible: int
    others: np.ndarray | None = None  # (k, pose_dim) runner-up poses (`n_starts` > 1)
    grasp_axis: str | None = None  # the world axis the fingers close along (a grasp only)


# How far above its object's top `above(...)` puts the tool's lowest point (the tool's
# centre: that plus its half height), the least and the most.
ABOVE_BAND = (0.005, 0.04)


def _extent(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    lo, hi = x.min(0), x.max(0)
    return lo, hi, 0.5 * (lo + hi)


def tool_half_extent(spec: ToolSpec) -> np.ndarray:
    """(3,) half size of the tool's bodies in their rest frame (a bound, not exact)."""
    half = np.zeros(3)
    for b in spec.bodies:
        size = np.asarray(b.size, np.float64)
        if b.kind == "box":
            h = size[:3]
        elif b.kind == "sphere":
            h = np.full(3, size[0])
        else:  # capsule / cylinder along body y: (r, h)
            h = np.array([size[0], size[1] + (size[0] if b.kind == "capsule" else 0.0), size[0]])
        half = np.maximum(half, h)
    return half


def _is_gripper_like(spec: ToolSpec) -> bool:
    return spec.layout in ("gripper", "pair")


def param_dim(spec: ToolSpec) -> int:
    return 7 if _is_gripper_like(spec) else 6


def default_params(spec: ToolSpec) -> np.ndarray:
    q = np.asarray(spec.default_pose, np.float64)
    if spec.layout != "pair":
        return q.copy()
    centre = 0.5 * (q[0:3] + q[6:9])
    return np.concatenate([centre, q[3:6], [np.linalg.norm(q[6:9] - q[0:3])]])


def params_to_pose(spec: ToolSpec, p: jax.Array) -> jax.Array:
    """Sampling parameters (param_dim,) -> the tool's pose vector (pose_dim,).

    A gripper's gap is drawn from [0.02, 0.3] but stops at `spec.min_gap` (0.06), where
    the fingers touch: a draw below it starts the fingers at the stop. (It started them
    inside each other, and the first step opened them by up to 0.04 at once; only draws
    without a `grasp`, the "- Sample" ablation's, reach it.)"""
    if spec.layout == "gripper" and spec.min_gap is not None:
        return p.at[6].set(jnp.maximum(p[6], jnp.asarray(spec.min_gap, p.dtype)))
    if spec.layout != "pair":
        return p
    from jaxvl.geom import euler_to_matrix

    R = euler_to_matrix(p[3:6])
    off = R[:, 0] * (0.5 * p[6])
    return jnp.concatenate([p[0:3] - off, p[3:6], p[0:3] + off, p[3:6]])


def _grasp_size(constraints, x0: np.ndarray) -> np.ndarray | None:
    for c in constraints:
        if c.kind == "grasp":
            px = x0 if c.mask is None else x0[np.asarray(c.mask, bool)]
            if len(px):
                lo, hi, _ = _extent(px)
                return hi - lo
    return None


def grasp_axes(spec: ToolSpec, constraints, x0: np.ndarray) -> list[str | None]:
    """The fingers' closing axes to try for a `grasp`, preferred first; [None] if no grasp.

    The preferred axis is across the part's thinner horizontal side. It is only a guess:
    a part attached to the rest of its object along that axis (a rope's end, the front
    strip of a block) cannot be straddled there, because one finger would sit inside the
    object. So the other horizontal axis is the fallback when the first yields no
    collision-free candidate. A program that fixes or turns the pitch chooses the axis
    itself, and only that one is tried.
    """
    size = _grasp_size(constraints, x0)
    if size is None or not _is_gripper_like(spec):
        return [None]
    # An explicit angle about the vertical (pitch, Euler index 4) in the same sample
    # decides: `pitch() < c` keeps the fingers' axis on x, `pitch() > c` (c >= pi/4)
    # turns it onto z. The gap is then sized across the part along that axis.
    for c in constraints:
        if c.kind == "fix_pitch":
            return ["z" if abs(float(c.value or 0.0)) >= np.pi / 4 else "x"]
        if c.kind == "turn" and int(c.axis) == 1 and float(c.value) >= np.pi / 4:
            return ["z"]
    first = "z" if size[2] < size[0] * 0.8 else "x"
    return [first, "x" if first == "z" else "z"]


def pose_box(spec: ToolSpec, constraints, x0: np.ndarray, grasp_axis: str | None = None) -> PoseBox:
    """Bounds of the tool pose implied by the sample spec's constraints.

    With no constraint, the tool's centre ranges over the particles' bounding box
    widened by 0.1 (above the floor, below 0.9), rotation is the tool's rest rotation,
    and the gap (two-body tools) ranges from closed to wide open. `grasp_axis` ("x" or
    "z") is the world axis a gripper's fingers close along for a `grasp`; None takes
    the first of `grasp_axes`.
    """
    d = param_dim(spec)
    q0 = default_params(spec)
    box = PoseBox(q0.copy(), q0.copy())
    th = tool_half_extent(spec)
    lo, hi, _ = _extent(x0) if len(x0) else (np.full(3, 0.3), np.full(3, 0.7), None)
    for i in (0, 2):
        box.set_range(i, max(lo[i] - 0.1, _LO), min(hi[i] + 0.1, _HI))
    box.set_range(1, max(th[1] + 0.01, _LO), min(hi[1] + 0.15, 0.9))
    if _is_gripper_like(spec):
        box.set_range(6, 0.02 if spec.layout == "gripper" else 0.1, 0.3 if spec.layout == "gripper" else 0.6)

    for c in constraints:
        kind = c.kind
        m = None if c.mask is None else np.asarray(c.mask, bool)
        if m is not None and not m.any():
            raise ValueError(f"sample constraint {kind!r} refers to an empty set of particles")
        px = x0[m] if m is not None else x0
        clo, chi, ccen = _extent(px)
        size = chi - clo
        if kind == "grasp":
            # Centre on the part, fingers open around it along the tool's local x.
            for i in (0, 2):
                box.set_range(i, ccen[i] - 0.15 * size[i], ccen[i] + 0.15 * size[i])
            box.set_range(1, max(clo[1] + 0.25 * size[1], th[1] * 0.5 + 0.01), ccen[1] + 0.25 * size[1])
            if _is_gripper_like(spec):
                finger = 2 * np.asarray(spec.bodies[0].size)[0]
                axis = grasp_axis or grasp_axes(spec, constraints, x0)[0]
                if axis not in ("x", "z"):
                    raise ValueError(f"grasp_axis must be 'x' or 'z', not {axis!r}")
                if axis == "z":  # local x (the fingers' axis) turned onto world z
                    box.fix(5, 0.0)
                    box.fix(4, np.pi / 2)
                # Across the fingers: the part's z size, or (closing along x) its larger
                # horizontal size, so a part wider in z than in x still fits between them.
                across = size[2] if axis == "z" else max(size[0], size[2])
                box.set_range(6, across + finger + 0.01, across + finger + 0.06)
        elif kind == "above":
            for i in (0, 2):
                box.set_range(i, ccen[i] - 0.3 * size[i], ccen[i] + 0.3 * size[i])
            box.set_range(1, chi[1] + th[1] + ABOVE_BAND[0], chi[1] + th[1] + ABOVE_BAND[1])
        elif kind == "set_center":
            axes = (0, 1, 2) if c.axis is None else (int(c.axis),)
            for i in axes:
                box.fix(i, float(ccen[i]))
        elif kind in ("set_x", "set_y", "set_z"):
            box.fix("xyz".index(kind[-1]), float(c.value))
        elif kind in ("fix_roll", "fix_pitch", "fix_yaw"):
            box.fix(3 + ("fix_roll", "fix_pitch", "fix_yaw").index(kind), float(c.value or 0.0))
        elif kind == "vertical":
            box.fix(3, 0.0)
            box.fix(5, 0.0)
        elif kind == "horizontal":
            box.fix(3, 0.0)
            box.fix(5, np.pi / 2)
        elif kind == "turn":
            i = 3 + int(c.axis)
            a = float(c.value)
            box.set_range(i, q0[i] + a, q0[i] + max(a, np.pi / 2))
        elif kind in ("touch", "near"):
            for i in (0, 2):
                box.set_range(i, clo[i] - 0.05, chi[i] + 0.05)
        else:
            raise ValueError(
                f"sample constraint {kind!r} is unknown to the sampler; known: grasp, above, "
                "set_center, set_x/y/z, fix_roll/pitch/yaw, turn, vertical, horizontal, touch"
            )
    for i in range(3):
        box.lo[i], box.hi[i] = np.clip(box.lo[i], _LO, _HI), np.clip(box.hi[i], _LO, _HI)
    box.lo, box.hi = np.minimum(box.lo, box.hi), np.maximum(box.lo, box.hi)
    assert box.lo.shape == (d,)
    return box


def make_score_fn(spec: ToolSpec, sample_spec, x0: jax.Array, clearance: float,
                  target_mask: np.ndarray | None = None):
    """p -> (score, min_sdf) for one candidate; vmap it over candidates.

    The distance part pulls every tool body towards the particles the constraints name,
    or, when they name none, towards `target_mask` (the objects the stage's objective
    touches), as DiffVL's sampler scored the distance to the object.
    """
    masks = [np.asarray(c.mask, bool) for c in sample_spec.constraints if c.mask is not None]
    if not masks and target_mask is not None and np.asarray(target_mask).any():
        masks = [np.asarray(target_mask, bool)]
    target = np.any(np.stack(masks), 0) if masks else None
    target = None if target is None else jnp.asarray(target)

    def score(p):
        q = params_to_pose(spec, p)
        d = tool_sdf(spec, q, x0)  # (B, n)
        min_sdf = jnp.min(d)
        collide = min_sdf < clearance
        s = COLLISION_PENALTY * collide + 1e2 * jnp.maximum(clearance - min_sdf, 0.0)
        if target is not None:
            near = jnp.min(jnp.where(target[None, :], d, jnp.inf), axis=1)  # per body
            s = s + jnp.sum(jnp.maximum(near - clearance, 0.0))
        if sample_spec.score_fn is not None:
            s = s + sample_spec.score_fn(x0, q)
        return s, min_sdf

    return score


def sample_pose(
    spec: ToolSpec,
    sample_spec,
    x0: np.ndarray,
    key: jax.Array,
    n: int = 1000,
    clearance: float = 0.005,
    refine_steps: int = 0,
    refine_lr: float = 0.005,
    target_mask: np.ndarray | None = None,
    n_starts: int = 1,
    start_tol: float = 0.01,
    start_sep: float = 0.03,
) -> SampleResult:
    """Draw n candidate poses inside the constraints' box, score all in one vmap, keep the best.

    `target_mask` (n,) bool: particles to approach when the constraints name none.
    `n_starts` > 1 also returns up to n_starts - 1 runner-ups in `others`: collision-free
    candidates whose score is within `start_tol` of the best (the program's conditions hold
    about as well) and whose centres lie at least `start_sep` from every pose kept before
    (so they are different starts, not the same one twice), best first.
    """
    x0 = np.asarray(x0, np.float32)
    score = make_score_fn(spec, sample_spec, jnp.asarray(x0), clearance, target_mask)
    score_all = jax.jit(jax.vmap(score))
    tried = None
    # A grasp tries its closing axes in turn (see `grasp_axes`); every other spec has one box.
    for a, axis in enumerate(grasp_axes(spec, sample_spec.constraints, x0)):
        box_a = pose_box(spec, sample_spec.constraints, x0, grasp_axis=axis)
        lo, hi = jnp.asarray(box_a.lo, jnp.float32), jnp.asarray(box_a.hi, jnp.float32)
        u = jax.random.uniform(key if a == 0 else jax.random.fold_in(key, a),
                               (n, param_dim(spec)), jnp.float32)
        cand_a = lo[None, :] + (hi - lo)[None, :] * u
        scores_a, sdf_a = score_all(cand_a)
        scores_a = np.asarray(scores_a)
        feasible_a = bool(np.any(np.asarray(sdf_a) >= clearance))
        if tried is None or feasible_a or np.nanmin(scores_a) < np.nanmin(tried[2]):
            box, cand, scores, min_sdf, axis_used = box_a, cand_a, scores_a, sdf_a, axis
            tried = (box, cand, scores)
        if feasible_a:
            break
    n_tried = n * (a + 1)
    i = int(np.nanargmin(scores))
    q, best, best_sdf = np.asarray(cand[i]), float(scores[i]), float(min_sdf[i])
    if refine_steps:
        grad = jax.jit(jax.grad(lambda q: score(q)[0]))
        for _ in range(refine_steps):
            q_new = np.clip(q - refine_lr * np.asarray(grad(jnp.asarray(q))), box.lo, box.hi)
            s_new, sdf_new = score(jnp.asarray(q_new, jnp.float32))
            if float(s_new) < best and float(sdf_new) >= clearance:
                q, best, best_sdf = q_new.astype(np.float32), float(s_new), float(sdf_new)
    others = None
    if n_starts > 1:
        cand_np, feasible = np.asarray(cand), np.asarray(min_sdf) >= clearance
        kept, picked = [q[:3]], []
        for j in np.argsort(scores, kind="stable"):
            if len(picked) == n_starts - 1 or scores[j] > best + start_tol:
                break
            if feasible[j] and min(np.linalg.norm(cand_np[j, :3] - c) for c in kept) >= start_sep:
                kept.append(cand_np[j, :3])
                picked.append(cand_np[j])
        others = np.zeros((len(picked), spec.pose_dim), np.float32)
        for r, p in enumerate(picked):
            others[r] = np.asarray(params_to_pose(spec, jnp.asarray(p)))
    return SampleResult(
        q=np.asarray(params_to_pose(spec, jnp.asarray(q, jnp.float32))),
        score=best,
        collision_free=best_sdf >= clearance,
        min_sdf=best_sdf,
        n_candidates=n_tried,
        n_feasible=int(np.sum(np.asarray(min_sdf) >= clearance)),
        others=others,
        grasp_axis=axis_used,
    )


def approach_path(
    spec: ToolSpec,
    q_from: np.ndarray | None,
    q_to: np.ndarray,
    x: np.ndarray,
    clearance: float = 0.005,
    n_check: int = 32,
) -> tuple[list[np.ndarray], bool]:
    """A collision-free approach: lift, move over, descend; checked against the particles.

    Returns the waypoints (including both ends) and whether every checked pose along
    the path is collision-free. `q_from` is this tool's previous pose; with none (the
    first stage, or a stage that takes another tool, whose pose is not this one's), the
    tool comes straight down from a safe height above its target: two waypoints.
    """
    x = jnp.asarray(x, jnp.float32)
    # high enough for the tool at any angle (a tilted knife reaches further down than its
    # upright half height; one lifted by that alone still met the dough's top)
    reach = float(np.linalg.norm(tool_half_extent(spec)))
    safe_y = float(min(np.max(np.asarray(x)[:, 1]) + reach + 0.03, 0.92))
    q_to = np.asarray(q_to, np.float32)
    if q_from is not None and np.shape(q_from) != q_to.shape:
        q_from = None  # a tool of another pose layout: not this one's pose either
    ys = [1, 7] if spec.layout == "pair" else [1]
    up_to = q_to.copy()
    for i in ys:
        up_to[i] = max(safe_y, q_to[i])
    if q_from is None:
        waypoints = [up_to, q_to]
    else:
        q_from = np.asarray(q_from, np.float32)
        up_from = q_from.copy()  # straight up, as it was: it turns (and opens) up there
        for i in ys:
            up_from[i] = max(safe_y, q_from[i])
        waypoints = [q_from, up_from, up_to, q_to]
    t = np.linspace(0.0, 1.0, n_check, dtype=np.float32)[:, None]
    poses = np.concatenate([a[None] * (1 - t) + b[None] * t for a, b in itertools.pairwise(waypoints)])
    d = np.asarray(jax.vmap(lambda q: jnp.min(tool_sdf(spec, q, x)))(jnp.asarray(poses)))
    if q_from is None:  # a descent from a safe height starts in free air
        return waypoints, bool(np.all(d >= clearance))
    # The lift out of the previous pose starts in the particles by design (the tool was
    # manipulating: a knife in its cut, a pusher pressed into the dough, a gripper round
    # its cube) and rises out of them the way it went in, a few millimetres deeper on
    # the way at most, so only the travel and the descent are checked. (The whole lift
    # was once checked but its first pose, and a tool that had just done its job was
    # reported as colliding on the way up.)
    ok = bool(np.all(d[n_check:] >= clearance))
    return waypoints, ok


__all__ = ["PoseBox", "SampleResult", "approach_path", "default_params", "grasp_axes", "param_dim",
           "params_to_pose", "pose_box", "sample_pose"]
