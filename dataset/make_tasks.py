"""Build the jaxvl task set: scenes from the builders, goals from scripted demonstrations.

Every task is made the way an annotator makes one in the GUI: place soft objects with the
scene builders, then move a tool through a scripted demonstration in the simulator
(`jaxvl.sim`, `SimConfig.reduced()`, the CPU scale) and save the end of each stage as the
next key frame. So every goal is reachable by construction, with the physics the solver
uses (`task.sim`).

A stage's success threshold comes from the demonstration: with i0 the IoU of the stage's
start against its goal and 1 the IoU the demonstration itself reaches, the threshold is
i0 + THRESHOLD_FRACTION * (1 - i0), rounded to two decimals: a solver must close that
fraction of the gap the demonstration closes.

Usage:
    python dataset/make_tasks.py                 # (re)write dataset/tasks/*
    python dataset/make_tasks.py --only NAME ... # some tasks
    python dataset/make_tasks.py --check         # regenerate into a temp dir and compare
    python dataset/make_tasks.py --list          # the names

The script is deterministic: builders are seeded, the simulation is run in fixed chunks
on the CPU, and the files are written byte-for-byte reproducibly (`jaxvl.tasks.save_task`).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import tempfile
import textwrap
import time
from collections.abc import Callable
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# Compiled rollouts are cached on disk (the repo's ignored .jaxvl_cache), so --check and the
# test's regeneration do not compile again.
os.environ.setdefault(
    "JAX_COMPILATION_CACHE_DIR", str(Path(__file__).resolve().parents[1] / ".jaxvl_cache" / "xla")
)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")

import jax
import jax.numpy as jnp
import numpy as np

from jaxvl import scene as S
from jaxvl.cli.tasks import DEADLINE_SHARE
from jaxvl.scene import Scene, SceneObject
from jaxvl.sim import SimConfig, check_state, get_tool, init_state, rollout, tool_sdf
from jaxvl.solve.sampling import ABOVE_BAND, tool_half_extent
from jaxvl.tasks import CATEGORIES, Stage, Task, load_task, save_task, sim_dict, tasks_equal
from jaxvl.tasks.rest import REST_STEPS, REST_TOL, rest_motion

ROOT = Path(__file__).resolve().parent / "tasks"
CFG = SimConfig.reduced()
# The demonstrations only run forward: rematerialisation flags change speed, not values.
SIM_CFG = CFG.replace(checkpoint=False, checkpoint_substeps=False)
IOU_PAD = 4096  # IoU inputs are padded to this many particles (weight 0): one compile
LO, HI = CFG.lower, CFG.upper  # particle box: [3 dx, 29 dx] on the 32^3 grid
SP = S.spacing()  # lattice spacing of the builders at the CPU density
CHUNK = 10  # env steps per jitted rollout call; horizons are multiples of it
THRESHOLD_FRACTION = 0.5
SETTLE_SPEED = 0.3  # unit-cube lengths / s: 0.0006 per env step, a fiftieth of a cell
SETTLE_MAX = 30  # at most this many settling env steps after a demonstration
# Every saved goal must be at rest as the solver loads it (`jaxvl.tasks.rest`): the speed
# test of the settling loop alone passed a cube caught at the top of a bounce.
# Regenerated positions must match the committed ones to this: 1/16 of a cell. Reruns on
# one CPU agree to ~1e-4 - 5e-4 after 300+ contact-rich env steps (XLA's multi-threaded
# scatter-add does not fix the float32 summation order, and grasps amplify the rounding);
# short single-stage tasks reproduce exactly.
CHECK_ATOL = 2e-3
PI = float(np.pi)

# ----------------------------------------------------------------------------- helpers


def rest_on(obj: SceneObject, bottom: float = LO) -> SceneObject:
    """Move an object vertically so that its lowest particle is just above `bottom`."""
    return S.move(obj, (0.0, bottom + 0.002 - float(obj.x[:, 1].min()), 0.0))


def stack_on(obj: SceneObject, below: SceneObject) -> SceneObject:
    """Rest `obj` on top of `below` with a gap of 0.6 lattice spacings (no overlap)."""
    return rest_on(obj, float(below.x[:, 1].max()) + 0.6 * SP)


def top(scene: Scene, name: str) -> float:
    return float(scene.object(name).x[:, 1].max())


def com(scene: Scene, name: str) -> np.ndarray:
    return scene.object(name).x.astype(np.float64).mean(axis=0)


def extent(scene: Scene, name) -> tuple[np.ndarray, np.ndarray]:
    """Bounding box (lo, hi) of an object (by name) or of a particle array."""
    x = scene.object(name).x if isinstance(name, str) else np.asarray(name)
    return x.min(axis=0).astype(np.float64), x.max(axis=0).astype(np.float64)


def part(scene: Scene, name: str, axis: int, lo=-np.inf, hi=np.inf) -> np.ndarray:
    """The particles of an object whose coordinate `axis` lies in [lo, hi)."""
    x = scene.object(name).x
    return x[(x[:, axis] >= lo) & (x[:, axis] < hi)]


_AXES = {
    "rigid": ("x", "y", "z", "rx", "ry", "rz"),
    "gripper": ("x", "y", "z", "rx", "ry", "rz", "gap"),
    "pair": tuple(f"{a}{k}" for k in (1, 2) for a in ("x", "y", "z", "rx", "ry", "rz")),
}


def actions_of(tool: str, segments) -> np.ndarray:
    """(T, action_dim) actions from segments [(n_steps, {axis: value in [-1, 1]}), ...].

    Axis names: x y z rx ry rz (and gap for the gripper; x1 .. rz1, x2 .. rz2 for the
    double pushers). The total is padded with zero actions to a multiple of CHUNK.
    """
    spec = get_tool(tool)
    names = _AXES[spec.layout]
    rows = []
    for n, act in segments:
        a = np.zeros(spec.action_dim, np.float32)
        for k, v in act.items():
            if k not in names:
                raise ValueError(f"tool {tool!r} has no action axis {k!r}; axes {names}")
            if abs(v) > 1.0:
                raise ValueError(f"action {k}={v} outside [-1, 1]")
            a[names.index(k)] = v
        rows.extend([a] * int(n))
    pad = (-len(rows)) % CHUNK
    rows.extend([np.zeros(spec.action_dim, np.float32)] * pad)
    return np.stack(rows)


@dataclasses.dataclass
class StagePlan:
    """One stage of a demonstration and its annotation."""

    tool: str
    q0: tuple
    segments: list
    instruction: str
    program: str | Callable[[int], str]  # or horizon -> program
    check_no_break: bool = False
    check_split: int | None = None


@dataclasses.dataclass
class TaskPlan:
    name: str
    category: str
    description: str
    scene: Callable[[], Scene]
    stages: list[Callable[[Scene], StagePlan]]


_ROLLOUT = {}


def _rollout_fn(tool: str):
    if tool not in _ROLLOUT:
        spec = get_tool(tool)
        _ROLLOUT[tool] = jax.jit(lambda mat, st, a: rollout(SIM_CFG, spec, mat, st, a))
    return _ROLLOUT[tool]


def simulate(scene: Scene, plan: StagePlan) -> tuple[Scene, int]:
    """Run a stage's demonstration from `scene`; returns (end scene with tool, horizon).

    After the scripted actions the tool holds still for up to SETTLE_MAX env steps, in
    chunks of CHUNK, until no particle is faster than SETTLE_SPEED: the goal key frame is
    (nearly) at rest, as an annotator saves it. The settling steps count in the horizon.
    """
    spec = get_tool(plan.tool)
    q0 = np.asarray(plan.q0, np.float32)
    x0 = scene.positions()
    d = float(jnp.min(tool_sdf(spec, jnp.asarray(q0), jnp.asarray(x0))))
    if d <= 0.0:
        raise ValueError(f"the {plan.tool} starts inside an object (sdf {d:.4f})")
    acts = actions_of(plan.tool, plan.segments)
    state = init_state(jnp.asarray(x0), spec, jnp.asarray(q0))
    mat = scene.materials()
    fn = _rollout_fn(plan.tool)
    for start in range(0, len(acts), CHUNK):
        state, _ = fn(mat, state, jnp.asarray(acts[start : start + CHUNK]))
    horizon = len(acts)
    still = jnp.zeros((CHUNK, spec.action_dim), jnp.float32)
    for _ in range(SETTLE_MAX // CHUNK):
        if float(jnp.max(jnp.linalg.norm(state.v, axis=1))) < SETTLE_SPEED:
            break
        state, _ = fn(mat, state, still)
        horizon += CHUNK
    check_state(state)
    end = scene.with_positions(np.asarray(state.x)).replace(
        tool=spec.name, tool_q=np.asarray(state.tool_q, np.float32)
    )
    moved = rest_motion(end, plan.tool, SIM_CFG)
    worst = max(moved, key=moved.get)
    if moved[worst] > REST_TOL:
        raise ValueError(
            f"the goal is not at rest: loaded with v = 0, the {worst!r} moves "
            f"{moved[worst]:.4f} in {REST_STEPS} env steps (tolerance {REST_TOL})"
        )
    return end, horizon


def _pad(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if x.shape[0] > IOU_PAD:
        raise ValueError(f"{x.shape[0]} particles exceed IOU_PAD={IOU_PAD}")
    xp = np.full((IOU_PAD, 3), 0.5, np.float32)
    xp[: x.shape[0]] = x
    w = np.zeros(IOU_PAD, np.float32)
    w[: x.shape[0]] = 1.0
    return xp, w


_IOU_FN = []


def _iou(a: Scene, b: Scene) -> float:
    """IoU as `jaxvl.eval.metrics.scene_iou` (unit weights, the task's grid, as the
    evaluation uses), computed on inputs padded with weight-0 particles so that every task
    shares one compilation."""
    from jaxvl import geom

    if not _IOU_FN:
        _IOU_FN.append(jax.jit(lambda xa, wa, xb, wb: geom.iou(xa, wa, xb, wb, n_grid=CFG.n_grid)))
    xa, wa = _pad(a.positions())
    xb, wb = _pad(b.positions())
    return float(_IOU_FN[0](xa, wa, xb, wb))


def build(plan: TaskPlan) -> Task:
    """Simulate a task's demonstrations and annotate its stages."""
    scene = plan.scene()
    problems = S.validate(scene, CFG)
    if problems:
        raise ValueError(f"task {plan.name}: invalid initial scene: {problems}")
    frames, stages = [scene], []
    for make_stage in plan.stages:
        sp = make_stage(frames[-1])
        # each stage starts at rest, as a loaded key frame does (v = 0, F = I)
        try:
            end, horizon = simulate(frames[-1].replace(tool=None, tool_q=None), sp)
        except ValueError as e:
            raise ValueError(f"task {plan.name} stage {len(stages)} ({sp.tool}): {e}") from None
        i0 = _iou(frames[-1], end)
        thr = round(i0 + THRESHOLD_FRACTION * (1.0 - i0), 2)
        stages.append(
            Stage(
                instruction=sp.instruction,
                # a program may depend on the horizon (when in it things must happen)
                program=(sp.program(horizon) if callable(sp.program) else sp.program).strip()
                + "\n",
                tool=get_tool(sp.tool).name,
                horizon=horizon,
                threshold=float(thr),
                check_no_break=sp.check_no_break,
                check_split=_achieved_split(end, sp.check_split),
            )
        )
        frames.append(end)
    return Task(plan.name, plan.category, frames, stages, sim_dict(CFG), plan.description)


