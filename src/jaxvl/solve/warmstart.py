"""Initial actions for the trajectory optimiser other than the original's zeros.

`SolveConfig.init = "grasp"` starts a gripper stage whose `sample(...)` grasps an object
from a scripted pick-and-place instead of from standing still:

1. close the fingers until they squeeze the grasped part (`GRASP_SQUEEZE` past touching);
2. lift it clear of everything else and of its goal height;
3. carry it over its goal centroid (x and z);
4. lower it onto its goal height, the last bit slowly;
5. open the fingers, then hold still for the rest of the horizon.

Why: from zero actions the gradient has to discover, all at once, that the fingers must
close before a lift moves anything, and that the lift must come before the carry. On
`multi_dumpling`'s gripper stage (put the filling on the flattened dough) 60 Adam
iterations from zeros ended further from the goal than the stage began (IoU 0.544 to
0.437, best loss 3.9); from this start they reached 0.805. The script uses only what the
stage already knows: the sampled pose, the grasped particles, their goal positions and
the other particles' heights. The optimiser then owns every action.

It is off by default because it is not better everywhere: at 100 iterations it helps
`move_over_wall`, `move_pick_place` and `wind_cross` and hurts `move_stack` (the fingers
end less than a grid cell above the box, and the optimum moves the box) and `wind_post`
(the rope end's goal is beside the post, so the descent stops above it). The README has
the table.
"""

from __future__ import annotations

import numpy as np

from jaxvl.geom.sdf import euler_to_matrix
from jaxvl.sim import ToolSpec

INITS = ("zero", "grasp")
# Bumped whenever the script changes: results record it, so a changed script re-solves.
# v1 lowered the part to its goal height whatever lay under the fingers.
GRASP_VERSION = 2
GRASP_SQUEEZE = 0.03  # final gap this far inside touching the part (as the demonstrations)
LIFT_CLEAR = 0.04     # the part's bottom this far above the highest other particle
LIFT_MIN = 0.05       # lift at least this much
FINGER_CLEAR = 0.01   # the descent stops this far above what the fingers would land on
OPEN = 0.04           # open the fingers by this much at the end
# Speeds as fractions of full speed, as the task set's demonstrations move: a faster carry
# flings a rubber cube out of the fingers when they stop, a faster landing bounces it.
SPEED = 0.8           # lift, carry and most of the descent
LAND_SLOW, LAND_SPEED, LAND_HOLD = 0.04, 0.2, 3  # the last 0.04 down slowly, then hold 3 steps
OPEN_SPEED = 0.5


def grasp_mask(sample_spec) -> np.ndarray | None:
    """The particles the stage's `sample(...)` grasps, or None when it grasps nothing."""
    for c in sample_spec.constraints:
        if c.kind == "grasp" and c.mask is not None:
            return np.asarray(c.mask, bool)
    return None


def _segment(dim: int, dist: float, adim: int, scale: float, speed: float = 1.0) -> list:
    """Constant actions on one coordinate that move it by dist at `speed` x full speed."""
    if abs(dist) < 1e-6:
        return []
    n = int(np.ceil(abs(dist) / (scale * speed)))
    a = np.zeros(adim)
    a[dim] = dist / (n * scale)
    return [a] * n


