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

It is off by default because it is not better everywhere. Version 2 helped
`move_over_wall`, `move_pick_place` and `wind_cross` at 100 iterations and hurt
`move_stack` (the fingers ended less than a grid cell above the box, and the optimum
moved the box) and `wind_post` (the rope end's goal is beside the post, so the descent
stopped above it and dropped the end from 0.14). Version 3 answers both: every
clearance counts the grid (a body within 1.5 cells of a finger shares grid nodes with it,
so in MPM it is touched), the lift clears the fingers' bottoms as well as the part's,
and a script that cannot bring the part within `RELEASE_MAX` of its goal height is not
used at all (zeros, with the reason in the info). benchmarks/RESULTS.md has the table.
"""

from __future__ import annotations

import numpy as np

from jaxvl.geom.sdf import euler_to_matrix
from jaxvl.sim import ToolSpec

INITS = ("zero", "grasp")
# Bumped whenever the script changes: results record it, so a changed script re-solves.
# v1 lowered the part to its goal height whatever lay under the fingers; v2 stopped the
# descent FINGER_CLEAR above what lay under them, in metres only, and lifted only the
# part's bottom clear of the rest.
GRASP_VERSION = 3
GRASP_SQUEEZE = 0.03  # final gap this far inside touching the part (as the demonstrations)
LIFT_CLEAR = 0.04     # the part and the fingers this far (plus NODE_REACH cells) above the
                      # highest other particle
LIFT_MIN = 0.05       # lift at least this much
FINGER_CLEAR = 0.01   # the descent stops this far (plus NODE_REACH cells) above what the
                      # fingers would land on
# MLS-MPM's quadratic B-spline reaches 1.5 cells: a particle within that of a grid node the
# fingers move is moved by them, so every clearance gets this many cells on top.
NODE_REACH = 1.5
# A part the fingers cannot bring nearer its goal height than this many cells is not
# scripted: dropped from higher it lands anywhere. Set between the cases seen at 32^3:
# multi_dumpling's filling and multi_tower's second block are let go 0.075 and 0.083 above
# their goals (onto dough a finger may graze), wind_post's rope end 0.21 beside a post and
# deform_pinch's pinched part 0.17 (the rest of the dough is under the fingers).
RELEASE_MAX = 3.0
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
                  mask: np.ndarray, horizon: int, carried: np.ndarray | None = None,
                  dx: float | None = None) -> tuple[np.ndarray, dict]:
    """A scripted pick-and-place of the masked particles, as (horizon, 7) actions.

    Args:
        spec: the gripper's ToolSpec (layout "gripper").
        q0: (7,) the sampled pose [x, y, z, rx, ry, rz, gap].
        x_start, goal_x: (n, 3) particles at the stage start and in its goal.
        mask: (n,) bool, the grasped particles.
        horizon: env steps.
        carried: (n,) bool, the particles that move with the grasp (default: mask; pass
            the whole object when a part of it is grasped). The fingers may land only on
            particles outside it: the descent stops FINGER_CLEAR (plus the grid reach)
            above the highest of those under either finger's box at the goal.
        dx: the simulation's cell size. Every clearance gets NODE_REACH cells on top, since
            a particle that near a finger shares grid nodes with it. None: metres only.

    Returns:
        (actions in [-1, 1], info: the script's steps and distances; "release_above" is
        how far above its goal height the part is let go). A script longer than the
        horizon is cut at the horizon.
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
    reach = 0.0 if dx is None else NODE_REACH * float(dx)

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
    # Lift the lower of the part's bottom and the fingers' bottoms clear of everything
    # else (fingers reaching below a held cube would otherwise sweep through what it passes
    # over), and the part's bottom clear of its goal height.
    part_bottom, finger_bottom = float(part[:, 1].min()), float(q0[1] - ext[1])
    low = min(part_bottom, finger_bottom) if len(rest) else part_bottom
    lift = max(LIFT_MIN, goal[:, 1].min() + LIFT_CLEAR - part_bottom)
    if len(rest):
        lift = max(lift, float(rest[:, 1].max()) + LIFT_CLEAR + reach - low)
    steps += _segment(1, lift, 7, t_scale, SPEED)
    d = goal.mean(0) - part.mean(0)
    n_xz = int(np.ceil(max(abs(d[0]), abs(d[2])) / (t_scale * SPEED)))
    for _ in range(n_xz):
        a = np.zeros(7)
        a[0], a[2] = d[0] / (n_xz * t_scale), d[2] / (n_xz * t_scale)
        steps.append(a)
    drop = part_bottom + lift - goal[:, 1].min()
    carried = mask if carried is None else (np.asarray(carried, bool) | mask)
    support = x[~carried]
    blocked_by = 0
    if len(support):
        # each finger's box where the script ends it, widened by the grid reach: the
        # fingers sit gap_target / 2 out along the closing axis either side of the pose
        end = q0[[0, 2]] + d[[0, 2]]
        near = np.zeros(len(support), bool)
        for side in (-1.0, 1.0):
            centre = end + side * axis[[0, 2]] * gap_target / 2
            near |= np.all(np.abs(support[:, [0, 2]] - centre) <= ext[[0, 2]] + reach, axis=1)
        if near.any():
            bottom = finger_bottom + lift  # the fingers' bottom once lifted
            stop = bottom - (support[near, 1].max() + FINGER_CLEAR + reach)
            if stop < drop:
                drop, blocked_by = stop, int(near.sum())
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
            "horizon": horizon, "drop": float(drop), "blocked_by": blocked_by,
            "release_above": float(part_bottom + lift - drop - goal[:, 1].min()),
            "cut": len(steps) > horizon, "close_steps": n_close,
            "gap_target": gap_target, "lift": float(lift), "carry": [float(d[0]), float(d[2])]}
    return np.clip(out, -1.0, 1.0), info


def initial_actions(init: str, spec: ToolSpec, sample_spec, q0, x_start, goal_x,
                    horizon: int, carried: np.ndarray | None = None, *,
                    dx: float) -> tuple[np.ndarray | None, dict]:
    """The optimiser's first actions for `SolveConfig.init` (None: zeros, the original).

    "grasp" applies to gripper stages whose `sample(...)` grasps an object and whose script
    can finish: it must fit the horizon and let the part go within RELEASE_MAX cells of
    its goal height. Every other stage starts from zeros, and the info says why.
    `carried`, `dx`: see `grasp_actions` (the solver passes the objects the program's
    touch() terms name and the simulation's cell size).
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
    actions, info = grasp_actions(spec, q0, x_start, goal_x, mask, horizon, carried, dx)
    if info["cut"]:
        return None, {"init": "zero", "why": f"the grasp script needs {info['script_steps']} "
                                             f"steps, the stage has {horizon}", "script": info}
    limit = RELEASE_MAX * dx
    if info["release_above"] > limit:
        return None, {"init": "zero", "why": f"the fingers would land on something "
                                             f"({info['blocked_by']} particles) and let the "
                                             f"part go {info['release_above']:.3f} above its "
                                             f"goal height (more than {limit:.3f})",
                      "script": info}
    return actions, info