def _achieved_split(goal: Scene, want: int | None) -> int | None:
    """The split check a stage can keep: `want` if its own goal has that many pieces by the
    evaluation's rule (`jaxvl.eval.metrics.count_pieces`), else None. At the CPU scale a
    knife (1.3 cells thick) leaves the pieces closer than the evaluation's split radius, so
    most cut goals are one piece by that rule; a goal that fails its own check would make
    the stage unsolvable."""
    if want is None:
        return None
    from jaxvl.eval.metrics import count_pieces

    return want if count_pieces(goal.positions()) >= want else None


PLANS: dict[str, TaskPlan] = {}


def task(name: str, category: str, description: str, stages):
    """Register a task: decorates the function that builds its initial scene."""

    def deco(fn):
        PLANS[name] = TaskPlan(name, category, description, fn, list(stages))
        return fn

    return deco


# ----------------------------------------------------------------------------- primitives
# Each primitive plans one stage from the current scene: the tool's start pose and a list
# of constant-action segments. Distances become steps of at most 0.015 (a full action).

STEP = 0.015  # translation (and gripper gap) per env step at action 1
ROT = 0.05  # rotation per env step at action 1
GRIP_Y = {"x": (0.0, 0.0, 0.0), "z": (0.0, -PI / 2, 0.0)}  # finger axis -> gripper rpy
FINGER = (0.03, 0.08, 0.03)  # half extents of a gripper finger


SPEED = 0.8  # action magnitude of scripted moves (pushes use PUSH_SPEED)
PUSH_SPEED = 0.4  # a pushed object slides on after the pusher stops: ~v^2 / (2 mu g)


def moves(speed: float = SPEED, **d) -> list:
    """Segments that move by the given distances (x=..., y=..., gap=...) at `speed`."""
    big = max(abs(v) for v in d.values())
    if big == 0:
        return []
    n = int(np.ceil(big / (speed * STEP) - 1e-9))
    return [(n, {k: v / (n * STEP) for k, v in d.items() if v != 0})]


# Objects within a grid cell of each other share grid nodes and stick (MPM has no
# separate object contact; B-spline stencils reach 1.5 cells), so a carried object must
# pass 3.5 cells above an obstacle.
CLEARANCE = 3.5 / 32
# A carried object is lowered the last LAND_SLOW at LAND_SPEED and held LAND_HOLD steps
# before the fingers open. Put down at full speed, a rubber cube hits its support at ~6
# units/s, the fingers hold it compressed, and opening them releases the rebound: it flew
# 0.3 above a box (move_stack) and lifted a stiff base along with it (multi_tower).
LAND_SLOW, LAND_SPEED, LAND_HOLD = 0.04, 0.2, 3


def wait(n: int) -> list:
    return [(n, {})]


def grip_plan(
    scene,
    part_x,
    axis="x",
    lift=0.08,
    dx=0.0,
    dz=0.0,
    drop=None,
    squeeze=0.03,
    y=None,
    clear=None,
    land=None,
):
    """Gripper: grasp the particles part_x from the sides (fingers along `axis`), lift,
    move by (dx, dz), lower by `drop` (default: back down by `lift`), open slowly, wait,
    and move up.

    `clear`: a height the finger bottoms must clear while moving (e.g. a wall's top); the
    lift is raised to clear it by CLEARANCE. `land`: lower until the part's bottom is at this
    height (instead of `drop`).
    """
    lo, hi = part_x.min(axis=0).astype(np.float64), part_x.max(axis=0).astype(np.float64)
    c = (lo + hi) / 2.0
    k = 0 if axis == "x" else 2
    w = hi[k] - lo[k]
    gap0 = w + 2 * FINGER[0] + 0.03
    close = 0.03 + squeeze
    # finger bottoms just below the part's bottom, so that nothing lower is hit
    yq = float(lo[1]) + FINGER[1] - 0.004 if y is None else y
    if clear is not None:
        lift = max(lift, clear + CLEARANCE - (yq - FINGER[1]))
    q0 = (float(c[0]), yq, float(c[2]), *GRIP_Y[axis], gap0)
    drop = lift if drop is None else drop
    if land is not None:
        drop = float(lo[1]) + lift - land
    segs = moves(gap=-close) + moves(y=lift) + moves(x=dx, z=dz)
    if drop > LAND_SLOW:  # short drops (a rope end put back down) cannot bounce
        segs += moves(y=-(drop - LAND_SLOW)) + moves(LAND_SPEED, y=-LAND_SLOW) + wait(LAND_HOLD)
    else:
        segs += moves(y=-drop)
    # open by more than two grid cells on each side: closer, the grid still couples the
    # object to the fingers; then give a placed object time to drop
    segs += moves(gap=close + 0.13) + wait(3 if land is None else 6)
    segs += moves(y=0.06)
    return q0, segs


def press_plan(scene, name, tool="board", depth=0.5, at=None):
    """Board or pusher from above: press the object down to `depth` of its height, lift."""
    lo, hi = extent(scene, name)
    c = (lo + hi) / 2.0 if at is None else np.asarray(at, np.float64)
    half = get_tool(tool).bodies[0].size
    x = scene.positions()
    under = (np.abs(x[:, 0] - c[0]) < half[0] + 0.01) & (np.abs(x[:, 2] - c[2]) < half[2] + 0.01)
    start = max(float(hi[1]), float(x[under, 1].max()) if under.any() else 0.0)
    q0 = (float(c[0]), start + half[1] + 0.008, float(c[2]), 0.0, 0.0, 0.0)
    down = (start - float(hi[1])) + 0.008 + depth * float(hi[1] - lo[1])
    return q0, moves(PUSH_SPEED, y=-down) + moves(y=down + 0.02)


def cut_plan(scene, name, at: float, axis="x", push=0.0, lift=False):
    """Knife from above at coordinate `at` along `axis`, down to the floor; then push the
    cut-off part by `push` along the axis and (optionally) lift the knife out."""
    lo, hi = extent(scene, name)
    c = (lo + hi) / 2.0
    half = get_tool("knife").bodies[0].size
    y0 = float(hi[1]) + half[1] + 0.01
    if axis == "x":
        q0 = (at, y0, float(c[2]), 0.0, 0.0, 0.0)
    else:  # blade along x: turn the knife's long z side onto x
        q0 = (float(c[0]), y0, at, 0.0, PI / 2, 0.0)
    down = y0 - (LO + half[1] - 0.01)
    segs = moves(PUSH_SPEED, y=-down)
    if push:
        segs += moves(**{axis: push})
    if lift:
        segs += moves(y=down)
    return q0, segs


def push_plan(scene, name, dz=0.0, dx=0.0, tool="pusher"):
    """Pusher on the floor behind the object (opposite the push), push by (dx, dz), back off."""
    lo, hi = extent(scene, name)
    c = (lo + hi) / 2.0
    half = get_tool(tool).bodies[0].size
    d = np.array([dx, 0.0, dz]) / max(np.hypot(dx, dz), 1e-9)
    start = c.copy()
    for k in (0, 2):
        if d[k] > 0:
            start[k] = lo[k] - half[k] - 0.01
        elif d[k] < 0:
            start[k] = hi[k] + half[k] + 0.01
    q0 = (float(start[0]), LO + half[1] + 0.004, float(start[2]), 0.0, 0.0, 0.0)
    return q0, moves(PUSH_SPEED, x=dx, z=dz) + moves(x=-0.03 * d[0], z=-0.03 * d[2])


