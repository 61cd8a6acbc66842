"""Rigid tools as data: bodies, pose layout, action scaling.

A tool is a `ToolSpec` (static, hashable): a tuple of rigid bodies (`BodySpec(kind, size)`),
one friction coefficient, and a pose layout that maps the tool pose vector q to one world
pose per body. Shapes are the analytic SDFs of `jaxvl.geom`, in the body frame:

- "box": size = half extents (hx, hy, hz). The original's box SDF used its `size` argument
  as the half extents (`q = |p| - size`), so the preset numbers of ANCHORS.md are half
  extents here too: the knife (0.02, 0.1, 0.2) is 0.04 x 0.2 x 0.4 in full.
- "capsule": size = (r, h), segment of half length h along the body y axis. The original's
  rolling pin (r 0.03, h 0.3) passes h as the full segment length, so its preset is
  (0.03, 0.15) here.
- "sphere": size = (r,); "cylinder": size = (r, h), radius r and half height h along y.

Pose layouts (`ToolSpec.layout`):
- "rigid": q = [x, y, z, rx, ry, rz] (6-D), all bodies at the same pose.
- "gripper": q = [x, y, z, rx, ry, rz, gap] (7-D); the two fingers sit at -gap/2 and +gap/2
  along the tool's local x axis (gap = distance between finger centres).
- "pair": q = two 6-D poses back to back (12-D), one per body (double pushers).

Rotations are XYZ Euler angles, R = Rz @ Ry @ Rx (`jaxvl.geom.euler_to_matrix`). An action
a in [-1, 1]^action_dim changes the pose by `action_scale * a` per env step (0.015 for
translations and the gap, 0.05 rad for rotations, as the original), spread linearly over
the substeps by the simulator. `apply_action` does not clip actions: keep them in [-1, 1]
(the solver clamps them, as the original's optimiser did).

The gripper's gap stops at `ToolSpec.min_gap`, where the fingers touch (twice a finger's
half width along the closing axis). The original left the gap unbounded, and optimised
grasps closed the fingers into and through each other (negative gaps), gripping by
interpenetration; a physical gripper cannot. Past the stop the gap's gradient is zero, as
at any hard stop. The double pushers' plates are independent poses and are not bounded.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxvl.geom import SDF_KINDS, euler_to_matrix

_T, _R = 0.015, 0.05  # per env step: translation (and gap), rotation


@struct.dataclass
class BodySpec:
    """One rigid body: SDF kind ("box", "capsule", "sphere", "cylinder") and its size."""

    kind: str = struct.field(pytree_node=False)
    size: tuple = struct.field(pytree_node=False)

    def __post_init__(self):
        n_size = {"box": 3, "capsule": 2, "sphere": 1, "cylinder": 2}
        if self.kind not in n_size:
            raise ValueError(
                f"body kind {self.kind!r} is unknown; expected one of {sorted(n_size)}"
            )
        if len(self.size) != n_size[self.kind] or min(self.size) <= 0:
            raise ValueError(
                f"body {self.kind!r} needs {n_size[self.kind]} positive sizes, got {self.size}"
            )


@struct.dataclass
class ToolSpec:
    """A tool: static description (hashable; changing it recompiles).

    Attributes:
        name: canonical name (a key of `TOOLS`).
        bodies: tuple of `BodySpec`.
        friction: Coulomb friction of every body of the tool.
        pose_dim: length of the pose vector q.
        action_dim: length of an action (= pose_dim for every preset).
        action_scale: (action_dim,) pose change per env step for an action of 1.
        default_pose: (pose_dim,) a pose above the middle of the floor.
        layout: "rigid", "gripper" or "pair" (see the module docstring).
    """

    name: str = struct.field(pytree_node=False)
    bodies: tuple = struct.field(pytree_node=False)
    friction: float = struct.field(pytree_node=False)
    pose_dim: int = struct.field(pytree_node=False)
    action_dim: int = struct.field(pytree_node=False)
    action_scale: tuple = struct.field(pytree_node=False)
    default_pose: tuple = struct.field(pytree_node=False)
    layout: str = struct.field(pytree_node=False, default="rigid")

    def __post_init__(self):
        need = {"rigid": 6, "gripper": 7, "pair": 12}
        if self.layout not in need:
            raise ValueError(f"tool {self.name!r}: layout {self.layout!r} is unknown")
        if self.pose_dim != need[self.layout]:
            raise ValueError(
                f"tool {self.name!r}: layout {self.layout} needs pose_dim {need[self.layout]}"
            )
        n_bodies = {"rigid": None, "gripper": 2, "pair": 2}[self.layout]
        if n_bodies is not None and len(self.bodies) != n_bodies:
            raise ValueError(f"tool {self.name!r}: layout {self.layout} needs {n_bodies} bodies")
        if len(self.action_scale) != self.action_dim or len(self.default_pose) != self.pose_dim:
            raise ValueError(f"tool {self.name!r}: action_scale / default_pose have wrong lengths")

    @property
    def n_bodies(self) -> int:
        return len(self.bodies)

    @property
    def min_gap(self) -> float | None:
        """Gripper: the gap at which the fingers touch (2 x finger half width); else None."""
        if self.layout != "gripper":
            return None
        return 2.0 * float(self.bodies[0].size[0])


def _rigid(name, body, friction, pose=(0.5, 0.3, 0.5, 0.0, 0.0, 0.0)):
    return ToolSpec(
        name=name,
        bodies=(body,),
        friction=friction,
        pose_dim=6,
        action_dim=6,
        action_scale=(_T,) * 3 + (_R,) * 3,
        default_pose=tuple(pose),
    )


def _pair(name, body, friction):
    pose = (0.3, 0.3, 0.5, 0.0, 0.0, 0.0, 0.7, 0.3, 0.5, 0.0, 0.0, 0.0)
    return ToolSpec(
        name=name,
        bodies=(body, body),
        friction=friction,
        pose_dim=12,
        action_dim=12,
        action_scale=((_T,) * 3 + (_R,) * 3) * 2,
        default_pose=pose,
        layout="pair",
    )


_FINGER = BodySpec("box", (0.03, 0.08, 0.03))
_LARGE = BodySpec("box", (0.02, 0.2, 0.2))

# Friction: knife 0, gripper 1, board 5 are the original's presets (ANCHORS.md); the
# original gives none for the pusher / finger / rolling pin / double pushers, which use 1.
TOOLS: dict[str, ToolSpec] = {
    "gripper": ToolSpec(
        name="gripper",
        bodies=(_FINGER, _FINGER),
        friction=1.0,
        pose_dim=7,
        action_dim=7,
        action_scale=(_T,) * 3 + (_R,) * 3 + (_T,),
        default_pose=(0.5, 0.3, 0.5, 0.0, 0.0, 0.0, 0.2),
        layout="gripper",
    ),
    "knife": _rigid("knife", BodySpec("box", (0.02, 0.1, 0.2)), 0.0),
    "board": _rigid("board", BodySpec("box", (0.15, 0.03, 0.15)), 5.0),
    "pusher": _rigid("pusher", BodySpec("box", (0.03, 0.06, 0.03)), 1.0),
    "finger": _rigid("finger", BodySpec("box", (0.03, 0.06, 0.03)), 1.0),
    # Horizontal by default: the capsule's body y axis turned onto the world x axis.
    "rolling_pin": _rigid(
        "rolling_pin",
        BodySpec("capsule", (0.03, 0.15)),
        1.0,
        pose=(0.5, 0.3, 0.5, 0.0, 0.0, float(jnp.pi / 2)),
    ),
    "double_pushers": _pair("double_pushers", _LARGE, 1.0),
    "large_fingers": _pair("large_fingers", _LARGE, 1.0),
}


def get_tool(name: str) -> ToolSpec:
    """The preset called `name`; spaces and dashes count as underscores ("rolling pin")."""
    key = name.strip().lower().replace(" ", "_").replace("-", "_")
    if key not in TOOLS:
        raise ValueError(f"tool {name!r} is unknown; expected one of {sorted(TOOLS)}")
    return TOOLS[key]


def tool_body_poses(spec: ToolSpec, q: jax.Array) -> tuple[jax.Array, jax.Array]:
    """World pose of every body. q: (pose_dim,). Returns pos (B, 3), rot (B, 3, 3)."""
    if spec.layout == "pair":
        poses = [q[0:6], q[6:12]]
        pos = jnp.stack([p[:3] for p in poses])
        rot = jnp.stack([euler_to_matrix(p[3:6]) for p in poses])
        return pos, rot
    R = euler_to_matrix(q[3:6])
    centre = q[:3]
    if spec.layout == "gripper":
        half = 0.5 * q[6]
        zero = jnp.zeros_like(half)
        offsets = jnp.stack([jnp.stack([-half, zero, zero]), jnp.stack([half, zero, zero])])
        pos = centre[None, :] + offsets @ R.T
        return pos, jnp.stack([R, R])
    B = spec.n_bodies
    return jnp.broadcast_to(centre, (B, 3)), jnp.broadcast_to(R, (B, 3, 3))


def body_sdf_local(body: BodySpec, p: jax.Array) -> jax.Array:
    """SDF of one body at a body-frame point p (3,). Returns ()."""
    fn = SDF_KINDS[body.kind]
    size = [jnp.asarray(s, p.dtype) for s in body.size]
    if body.kind == "box":
        return fn(p, jnp.stack(size))
    return fn(p, *size)


def tool_sdf(spec: ToolSpec, q: jax.Array, points: jax.Array) -> jax.Array:
    """Signed distance of each body at world points. q: (pose_dim,); points: (n, 3).

    Returns (B, n); negative inside a body.
    """
    pos, rot = tool_body_poses(spec, q)
    out = []
    for b, body in enumerate(spec.bodies):
        local = (points - pos[b][None, :]) @ rot[b]  # rows: R^T (p - pos)
        out.append(jax.vmap(lambda p, body=body: body_sdf_local(body, p))(local))
    return jnp.stack(out)


def apply_action(spec: ToolSpec, q: jax.Array, action: jax.Array) -> jax.Array:
    """Pose after one env step: q + action_scale * action, the gripper's gap held at or
    above `spec.min_gap`. q: (pose_dim,); action: (action_dim,)."""
    scale = jnp.asarray(spec.action_scale, q.dtype)
    q_next = q + scale * action.astype(q.dtype)
    if spec.layout == "gripper":
        q_next = q_next.at[6].set(jnp.maximum(q_next[6], jnp.asarray(spec.min_gap, q.dtype)))
    return q_next