def grasp_actions(spec: ToolSpec, q0: np.ndarray, x_start: np.ndarray, goal_x: np.ndarray,
                  mask: np.ndarray, horizon: int, carried: np.ndarray | None = None
                  ) -> tuple[np.ndarray, dict]:
    """A scripted pick-and-place of the masked particles, as (horizon, 7) actions.

    Args:
        spec: the gripper's ToolSpec (layout "gripper").
        q0: (7,) the sampled pose [x, y, z, rx, ry, rz, gap].
        x_start, goal_x: (n, 3) particles at the stage start and in its goal.
        mask: (n,) bool, the grasped particles.
        horizon: env steps.
        carried: (n,) bool, the particles that move with the grasp (default: mask; pass
            the whole object when a part of it is grasped). The fingers may land only on
            particles outside it: the descent stops FINGER_CLEAR above the highest of those
            under the fingers' footprint at the goal.

    Returns:
        (actions in [-1, 1], info: the script's steps and distances). A script longer than
        the horizon is cut at the horizon.
    """
    if spec.layout != "gripper":
        raise ValueError(f"the grasp warm start is for the gripper, not {spec.name!r}")
    mask = np.asarray(mask, bool)
    if not mask.any():
        raise ValueError("the grasp warm start needs at least one grasped particle")
    q0 = np.asarray(q0, np.float64)
    x = np.asarray(x_start, np.float64)
    g = np.asarray(goal_x, np.float64)
    part, goal, rest = x[mask], g[mask], x[~mask]
    t_scale, g_scale = float(spec.action_scale[0]), float(spec.action_scale[6])

    rot = np.asarray(euler_to_matrix(q0[3:6]), np.float64)
    axis = rot[:, 0]  # the fingers' closing axis
    proj = part @ axis
    half = np.asarray(spec.bodies[0].size, np.float64)  # a finger's half extents
    half_x = float(half[0])
    ext = np.abs(rot) @ half  # a finger's world-axis half extents
    touching = float(proj.max() - proj.min()) + 2 * half_x
    gap_target = max(touching - GRASP_SQUEEZE, float(spec.min_gap))

    steps = _segment(6, gap_target - q0[6], 7, g_scale)
    n_close = len(steps)
    top = max(rest[:, 1].max() if len(rest) else 0.0, goal[:, 1].min())
    lift = max(LIFT_MIN, top + LIFT_CLEAR - part[:, 1].min())
    steps += _segment(1, lift, 7, t_scale, SPEED)
    d = goal.mean(0) - part.mean(0)
    n_xz = int(np.ceil(max(abs(d[0]), abs(d[2])) / (t_scale * SPEED)))
    for _ in range(n_xz):
        a = np.zeros(7)
        a[0], a[2] = d[0] / (n_xz * t_scale), d[2] / (n_xz * t_scale)
        steps.append(a)
    drop = part[:, 1].min() + lift - goal[:, 1].min()
    carried = mask if carried is None else (np.asarray(carried, bool) | mask)
    support = x[~carried]
    if len(support):
        # the fingers' footprint where they end: gap_target / 2 out along the closing
        # axis either side of the carried pose, plus a finger's own half extent
        end = q0[[0, 2]] + d[[0, 2]]
        reach = np.abs(axis[[0, 2]]) * gap_target / 2 + ext[[0, 2]]
        near = np.all(np.abs(support[:, [0, 2]] - end) <= reach, axis=1)
        if near.any():
            bottom = q0[1] + lift - ext[1]  # the fingers' bottom once lifted
            drop = min(drop, bottom - (support[near, 1].max() + FINGER_CLEAR))
    drop = max(drop, 0.0)
    slow = min(LAND_SLOW, drop)
    steps += _segment(1, -(drop - slow), 7, t_scale, SPEED)
    steps += _segment(1, -slow, 7, t_scale, LAND_SPEED) + [np.zeros(7)] * LAND_HOLD
    steps += _segment(6, OPEN, 7, g_scale, OPEN_SPEED)

    out = np.zeros((horizon, 7), np.float32)
    used = min(len(steps), horizon)
    if used:
        out[:used] = np.asarray(steps[:used], np.float32)
    info = {"init": "grasp", "version": GRASP_VERSION, "script_steps": len(steps),
            "horizon": horizon, "drop": float(drop),
            "cut": len(steps) > horizon, "close_steps": n_close,
            "gap_target": gap_target, "lift": float(lift), "carry": [float(d[0]), float(d[2])]}
    return np.clip(out, -1.0, 1.0), info


def initial_actions(init: str, spec: ToolSpec, sample_spec, q0, x_start, goal_x,
                    horizon: int, carried: np.ndarray | None = None
                    ) -> tuple[np.ndarray | None, dict]:
    """The optimiser's first actions for `SolveConfig.init` (None: zeros, the original).

    "grasp" applies to gripper stages whose `sample(...)` grasps an object; every other
    stage starts from zeros, and the info says why. `carried`: see `grasp_actions` (the
    solver passes the objects the program's touch() terms name).
    """
    if init not in INITS:
        raise ValueError(f"init {init!r} is unknown; expected one of {list(INITS)}")
    if init == "zero":
        return None, {}
    if spec.layout != "gripper":
        return None, {"init": "zero", "why": f"the grasp warm start is for the gripper, "
                                             f"not {spec.name!r}"}
    mask = grasp_mask(sample_spec)
    if mask is None:
        return None, {"init": "zero", "why": "sample(...) grasps nothing"}
    return grasp_actions(spec, q0, x_start, goal_x, mask, horizon, carried)