def squeeze_plan(scene, name, axis="x", amount=0.1, y=None):
    """Double pushers: two plates on both sides of the object along `axis`, each moving in
    by `amount`, then back out by 0.03."""
    lo, hi = extent(scene, name)
    c = (lo + hi) / 2.0
    half = get_tool("double_pushers").bodies[0].size
    yq = LO + half[1] + 0.004 if y is None else y
    k = 0 if axis == "x" else 2
    rot = (0.0, 0.0, 0.0) if axis == "x" else (0.0, PI / 2, 0.0)
    p1, p2 = c.copy(), c.copy()
    p1[k] = lo[k] - half[0] - 0.01
    p2[k] = hi[k] + half[0] + 0.01
    q0 = (float(p1[0]), yq, float(p1[2]), *rot, float(p2[0]), yq, float(p2[2]), *rot)
    a = "x" if axis == "x" else "z"
    segs = moves(**{f"{a}1": amount, f"{a}2": -amount})
    segs += moves(**{f"{a}1": -0.03, f"{a}2": 0.03})
    return q0, segs


def prog(body: str) -> str:
    """A reference program: dedented, stripped, one trailing newline."""
    return textwrap.dedent(body).strip() + "\n"


# ----------------------------------------------------------------------------- single stage
# Four tasks per category of the paper's benchmark: Deform, Move, Wind, Fold, Cut.

CUT_YIELD = 5.0  # soft dough for the knife (the original used 2; 5 keeps it from slumping)


def _dough_block(
    name="dough",
    size=(0.24, 0.08, 0.16),
    center=(0.5, 0.5),
    color="white",
    material="dough",
    seed=0,
    **mat,
):
    o = S.box(name, (center[0], 0.3, center[1]), size, color=color, material=material, seed=seed)
    if mat:
        o = S.set_material(o, material, **mat)
    return rest_on(o)


def _rope(name="rope", center=(0.5, 0.45), length=0.44, color="blue", seed=0):
    return rest_on(
        S.rope(
            name,
            center=(center[0], 0.3, center[1]),
            length=length,
            axis="x",
            radius=0.03,
            color=color,
            seed=seed,
        )
    )


def _mat(name="mat", center=(0.5, 0.5), width=0.3, depth=0.2, color="green", seed=0):
    return rest_on(
        S.mat(
            name, (center[0], 0.3, center[1]), width, depth, thickness=0.05, color=color, seed=seed
        )
    )


# Deform ---------------------------------------------------------------------------------


def _pinch(sc):
    x = sc.object("dough").x
    front = x[x[:, 2] < x[:, 2].min() + 0.08]
    q0, segs = grip_plan(sc, front, axis="x", lift=0.0, squeeze=0.06)
    close, *_ = segs
    # pinch, turn the gripper a quarter turn about the vertical, open, move up
    segs = [close] + [(16, {"ry": 1.0})] + segs[1:]
    return StagePlan(
        "gripper",
        q0,
        segs,
        "Grasp the front end of the white dough sideways with the gripper, pinch it and turn "
        "the gripper by about 45 degrees about the vertical so the front end twists to the "
        "side, then open the gripper. Do not break the dough.",
        prog("""
            dough = get("dough")
            stage(
                sample("gripper", grasp(frontend(dough))),
                optimize(
                    require(similar(dough, goal("dough"))),
                    keep(touch(frontend(dough)), end=0.6),
                    keep(no_break(dough))
                )
            )
        """),
        check_no_break=True,
    )


@task("deform_pinch", "deform", "pinch the front end of a dough block thin", [_pinch])
def _():
    return Scene([_dough_block(size=(0.12, 0.08, 0.28))])


def _carve(sc):
    lo, hi = extent(sc, "dough")
    at = (lo[0] + 0.07, 0.0, hi[2] - 0.06)
    q0, segs = press_plan(sc, "dough", tool="pusher", depth=0.75, at=at)
    # carve a groove: go down, slide right along the back part, come up
    down, up = segs
    segs = [down] + moves(PUSH_SPEED, x=float(hi[0] - lo[0]) - 0.14) + [up]
    return StagePlan(
        "pusher",
        q0,
        segs,
        "Put the pusher above the back left of the dough, push it down into the dough, drag "
        "it to the right to carve a deep groove along the back part, then pull it out. Leave "
        "the front part untouched.",
        prog("""
            dough = get("dough")
            stage(
                sample("pusher", above(leftpart(backpart(dough)))),
                optimize(
                    require(similar(dough, goal("dough"))),
                    keep(touch(backpart(dough)), end=0.5),
                    require(away())
                )
            )
        """),
    )


@task("deform_carve", "deform", "carve a hole into the back of a dough block", [_carve])
def _():
    return Scene([_dough_block(size=(0.22, 0.1, 0.2))])


def _press(sc):
    q0, segs = press_plan(sc, "ball", tool="board", depth=0.55)
    return StagePlan(
        "board",
        q0,
        segs,
        "Put the board above the red ball and press it down into a flat round pancake, then "
        "lift the board. Do not break the dough.",
        prog("""
            ball = get("ball")
            stage(
                sample("board", above(ball)),
                optimize(
                    require(similar(ball, goal("ball"))),
                    keep(touch(ball), end=0.6),
                    keep(no_break(ball))
                )
            )
        """),
        check_no_break=True,
    )


@task("deform_press", "deform", "press a dough ball flat with the board", [_press])
def _():
    return Scene([rest_on(S.sphere("ball", (0.5, 0.3, 0.5), 0.08, color="red"))])


def _roll_segments(sc, name, depth):
    """Rolling pin across the middle of the object: press down by `depth`, roll a little to
    the front and the back (the pin translates; it cannot spin), lift."""
    lo, hi = extent(sc, name)
    c = (lo + hi) / 2
    r = get_tool("rolling_pin").bodies[0].size[0]
    q0 = (float(c[0]), float(hi[1]) + r + 0.008, float(c[2]), 0.0, 0.0, PI / 2)
    segs = moves(PUSH_SPEED, y=-depth - 0.008)
    segs += moves(PUSH_SPEED, z=-0.04) + moves(PUSH_SPEED, z=0.08) + moves(PUSH_SPEED, z=-0.04)
    return q0, segs + moves(y=depth + 0.03)


def _roll(sc):
    q0, segs = _roll_segments(sc, "dough", 0.06)
    return StagePlan(
        "rolling_pin",
        q0,
        segs,
        "Lay the rolling pin across the middle of the dough, press it down into the dough and "
        "roll it a little to the front and back, pressing a wide trough across the dough; "
        "then lift the pin.",
        prog("""
            dough = get("dough")
            stage(
                sample("rolling pin", above(dough), horizontal()),
                optimize(
                    require(similar(dough, goal("dough"))),
                    keep(touch(dough), end=0.8)
                )
            )
        """),
    )


@task("deform_roll", "deform", "press a trough into dough with the rolling pin", [_roll])
def _():
    return Scene([_dough_block(size=(0.16, 0.1, 0.16), color="yellow")])


# Move -----------------------------------------------------------------------------------


def _pick_place(sc):
    q0, segs = grip_plan(sc, sc.object("cube").x, axis="x", lift=0.08, dx=0.22)
    return StagePlan(
        "gripper",
        q0,
        segs,
        "Grasp the yellow cube from the left and right with the gripper, lift it up, carry "
        "it to the right and put it down there. The blue ball must stay where it is.",
        prog("""
            cube = get("cube")
            stage(
                sample("gripper", grasp(cube)),
                optimize(
                    require(similar(cube, goal("cube"))),
                    keep(touch(cube), end=0.8),
                    keep(fix_place(others("cube")))
                )
            )
        """),
    )


@task("move_pick_place", "move", "pick a cube up and put it down on the right", [_pick_place])
def _():
    cube = rest_on(S.cube("cube", (0.34, 0.3, 0.42), 0.08, color="yellow", material="rubber"))
    ball = rest_on(S.sphere("ball", (0.5, 0.3, 0.68), 0.05, color="blue"))
    return Scene([cube, ball])


def _stack(sc):
    c, b = com(sc, "cube"), com(sc, "box")
    q0, segs = grip_plan(
        sc,
        sc.object("cube").x,
        axis="z",
        lift=0.0,
        clear=top(sc, "box"),
        dx=b[0] - c[0],
        dz=b[2] - c[2],
        land=top(sc, "box") + 0.01,
    )
    return StagePlan(
        "gripper",
        q0,
        segs,
        "Grasp the red cube from the front and back with the gripper, lift it higher than "
        "the white box, move it over the box and put it down on top of it.",
        prog("""
            cube = get("cube")
            box = get("box")
            stage(
                sample("gripper", grasp(cube)),
                optimize(
                    require(gt(y(min(pcd(cube))), y(max(pcd(box)))), end=0.5),
                    require(similar(cube, goal("cube"))),
                    keep(touch(cube), end=0.8),
                    keep(fix_place(box))
                )
            )
        """),
    )


@task("move_stack", "move", "stack a cube on top of a box", [_stack])
def _():
    box = _dough_block("box", size=(0.16, 0.07, 0.16), center=(0.62, 0.5), material="iron")
    cube = rest_on(S.cube("cube", (0.32, 0.3, 0.5), 0.07, color="red", material="rubber"))
    return Scene([box, cube])


def _over_wall(sc):
    q0, segs = grip_plan(sc, sc.object("cube").x, axis="z", lift=0.0, clear=top(sc, "wall"), dx=0.3)
    return StagePlan(
        "gripper",
        q0,
        segs,
        "Grasp the white cube from the front and back, lift it above the black wall first, "
        "then move it over the wall to the right side and put it down. Do not touch the wall.",
        prog("""
            cube = get("cube")
            wall = get("wall")
            stage(
                sample("gripper", grasp(cube)),
                optimize(
                    require(gt(y(min(pcd(cube))), y(max(pcd(wall)))), end=0.5),
                    require(l2(com(cube), com(goal("cube")))),
                    keep(touch(cube), end=0.8),
                    keep(fix_place(wall))
                )
            )
        """),
    )


@task("move_over_wall", "move", "lift a cube over a wall", [_over_wall])
def _():
    wall = _dough_block(
        "wall", size=(0.06, 0.07, 0.3), center=(0.5, 0.5), color="black", material="iron"
    )
    cube = rest_on(S.cube("cube", (0.34, 0.3, 0.5), 0.07, color="white", material="rubber"))
    return Scene([wall, cube])


def _push_ball(sc):
    q0, segs = push_plan(sc, "ball", dz=0.2)
    return StagePlan(
        "pusher",
        q0,
        segs,
        "Put the pusher on the floor in front of the green ball and push the ball straight "
        "back, away from you. Do not touch the white box on the right.",
        prog("""
            ball = get("ball")
            stage(
                sample("pusher", lt(z("pusher"), z(min(pcd(ball))))),
                optimize(
                    require(l2(com(ball), com(goal("ball")))),
                    keep(touch(ball), end=0.8),
                    keep(fix_place(get("box")))
                )
            )
        """),
    )


@task("move_push", "move", "push a ball back along the floor", [_push_ball])
def _():
    ball = rest_on(S.sphere("ball", (0.42, 0.3, 0.34), 0.05, color="green", material="rubber"))
    box = _dough_block("box", size=(0.1, 0.08, 0.1), center=(0.7, 0.55))
    return Scene([ball, box])


# Wind -----------------------------------------------------------------------------------


def _rope_end(sc, side):
    x = sc.object("rope").x
    if side == "right":
        return x[x[:, 0] > x[:, 0].max() - 0.06]
    return x[x[:, 0] < x[:, 0].min() + 0.06]


def _wind_bend(sc):
    q0, segs = grip_plan(sc, _rope_end(sc, "right"), axis="z", lift=0.02, dx=-0.1, dz=-0.2)
    return StagePlan(
        "gripper",
        q0,
        segs,
        "Grasp the right end of the blue rope from the front and back and drag it toward "
        "the front and a little to the left, so the rope bends into an L. Do not break it.",
        prog("""
            rope = get("rope")
            stage(
                sample("gripper", grasp(rightend(rope))),
                optimize(
                    require(similar(rope, goal("rope"))),
                    keep(touch(rightend(rope)), end=0.8),
                    keep(no_break(rope))
                )
            )
        """),
        check_no_break=True,
    )


@task("wind_bend", "wind", "bend a rope into an L by its right end", [_wind_bend])
def _():
    return Scene([_rope(center=(0.5, 0.6))])


def _wind_cross(sc):
    q0, segs = grip_plan(
        sc, _rope_end(sc, "right"), axis="z", lift=0.02, dx=0.0, dz=-0.18, drop=0.0
    )
    segs = segs[:3] + moves(x=-0.32) + segs[3:]
    return StagePlan(
        "gripper",
        q0,
        segs,
        "Grasp the right end of the rope, pull it toward the front and then to the left, so "
        "that the right end ends up in front of the left part of the rope. Do not break it.",
        prog("""
            rope = get("rope")
            stage(
                sample("gripper", grasp(rightend(rope))),
                optimize(
                    require(z(com(rightend(rope))) < z(min(pcd(leftpart(rope)))), end=0.4),
                    require(lt(z(com(rightend(rope))), z(min(pcd(leftpart(rope))))), end=0.8),
                    require(similar(rope, goal("rope"))),
                    keep(touch(rightend(rope)), end=0.8),
                    keep(no_break(rope))
                )
            )
        """),
        check_no_break=True,
    )


@task("wind_cross", "wind", "wind a rope's right end in front of its left part", [_wind_cross])
def _():
    return Scene([_rope(center=(0.5, 0.62), length=0.4)])


def _wind_arc(sc):
    x = sc.object("rope").x
    mid = x[np.abs(x[:, 0] - x[:, 0].mean()) < 0.04]
    q0, segs = grip_plan(sc, mid, axis="z", lift=0.02, dz=0.18)
    return StagePlan(
        "gripper",
        q0,
        segs,
        "Grasp the middle of the rope from above, with the fingers in front of and behind it, "
        "and pull it straight back so the rope bends into an arc. Do not rotate the gripper.",
        prog("""
            rope = get("rope")
            stage(
                sample("gripper", grasp(rope), vertical()),
                optimize(
                    require(similar(rope, goal("rope"))),
                    keep(touch(rope), end=0.8),
                    keep(yaw() < 0.1),
                    keep(no_break(rope))
                )
            )
        """),
        check_no_break=True,
    )


@task("wind_arc", "wind", "pull a rope's middle back into an arc", [_wind_arc])
def _():
    return Scene([_rope(center=(0.5, 0.36))])


def _wind_post(sc):
    end = _rope_end(sc, "right")
    post_back = float(sc.object("post").x[:, 2].max())
    dz = (post_back + 0.12) - float(end[:, 2].mean())
    q0, segs = grip_plan(sc, end, axis="z", lift=0.02, dz=dz, drop=0.0)
    segs = segs[:3] + moves(x=-0.16) + segs[3:]
    return StagePlan(
        "gripper",
        q0,
        segs,
        # Until 2026-12-24 this said "Keep the post in place" and kept it there
        # (fix_place), but the demonstration's rope drags the post 0.099 to the left and
        # front (moving the post or shortening the pull left it moving 0.03-0.12,
        # dataset/README.md). With the post put back where it started and everything else
        # as in the goal the scene scores 0.609, for a threshold of 0.62: no solution that
        # kept the post still could pass. The instruction now says what the demonstration
        # does, and the program takes the post to its goal too.
        "Grasp the right end of the rope, pull it back past the right side of the black "
        "post and then to the left behind it, so the rope wraps around the post and drags "
        "it a little to the left.",
        prog("""
            rope = get("rope")
            post = get("post")
            stage(
                sample("gripper", grasp(rightend(rope))),
                optimize(
                    require(z(com(rightend(rope))) > z(max(pcd(post))), end=0.5),
                    require(similar(rope, goal("rope"))),
                    require(similar(post, goal("post"))),
                    keep(touch(rightend(rope)), end=0.8),
                    keep(no_break(rope))
                )
            )
        """),
        check_no_break=True,
    )


@task("wind_post", "wind", "wrap a rope around a post", [_wind_post])
def _():
    rope = _rope(center=(0.46, 0.4), length=0.4)
    post = rest_on(
        S.cylinder("post", (0.54, 0.3, 0.55), 0.04, 0.12, color="black", material="iron")
    )
    return Scene([rope, post])


# Fold -----------------------------------------------------------------------------------


def _drape(sc, name, inner):
    hi = extent(sc, name)[1]
    q0 = press_plan(sc, name, tool="board", depth=0.0)[0]
    # press the board down until it is a thickness above the inner object's top
    down = (float(hi[1]) + 0.008) - (top(sc, inner) + 0.05)
    return q0, moves(y=-down) + wait(4) + moves(y=down + 0.02)


def _drape_rope(sc):
    q0, segs = _drape(sc, "mat", "rope")
    return StagePlan(
        "board",
        q0,
        segs,
        "The green mat lies across the blue rope. Press the board down on the mat so that "
        "it folds down over the rope on both sides and wraps it, then lift the board. Keep "
        "the rope where it is.",
        prog("""
            mat = get("mat")
            stage(
                sample("board", above(mat)),
                optimize(
                    require(similar(mat, goal("mat"))),
                    keep(touch(mat), end=0.7),
                    keep(fix_place(get("rope")))
                )
            )
        """),
    )


@task("fold_drape_rope", "fold", "fold a mat down over a rope with the board", [_drape_rope])
def _():
    rope = rest_on(S.rope("rope", center=(0.5, 0.3, 0.5), length=0.24, axis="z", radius=0.035))
    mat = stack_on(S.mat("mat", (0.5, 0.3, 0.5), 0.3, 0.18, thickness=0.04, color="green"), rope)
    return Scene([rope, mat])


def _drape_cube(sc):
    q0, segs = _drape(sc, "mat", "cube")
    return StagePlan(
        "board",
        q0,
        segs,
        "The orange mat lies on top of the white cube. Press the mat down with the board so "
        "that its sides fold down around the cube, then lift the board without moving the "
        "cube.",
        prog("""
            mat = get("mat")
            cube = get("cube")
            stage(
                sample("board", above(mat)),
                optimize(
                    require(similar(mat, goal("mat"))),
                    keep(touch(mat), end=0.7),
                    keep(fix_place(cube))
                )
            )
        """),
    )


@task("fold_drape_cube", "fold", "fold a mat down around a cube with the board", [_drape_cube])
def _():
    cube = rest_on(S.cube("cube", (0.5, 0.3, 0.5), 0.08, color="white", material="iron"))
    mat = stack_on(S.mat("mat", (0.5, 0.3, 0.5), 0.26, 0.26, thickness=0.04, color="orange"), cube)
    return Scene([cube, mat])


def _wrap_rope(sc):
    q0, segs = squeeze_plan(sc, "mat", axis="x", amount=0.13)
    return StagePlan(
        "double_pushers",
        q0,
        segs,
        "Put the double pushers on the left and right of the mat and push both ends of the "
        "mat toward the blue rope in the middle, so the mat wraps up around the rope.",
        prog("""
            mat = get("mat")
            stage(
                sample("double pushers", grasp(mat), pitch() < 0.1),
                optimize(
                    require(similar(mat, goal("mat"))),
                    require(similar(get("rope"), goal("rope"))),
                    keep(touch(mat), end=0.8)
                )
            )
        """),
    )


@task("fold_wrap_rope", "fold", "wrap a mat around a rope with the double pushers", [_wrap_rope])
def _():
    mat = _mat(width=0.36, depth=0.16)
    rope = S.rope("rope", center=(0.5, 0.3, 0.5), length=0.14, axis="z", radius=0.03)
    return Scene([mat, stack_on(rope, mat)])


def _wrap_core(sc):
    q0, segs = squeeze_plan(sc, "shell", axis="z", amount=0.11)
    return StagePlan(
        "double_pushers",
        q0,
        segs,
        "Put the double pushers in front of and behind the pink dough and push its front "
        "and back ends together so that the dough closes around the white core.",
        prog("""
            shell = get("shell")
            stage(
                sample("double pushers", grasp(shell), pitch() > 1.4),
                optimize(
                    require(similar(shell, goal("shell"))),
                    keep(touch(shell), end=0.8),
                    keep(fix_shape(get("core")))
                )
            )
        """),
    )


@task("fold_wrap_core", "fold", "close a dough shell around a core", [_wrap_core])
def _():
    shell = _mat("shell", width=0.16, depth=0.32, color="pink")
    core = stack_on(S.sphere("core", (0.5, 0.3, 0.5), 0.04, color="white", material="iron"), shell)
    return Scene([shell, core])


# Cut ------------------------------------------------------------------------------------


def _cut_stage(instruction, program, split=2):
    def make(q0_segs):
        q0, segs = q0_segs
        return StagePlan("knife", q0, segs, instruction, prog(program), check_split=split)

    return make


def _cut_half(sc):
    c = com(sc, "dough")
    return _cut_stage(
        "Hold the knife vertically above the middle of the dough and cut straight down "
        "through it, splitting it into a left and a right half. Do not rotate the knife.",
        """
            dough = get("dough")
            stage(
                sample("knife", above(dough), vertical()),
                optimize(
                    require(similar(dough, goal("dough"))),
                    keep(touch(dough), end=0.8),
                    keep(roll() < 0.1),
                    keep(yaw() < 0.1)
                )
            )
        """,
    )(cut_plan(sc, "dough", at=float(c[0])))


@task("cut_half", "cut", "cut a dough block in half", [_cut_half])
def _():
    return Scene([_dough_block(size=(0.24, 0.08, 0.16), yield_stress=CUT_YIELD)])


def _cut_left(sc):
    lo, hi = extent(sc, "dough")
    return _cut_stage(
        "Cut off the left part of the dough with the knife: cut straight down at about a third "
        "from its left end, then push the cut piece to the left so the two pieces come apart.",
        """
            dough = get("dough")
            stage(
                sample("knife", above(leftpart(dough)), x("knife") > x(com(leftpart(dough)))),
                optimize(
                    require(similar(dough, goal("dough"))),
                    require(y("knife") < y(max(pcd(dough))), end=0.4),
                    keep(x("knife") > x(com(leftpart(dough))), end=0.4),
                    keep(touch(leftpart(dough)), end=0.8),
                    keep(roll() < 0.1),
                    keep(yaw() < 0.1)
                )
            )
        """,
    )(cut_plan(sc, "dough", at=float(lo[0] + 0.33 * (hi[0] - lo[0])), push=-0.05))


@task("cut_left", "cut", "cut off the left part and push it away", [_cut_left])
def _():
    return Scene([_dough_block(size=(0.28, 0.08, 0.14), color="orange", yield_stress=CUT_YIELD)])


def _cut_back(sc):
    lo, hi = extent(sc, "dough")
    return _cut_stage(
        "Turn the knife so the blade runs from left to right, and cut the back part off the "
        "dough from above, without rotating the knife while cutting.",
        """
            dough = get("dough")
            stage(
                sample("knife", above(backpart(dough)), pitch() > 1.4),
                optimize(
                    require(similar(dough, goal("dough"))),
                    keep(touch(backpart(dough)), end=0.8),
                    keep(pitch() < 0.1)
                )
            )
        """,
    )(cut_plan(sc, "dough", at=float(hi[2] - 0.3 * (hi[2] - lo[2])), axis="z"))


@task("cut_back", "cut", "cut the back part off a dough block", [_cut_back])
def _():
    return Scene([_dough_block(size=(0.18, 0.08, 0.26), color="yellow", yield_stress=CUT_YIELD)])


def _cut_three(sc):
    lo, hi = extent(sc, "dough")
    w = hi[0] - lo[0]
    q0, segs = cut_plan(sc, "dough", at=float(lo[0] + w / 3), lift=True)
    segs = segs + moves(x=float(w / 3)) + cut_plan(sc, "dough", at=0.0)[1]
    return _cut_stage(
        "Cut the long dough into three pieces of about the same length: cut down at one "
        "third from the left, lift the knife, move it right and cut again at two thirds.",
        """
            dough = get("dough")
            stage(
                sample("knife", above(leftpart(dough)), vertical(),
                       x("knife") > x(com(leftpart(dough)))),
                optimize(
                    require(similar(dough, goal("dough"))),
                    require(y("knife") < y(max(pcd(dough))), end=0.25),
                    require(y("knife") > y(max(pcd(dough))) + 0.1, end=0.45),
                    require(x("knife") > x(com(leftpart(rightpart(dough)))), end=0.65),
                    require(y("knife") < y(max(pcd(dough))), end=0.9),
                    keep(yaw() < 0.1)
                )
            )
        """,
        split=3,
    )((q0, segs))


@task("cut_three", "cut", "cut a dough log into three pieces", [_cut_three])
def _():
    return Scene([_dough_block(size=(0.36, 0.07, 0.12), color="brown", yield_stress=CUT_YIELD)])


# ----------------------------------------------------------------------------- multi stage
# Three or more stages each, switching tools and objects. A stage's plan is made from the
# scene the previous stage ended in, as an annotator continues from the last key frame.


def _press_stage(name, depth, instruction, tool="board", at=None, no_break=False):
    def make(sc):
        q0, segs = press_plan(sc, name, tool=tool, depth=depth, at=at)
        sample = f"above({name})"
        tool_word = "board" if tool == "board" else "pusher"
        extra = f"\n                        keep(no_break({name}))," if no_break else ""
        return StagePlan(
            tool,
            q0,
            segs,
            instruction,
            prog(f"""
                {name} = get("{name}")
                stage(
                    sample("{tool_word}", {sample}),
                    optimize(
                        require(similar({name}, goal("{name}"))),{extra}
                        keep(touch({name}), end=0.6)
                    )
                )
            """),
            check_no_break=no_break,
        )

    return make


def _place_stage(name, onto, instruction, axis="z", part_fn=None, part_desc=None, on_top=True):
    """Gripper: pick `name` (or a part of it) and put it on top of `onto` (an object name
    or a callable scene -> particles); with on_top=False put it down in the place of the
    particles `onto` gives (a spot on the floor)."""

    def make(sc):
        px = sc.object(name).x if part_fn is None else part_fn(sc)
        target = sc.object(onto).x if isinstance(onto, str) else onto(sc)
        tlo, thi = extent(sc, target)
        plo, phi = extent(sc, px)
        d = (tlo + thi) / 2.0 - (plo + phi) / 2.0
        t_top = float(thi[1])
        land = t_top + 0.01 if on_top else float(tlo[1]) + 0.004
        q0, segs = grip_plan(
            sc,
            px,
            axis=axis,
            lift=0.0 if on_top else 0.06,
            clear=t_top if on_top else None,
            dx=float(d[0]),
            dz=float(d[2]),
            land=land,
        )
        obj = name if part_desc is None else part_desc
        if isinstance(onto, str):
            body = f"""
                {name} = get("{name}")
                {onto} = get("{onto}")
                stage(
                    sample("gripper", grasp({obj})),
                    optimize(
                        require(gt(y(min(pcd({obj}))), y(max(pcd({onto})))), end=0.5),
                        require(similar({name}, goal("{name}"))),
                        keep(touch({obj}), end=0.8),
                        keep(fix_place({onto}))
                    )
                )
            """
        else:
            body = f"""
                {name} = get("{name}")
                stage(
                    sample("gripper", grasp({obj})),
                    optimize(
                        require(similar({name}, goal("{name}"))),
                        keep(touch({obj}), end=0.8)
                    )
                )
            """
        return StagePlan("gripper", q0, segs, instruction, prog(body))

    return make


def _cut_at_stage(name, frac, instruction, axis="x", split=2, lift=True, part_desc=None, push=0.04):
    """Knife: cut `name` at fraction `frac` of its extent along `axis`, push the smaller
    side away by `push` (so the pieces separate), and lift the knife out."""

    def make(sc):
        lo, hi = extent(sc, name)
        k = 0 if axis == "x" else 2
        at = float(lo[k] + frac * (hi[k] - lo[k]))
        sign = -1.0 if frac < 0.5 else 1.0
        q0, segs = cut_plan(sc, name, at=at, axis=axis, lift=lift, push=sign * push)
        where = name if part_desc is None else part_desc
        # A cut along z turns the knife's blade onto x first, as the instruction says
        # (cut_back's program); the knife must then not turn back while it cuts. The
        # program once sampled an unturned knife for both axes, so the z cut of
        # multi_wrap_press_cut was asked of a blade across the wrong way.
        turn, hold = ("pitch() > 1.4", "pitch() < 0.1") if axis == "z" else \
            ("vertical()", "yaw() < 0.1")
        # The demonstration cuts to the floor, pushes the smaller side away by `push` and
        # lifts; the instruction says so, and the program says it in time, as cut_left's
        # does: the knife's centre below the top (its edge at the floor) once it has had
        # the time to get there, and until then on the cut's side of the pushed part's
        # centre (it once pushed the part before it had cut through, and smeared it), and
        # sampled there too.
        n_down = segs[0][0]
        c = axis
        part = {("x", -1.0): "leftpart", ("x", 1.0): "rightpart",
                ("z", -1.0): "frontpart", ("z", 1.0): "backpart"}[(axis, sign)]
        op = ">" if sign < 0 else "<"
        # "In the middle" is said as a band of 0.01 about the centre: "above" alone lets
        # the knife anywhere over the object, and it once cut a middle at 0.56 for 0.50.
        at_cond = (f'gt({c}("knife"), {c}(com({name})) - 0.01), '
                   f'lt({c}("knife"), {c}(com({name})) + 0.01)' if abs(frac - 0.5) < 1e-9
                   else f'{c}("knife") {op} {c}(com({part}({name})))')

        def program(horizon: int) -> str:
            # by when the demonstration's knife is down, and no sooner than the knife can
            # come down from where the sampler puts it (the middle of above()'s band) at
            # DEADLINE_SHARE of its top speed, what `jaxvl tasks validate` asks:
            # multi_wrap_press_cut's cut once gave it 8 steps for 0.1225, past its reach
            f = min(0.9, float(np.ceil((n_down + 1) / horizon * 20) / 20))
            knife = get_tool("knife")
            need = tool_half_extent(knife)[1] + 0.5 * sum(ABOVE_BAND)
            steps = int(np.ceil(need / (DEADLINE_SHARE * knife.action_scale[1])))
            f = max(f, min(0.9, float(np.ceil(steps / horizon * 20) / 20)))
            return prog(f"""
                {name} = get("{name}")
                stage(
                    sample("knife", above({where}), {turn},
                           {at_cond}),
                    optimize(
                        require(similar({name}, goal("{name}"))),
                        require(y("knife") < y(max(pcd({name}))), end={f:g}),
                        keep({c}("knife") {op} {c}(com({part}({name}))), end={f:g}),
                        keep(touch({where}), end=0.8),
                        keep(roll() < 0.1),
                        keep({hold})
                    )
                )
            """)

        return StagePlan(
            "knife",
            q0,
            segs,
            instruction,
            program,
            check_split=split,
        )

    return make


def _push_stage(name, dx, dz, instruction, part_fn=None, part_desc=None, fixed=None,
                moved=None):
    """A push of `name` (or of the part `part_fn` picks); `fixed`: an object the program
    keeps in place; `moved`: one the push carries along, which the program takes to its
    goal as well (the demonstration moves it, and the instruction says so)."""

    def make(sc):
        target = name if part_fn is None else part_fn(sc)
        q0, segs = push_plan(sc, target, dx=dx, dz=dz)
        obj = name if part_desc is None else part_desc
        fix = f'\n                        keep(fix_place(get("{fixed}"))),' if fixed else ""
        if moved:
            fix += f'\n                        require(similar(get("{moved}"), goal("{moved}"))),'
        # the side the push comes from, as the instruction says (the sampler cannot know it)
        if abs(dz) >= abs(dx):
            side = (f'lt(z("pusher"), z(min(pcd({obj}))))' if dz > 0
                    else f'gt(z("pusher"), z(max(pcd({obj}))))')
        else:
            side = (f'lt(x("pusher"), x(min(pcd({obj}))))' if dx > 0
                    else f'gt(x("pusher"), x(max(pcd({obj}))))')
        return StagePlan(
            "pusher",
            q0,
            segs,
            instruction,
            prog(f"""
                {name} = get("{name}")
                stage(
                    sample("pusher", touch({obj}), {side}),
                    optimize(
                        require(similar({name}, goal("{name}"))),{fix}
                        keep(touch({obj}), end=0.8)
                    )
                )
            """),
        )

    return make


def _squeeze_stage(name, axis, amount, instruction):
    def make(sc):
        q0, segs = squeeze_plan(sc, name, axis=axis, amount=amount)
        # the plates face each other around the object along `axis`, as the instruction says
        turn = "pitch() < 0.1" if axis == "x" else "pitch() > 1.4"
        return StagePlan(
            "double_pushers",
            q0,
            segs,
            instruction,
            prog(f"""
                {name} = get("{name}")
                stage(
                    sample("double pushers", grasp({name}), {turn}),
                    optimize(
                        require(similar({name}, goal("{name}"))),
                        keep(touch({name}), end=0.8)
                    )
                )
            """),
        )

    return make


def _bend_stage(side, dz, instruction):
    def make(sc):
        q0, segs = grip_plan(sc, _rope_end(sc, side), axis="z", lift=0.02, dz=dz)
        end = "rightend" if side == "right" else "leftend"
        return StagePlan(
            "gripper",
            q0,
            segs,
            instruction,
            prog(f"""
                rope = get("rope")
                stage(
                    sample("gripper", grasp({end}(rope))),
                    optimize(
                        require(similar(rope, goal("rope"))),
                        keep(touch({end}(rope)), end=0.8),
                        keep(no_break(rope))
                    )
                )
            """),
            check_no_break=True,
        )

    return make


def _roll_stage(name, instruction):
    def make(sc):
        q0, segs = _roll_segments(sc, name, 0.045)
        return StagePlan(
            "rolling_pin",
            q0,
            segs,
            instruction,
            prog(f"""
                {name} = get("{name}")
                stage(
                    sample("rolling pin", above({name}), horizontal()),
                    optimize(
                        require(similar({name}, goal("{name}"))),
                        keep(touch({name}), end=0.8)
                    )
                )
            """),
        )

    return make


def _right_of_cut(sc, name="log"):
    x = sc.object(name).x
    mid = float(np.median(x[:, 0]))
    return x[x[:, 0] > mid + 0.025]


@task(
    "multi_dumpling",
    "multistage",
    "flatten dough, put the filling on it, fold it",
    [
        _press_stage(
            "dough",
            0.6,
            "Press the white dough flat with the board to make a round "
            "wrapper, then lift the board. Do not touch the red filling.",
        ),
        _place_stage(
            "filling",
            "dough",
            "Grasp the red filling with the gripper, lift it over "
            "the flat dough and put it down on the middle of the dough.",
        ),
        _squeeze_stage(
            "dough",
            "x",
            0.06,
            "Use the double pushers on the left and right of the "
            "dough to fold both sides of the wrapper up around the filling.",
        ),
    ],
)
def _():
    dough = rest_on(S.sphere("dough", (0.38, 0.3, 0.5), 0.07, color="white"))
    filling = rest_on(S.sphere("filling", (0.72, 0.3, 0.5), 0.035, color="red", material="rubber"))
    return Scene([dough, filling])


@task(
    "multi_cut_push_press",
    "multistage",
    "cut a log, push a piece back, press both",
    [
        _cut_at_stage(
            "log",
            0.5,
            "Cut the brown log in the middle with the knife, straight down, into a left and a "
            "right piece, push the right piece a little to the right so the pieces come "
            "apart, and lift the knife out.",
        ),
        _push_stage(
            "log",
            0.0,
            0.12,
            "Push the right piece of the log straight back with the pusher; the left piece "
            "stays where it is.",
            part_fn=_right_of_cut,
            part_desc="rightpart(log)",
        ),
        _press_stage(
            "log",
            0.4,
            "Press both pieces flatter with the board from above, then lift the board.",
        ),
    ],
)
def _():
    log = _dough_block("log", size=(0.3, 0.06, 0.1), color="brown", yield_stress=CUT_YIELD)
    return Scene([log])


@task(
    "multi_snowman",
    "multistage",
    "roll a trough, put a ball on it, push them back",
    [
        _roll_stage(
            "base",
            "Press the rolling pin down across the middle of the yellow base and roll it a "
            "little to the front and back to press a trough into it, then lift the pin. Keep "
            "away from the ball.",
        ),
        _place_stage(
            "ball",
            "base",
            "Grasp the white ball with the gripper, lift it and put it "
            "down on the middle of the flat base.",
        ),
        _push_stage(
            "base",
            0.0,
            0.1,
            "Use the pusher on the floor in front of the yellow base to push the base and the "
            "white ball on it toward the back; the ball ends at the back edge of the base.",
            part_fn=lambda sc: np.concatenate([sc.object("base").x, sc.object("ball").x]),
            # Until 2026-12-25 the program named the base alone. At 500 iterations it put
            # the base on its key frame (own IoU 0.890) and left the ball 0.109 right and
            # 0.044 forward of its place (own IoU 0.000): the scene scored 0.596 for a
            # threshold of 0.61 at half the loss of the 60-iteration pass. The instruction
            # says where the ball ends, and the IoU is the whole scene's, so the program
            # takes the ball to its goal as well.
            moved="ball",
        ),
    ],
)
def _():
    base = _dough_block("base", size=(0.16, 0.08, 0.16), center=(0.4, 0.5), color="yellow")
    ball = rest_on(S.sphere("ball", (0.72, 0.3, 0.5), 0.045, color="white", material="rubber"))
    return Scene([base, ball])


@task(
    "multi_rope_u",
    "multistage",
    "bend a rope into a U and push a cube into it",
    [
        _bend_stage(
            "right",
            -0.15,
            "Grasp the right end of the blue rope and pull it toward the "
            "front, bending the rope. Do not break it.",
        ),
        _bend_stage(
            "left",
            -0.15,
            "Now grasp the left end of the rope and pull it toward the "
            "front as well, so the rope forms a U that opens to the front.",
        ),
        # Until 2026-12-24 this said "Do not move the rope" and kept it in place
        # (fix_place), but the demonstration's cube presses the bend of the U back by 0.055
        # (up to 0.087) as it stops in the opening, and no demonstration that stops short
        # of the rope ends inside the U (dataset/README.md). With the cube at its goal and
        # the rope unmoved the scene scores 0.30 against the goal, for a threshold of 0.60:
        # no solution that kept the rope still could pass. The instruction now says what
        # the demonstration does, and the program takes the rope to its goal too.
        _push_stage(
            "cube",
            0.0,
            0.16,
            "Use the pusher to push the red cube straight back into "
            "the opening of the U, until it presses the bend of the rope back a little.",
            moved="rope",
        ),
    ],
)
def _():
    rope = _rope(center=(0.5, 0.62), length=0.4)
    cube = rest_on(S.cube("cube", (0.5, 0.3, 0.26), 0.06, color="red", material="rubber"))
    return Scene([rope, cube])


def _hole_left(sc):
    lo, hi = extent(sc, "dough")
    return ((lo[0] * 2 + hi[0]) / 3, 0.0, (lo[2] + hi[2]) / 2)


def _press_at(name, depth, at_fn, instruction, groove=0.0):
    """Pusher from above at at_fn(scene), down to `depth`; with `groove`, slide along x by
    that much before coming up (a groove instead of a hole)."""

    def make(sc):
        sp = _press_stage(name, depth, instruction, tool="pusher", at=at_fn(sc))(sc)
        if groove:
            down, up = sp.segments
            sp.segments = [down] + moves(x=groove) + [up]
            # Say in time what the instruction says in words (as cut_left's program does):
            # from above the left part, the pusher's bottom in the dough by a fifth of the
            # horizon, right of the middle by half of it, out by two thirds. The pusher's
            # centre is 0.06 above its bottom; "in" is its centre within 0.04 of the top
            # (its bottom 0.02 below it), "out" its centre 0.08 above (bottom clear).
            # The generic press program (above the whole dough, shape only) scored 0.737
            # for a threshold of 0.87 at 60 iterations and 0.723 at 300.
            sp.program = prog(f"""
                {name} = get("{name}")
                stage(
                    sample("pusher", above(leftpart({name}))),
                    optimize(
                        require(similar({name}, goal("{name}"))),
                        require(y("pusher") < y(max(pcd({name}))) + 0.04, end=0.2),
                        require(x("pusher") > x(com({name})), end=0.5),
                        require(y("pusher") > y(max(pcd({name}))) + 0.08, end=0.7),
                        keep(touch({name}), end=0.5)
                    )
                )
            """)
        return sp

    return make


@task(
    "multi_press_carve_cut",
    "multistage",
    "press, carve a hole, cut off the right",
    [
        _press_stage(
            "dough", 0.3, "Press the dough a little flatter with the board, then lift the board."
        ),
        _press_at(
            "dough",
            0.7,
            _hole_left,
            "Carve a groove into the dough: push the pusher down into its left part from "
            "above, drag it to the right through the middle, then pull it out.",
            groove=0.1,
        ),
        _cut_at_stage(
            "dough",
            0.72,
            "Cut off the right end of the dough with the knife, straight down, push it a "
            "little to the right so it comes apart, and lift the knife.",
            part_desc="rightpart(dough)",
        ),
    ],
)
def _():
    return Scene([_dough_block(size=(0.26, 0.1, 0.16), color="pink", yield_stress=CUT_YIELD)])


@task(
    "multi_sort",
    "multistage",
    "rearrange three cubes",
    [
        _push_stage(
            "red",
            0.0,
            0.14,
            "Push the red cube on the left straight back with the "
            "pusher. Leave the other cubes where they are.",
            fixed="green",
        ),
        _push_stage(
            "blue",
            0.0,
            -0.14,
            "Push the blue cube on the right toward the front with "
            "the pusher. Leave the green cube where it is.",
            fixed="green",
        ),
        _place_stage(
            "green",
            lambda sc: sc.object("green").x + np.float32([0.2, 0.0, 0.0]),
            "Grasp the green cube with the gripper and put it down to the right, where "
            "the blue cube was.",
            on_top=False,
        ),
    ],
)
def _():
    cubes = [
        rest_on(S.cube(c, (x, 0.3, 0.5), 0.08, color=c, material="rubber", seed=i))
        for i, (c, x) in enumerate((("red", 0.3), ("green", 0.5), ("blue", 0.7)))
    ]
    return Scene(cubes)


@task(
    "multi_tower",
    "multistage",
    "stack two cubes on a base, then press a ball flat",
    [
        _place_stage(
            "red",
            "base",
            "Grasp the red cube with the gripper and put it on top of the white base.",
        ),
        _place_stage("green", "red", "Grasp the green cube and put it on top of the red cube."),
        _press_stage(
            "ball",
            0.5,
            "Press the yellow ball in the front left flat with the board, without touching "
            "the tower.",
        ),
    ],
)
def _():
    base = _dough_block("base", size=(0.14, 0.06, 0.14), center=(0.5, 0.5), material="iron")
    red = rest_on(S.cube("red", (0.24, 0.3, 0.5), 0.08, color="red", material="rubber"))
    green = rest_on(
        S.cube("green", (0.76, 0.3, 0.5), 0.07, color="green", material="rubber", seed=1)
    )
    ball = rest_on(S.sphere("ball", (0.22, 0.3, 0.2), 0.06, color="yellow"))
    return Scene([base, red, green, ball])


@task(
    "multi_cut_three_press",
    "multistage",
    "cut a log in three, press the pieces",
    [
        _cut_at_stage(
            "log",
            0.34,
            "Cut the log with the knife at one third from its left end, straight down, push "
            "the left piece a little to the left so the pieces come apart, and lift the knife.",
            part_desc="leftpart(log)",
        ),
        _cut_at_stage(
            "log",
            0.66,
            "Cut the log again at one third from its right end, push the right piece a "
            "little to the right, and lift the knife, so there are three pieces apart.",
            split=3,
            part_desc="rightpart(log)",
        ),
        _press_stage(
            "log",
            0.6,
            "Press all three pieces a little flatter with the board from above, then lift "
            "the board; keep the pieces apart.",
        ),
    ],
)
def _():
    return Scene(
        [_dough_block("log", size=(0.36, 0.07, 0.12), color="brown", yield_stress=CUT_YIELD)]
    )


def _over_wall_stage(sc):
    return _over_wall(sc)


def _back_over_wall(sc):
    q0, segs = grip_plan(
        sc, sc.object("cube").x, axis="z", lift=0.0, clear=top(sc, "wall"), dx=-0.3
    )
    return StagePlan(
        "gripper",
        q0,
        segs,
        "Grasp the white cube again, lift it above the wall and carry it back over to the "
        "left side, then put it down. Do not touch the wall.",
        prog("""
            cube = get("cube")
            wall = get("wall")
            stage(
                sample("gripper", grasp(cube)),
                optimize(
                    require(gt(y(min(pcd(cube))), y(max(pcd(wall)))), end=0.5),
                    require(lt(x(com(cube)), x(com(wall)))),
                    require(similar(cube, goal("cube"))),
                    keep(touch(cube), end=0.8),
                    keep(fix_place(wall))
                )
            )
        """),
    )


@task(
    "multi_wall_over_and_back",
    "multistage",
    "lift a cube over a wall, push it back, carry it back over",
    [
        _over_wall_stage,
        _push_stage(
            "cube",
            0.0,
            0.1,
            "Push the white cube straight back with the pusher, keeping the black wall where "
            "it is.",
            fixed="wall",
        ),
        _back_over_wall,
    ],
)
def _():
    wall = _dough_block(
        "wall", size=(0.06, 0.07, 0.3), center=(0.5, 0.5), color="black", material="iron"
    )
    cube = rest_on(S.cube("cube", (0.34, 0.3, 0.5), 0.07, color="white", material="rubber"))
    return Scene([wall, cube])


@task(
    "multi_wrap_press_cut",
    "multistage",
    "wrap a rope in a mat, press it, cut the roll",
    [
        _squeeze_stage(
            "mat",
            "x",
            0.1,
            "Push both ends of the green mat toward the blue rope in "
            "the middle with the double pushers, so the mat wraps around the rope.",
        ),
        _press_stage(
            "mat", 0.3, "Press the wrapped roll down gently with the board, then lift the board."
        ),
        _cut_at_stage(
            "mat",
            0.5,
            "Turn the knife so the blade runs left to right and cut the roll in the middle, "
            "from above, into a front and a back half; push the back half a little to the "
            "back so the halves come apart, and lift the knife.",
            axis="z",
        ),
    ],
)
def _():
    mat = _mat(width=0.36, depth=0.16)
    mat = S.set_material(mat, "dough", yield_stress=CUT_YIELD)
    rope = S.rope("rope", center=(0.5, 0.3, 0.5), length=0.14, axis="z", radius=0.03)
    rope = S.set_material(rope, "dough", yield_stress=CUT_YIELD)
    return Scene([mat, stack_on(rope, mat)])


README_HEAD = """# The jaxvl task set

Soft-body manipulation tasks after DiffVL's SoftVL100, made by code: `make_tasks.py` builds
each initial scene with `jaxvl.scene` builders and makes every goal key frame by simulating a
scripted tool demonstration with `jaxvl.sim` at the CPU scale (`SimConfig.reduced()`: 32^3
grid, dt 2e-4, 10 substeps), so every goal is reachable with the physics the solver uses.
The format is described in `jaxvl/tasks/format.py` (`task.json` + one `.npz` per key frame).

- Regenerate: `python dataset/make_tasks.py` (all) or `--only NAME ...`; check the committed
  files: `python dataset/make_tasks.py --check`; list or validate: `jaxvl tasks list`,
  `jaxvl tasks validate dataset/tasks`.
- Thresholds: a stage succeeds when the final IoU (on the task's grid) with the goal key
  frame reaches i0 + 0.5 (1 - i0), i0 being the IoU of the stage's start with its goal (the
  demonstration itself reaches 1); `check_no_break` / `check_split` add the break and piece
  checks the instruction asks for.
- Split checks are kept only where the demonstration's own goal has the pieces by the
  evaluation's rule (`jaxvl.eval.metrics.count_pieces`, radius 0.03): at 32^3 the knife
  (1.3 cells thick) leaves the cut pieces closer than that, so most cuts carry none.
- Horizons count the demonstration's env steps plus up to 30 settling steps (the goal is
  saved when the scene has come to rest), rounded up to a multiple of 10.
- Every goal is checked to be at rest as the solver loads it (velocities 0, the tool held
  still): in 30 env steps no object's centre moves more than 0.02. Carried objects are put
  down slowly, so none is saved mid-bounce.
- Known flaws: `jaxvl tasks validate dataset/tasks` warns on one stage whose goal has
  moved an object the program keeps in place (`fix_place`): `multi_tower` stage 1 (the red
  cube, 0.035, pushed as the green one is put on it). A solution that keeps the cube where
  it was can still pass (the goal with the cube put back scores 0.870 for a threshold of
  0.82). Two more such stages were changed on 2026-12-24, when the check learned to say
  whether the threshold stays in reach. In `wind_post` the rope, pulled around the post,
  drags it 0.099 (moving the post or shortening the pull left it moving 0.03-0.12); with
  the post kept in place the stage could score at most 0.609 for 0.62. In `multi_rope_u`
  stage 2 the cube presses the bend of the U back 0.055 as it stops in the opening (a
  demonstration that stopped the push 0.03 short of the rope, tried 2026-12-17, still
  moved it 0.040, and one stopping two cells short would leave the cube outside the U,
  which the rope, springing back, makes only 0.03-0.08 deep); with the rope kept in place
  it could score at most 0.302 for 0.60. No solution that followed those two instructions
  could pass, so they now say what the demonstrations do (the post is dragged a little to
  the left; the cube presses the bend back a little), and the programs take that object
  to its goal as well instead of keeping it in place. Since 2026-12-25 it also warns where
  a stage's goal moves an object by more than 0.02 that the program gives no goal (no
  `goal`, `others_goals` or `fix_place` names it), so the loss cannot see where it ends
  while the stage's IoU scores it. Written after `multi_snowman`'s push was seen to name
  the base and not the ball on it (at 500 iterations it put the base on its key frame and
  the ball 0.11 off, 0.596 for 0.61), it warns on that program, which now takes the ball
  to its goal too. It warns on five more stages, left as they are: `multi_dumpling` stage 2 (the filling,
  0.025, as the wrapper is folded around it), `multi_sort` stages 1 and 2 (the red cube
  0.022, the blue 0.049, nudged by the pushes) and `multi_wrap_press_cut` stages 1 and 2
  (the rope inside the mat, 0.077 and 0.049, pressed and cut with it); left where they
  start, each scene still scores above its threshold (0.900, 0.843, 0.680, 0.793, 0.957
  for 0.83, 0.70, 0.64, 0.68, 0.80). It also warns on
  `multi_wrap_press_cut`'s last key frame, where the knife has cut through the mat pressed
  onto the rope: their closest particles are 0.0022 apart, under half their spacing
  (0.0036), for 3 particles of each. That frame is only a goal, compared and never simulated from.
- Programs rewritten after their solves were seen (so these tasks are not held out):
  `cut_left`, `cut_three`, `wind_cross` and `wind_post` (to say in time what the
  instruction says), `deform_carve`, `deform_press` and `fold_drape_rope` (to sample where
  it says), and on 2026-12-14 the multi-stage knife stages (turned for a cut along z, the
  cut-off side pushed 0.04 away and said so in the instruction, a middle cut sampled at
  the middle) and `multi_press_carve_cut`'s groove (in, across, out, in time), and on
  2026-12-24 `wind_post` and `multi_rope_u`'s push (an object the demonstration moves,
  which the program kept in place; above), and on 2026-12-25 `multi_snowman`'s push (an
  object the demonstration moves, which the program gave no goal; above) and
  `multi_wrap_press_cut`'s cut (the knife into the roll by 0.3 of the stage, not 0.2:
  eight steps of at most 0.015 each could not bring it down 0.1225 from the middle of
  where the sampler puts it; `jaxvl tasks validate` warns of such a deadline, and the
  generator now gives a knife stage at least the time to come down at 80 % of its top
  speed).
- Scale: particles at 2.5e5 per unit volume (`jaxvl.scene.DENSITY["cpu"]`); pass
  `scale="paper"` to the builders for the original's 1.25e6 (10k per 0.2^3).

| name | category | stages | tools | particles | horizons | thresholds | checks | instruction (first stage) |
|---|---|---|---|---|---|---|---|---|
"""


PICTURES = "<!-- pictures: begin -->"  # render_pictures.py's section starts here


def readme(tasks: list[Task]) -> str:
    """The README text: the header and one table row per task."""
    rows = []
    for t in tasks:
        tools = ", ".join(dict.fromkeys(s.tool for s in t.stages))
        hs = " / ".join(str(s.horizon) for s in t.stages)
        ths = " / ".join(f"{s.threshold:.2f}" for s in t.stages)
        instr = t.stages[0].instruction.replace("|", "/")
        checks = " / ".join(
            ("no-break" if s.check_no_break else "")
            + (f"split {s.check_split}" if s.check_split else "")
            or "-"
            for s in t.stages
        )
        rows.append(
            f"| {t.name} | {t.category} | {len(t.stages)} | {tools} | {t.n_particles} | {hs} "
            f"| {ths} | {checks} | {instr} |"
        )
    n_single = sum(len(t.stages) == 1 for t in tasks)
    tail = (
        f"\n{len(tasks)} tasks: {n_single} single-stage (4 per category), "
        f"{len(tasks) - n_single} multi-stage.\n"
    )
    return README_HEAD + "\n".join(rows) + "\n" + tail


def write_readme(tasks: list[Task], out: Path) -> None:
    """`readme(tasks)` into `out`, keeping the key-frame pictures' section that
    render_pictures.py wrote there (it was dropped whenever a task was made again)."""
    old = out.read_text() if out.exists() else ""
    kept = old[old.index(PICTURES):] if PICTURES in old else ""
    out.write_text(readme(tasks) + ("\n" + kept if kept else ""))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--only", nargs="*", default=None, help="task names")
    p.add_argument("--check", action="store_true", help="regenerate and compare")
    p.add_argument("--list", action="store_true")
    p.add_argument("--out", default=str(ROOT))
    args = p.parse_args(argv)
    names = args.only or sorted(PLANS)
    unknown = [n for n in names if n not in PLANS]
    if unknown:
        print(f"unknown tasks {unknown}; known: {sorted(PLANS)}", file=sys.stderr)
        return 2
    if args.list:
        print("\n".join(names))
        return 0
    t_all = time.time()
    failed = []
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) if args.check else Path(args.out)
        for name in names:
            t0 = time.time()
            try:
                task_obj = build(PLANS[name])
            except (ValueError, RuntimeError) as e:  # a broken demonstration: report, go on
                print(f"{name:28s} FAILED: {type(e).__name__}: {e}", flush=True)
                failed.append(name)
                continue
            path = save_task(task_obj, out / name)
            msg = ""
            if args.check:
                ref = ROOT / name
                if not ref.is_dir():
                    diffs = ["not committed"]
                else:
                    diffs = tasks_equal(load_task(ref), load_task(path), atol=CHECK_ATOL)
                msg = "OK" if not diffs else "DIFFERS: " + "; ".join(diffs)
                if diffs:
                    failed.append(name)
            ious = ", ".join(f"{s.threshold:.2f}" for s in task_obj.stages)
            print(
                f"{name:28s} {task_obj.n_particles:5d} particles, stages {len(task_obj.stages)}, "
                f"thresholds [{ious}]  {time.time() - t0:5.1f}s {msg}",
                flush=True,
            )
    print(f"total {time.time() - t_all:.1f}s for {len(names)} tasks")
    if not args.check and Path(args.out) == ROOT:
        from jaxvl.tasks import list_tasks

        tasks = [load_task(p) for p in list_tasks(ROOT)]
        tasks.sort(key=lambda t: (CATEGORIES.index(t.category), t.name))
        write_readme(tasks, ROOT.parent / "README.md")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
