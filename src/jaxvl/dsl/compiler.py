"""`CheckedProgram` -> per stage a `SampleSpec` and a pure, jit-able objective.

What a stage's objective sees. ``objective(traj)`` reads ``traj.x`` (T+1, n, 3) and
``traj.tool_q`` (T+1, pose_dim) only, with T+1 = the number of frames ("T" below is
that number, frame 0 included, as in the original). It returns ``(loss, terms)``:
``terms`` maps a readable name per ``keep``/``require`` (``"require(similar)"``,
``"keep(touch)#2"`` for a repeat) to its weighted value, and ``loss = sum(terms)``.

Everything the program names is fixed when the stage is compiled, from the stage's
initial key frame (the ``scene`` passed in) and the next key frame (``goal_scene``):

- object and part masks are static particle subsets: ``leftpart(obj)`` is the particles
  left of the object's centroid *at the stage start*; the same particles are followed
  through the trajectory even when they move;
- goal point sets are constants (positions from ``goal_scene``);
- ``no_break`` neighbour pairs come from the stage start (``jaxvl.geom.neighbour_pairs``,
  k = 10, r = 0.029 as the original); their rest lengths from ``traj.x[0]``;
- the tool is the stage's `jaxvl.sim.ToolSpec`; ``touch``/``away`` use
  ``jaxvl.sim.tool_sdf``; tool angles are the Euler entries of ``tool_q`` (q[3:6]; for
  the two-pose "pair" layout the mean of both) relative to frame 0.

Temporal semantics (T = number of frames):

- ``require(c, end)`` evaluates c at frame ``int((T - 1) * end)``;
- ``keep(c, start, end)`` evaluates c at frames ``int(start * T) .. int(end * T) - 1``
  (at least one frame: an empty range is widened to the frame ``int(start * T)``,
  clipped to the last frame) and takes their **mean**, not the original's sum, so that
  weights do not depend on the horizon; ``keep_reduce="sum"`` restores the original;
- both are scaled by ``temporal_weight`` = 20 as in the original, so a ``keep`` term
  with the mean is the original's per-frame scale.

Function values and default weights (``weights=`` overrides per function name). The
weight multiplies the function's value where the function is evaluated, so
``and(similar(...), touch(...))`` weighs each part by its own weight:

==============  ======  ==========================================================
function        weight  value
==============  ======  ==========================================================
similar(a, b)   10      debiased Sinkhorn divergence, p = 1, blur 0.01 (uniform weights
                        over each point set; gathering the masked particles is the same
                        as weighting all particles by the mask, and cheaper)
touch(o)        0.5     sum over tool bodies of relu(min_i sdf_b(x_i) - 0.01), i in o
away()          0.1     relu(0.1 - min_b relu(min_i sdf_b(x_i) - 0.01)), i over all
                        particles (the original's -min(., 0.1), shifted by 0.1 so it
                        is 0 when satisfied; the gradient is the same)
fix_place(o)    100     mean_i |x_i(t) - x_i(0)|^2
fix_shape(o)    100     the same after subtracting each frame's centre of mass
no_break(o)     0.2     relu(max over the start's neighbour pairs of (|x_i - x_j| -
                        rest length) - 0.01) (`jaxvl.geom.no_break_loss` with rest
                        lengths from traj.x[0]; the original used the raw length, which
                        is not 0 for an intact object)
l2(a, b)        1       |a - b|
lt/le(a, b)     1       relu(a - b) (summed over components for Vecs); with
                        ``hinge_width`` w > 0 the Huber hinge h_w(a - b) (below)
gt/ge(a, b)     1       relu(b - a), or h_w(b - a)
vertical()      1       mean over bodies of 1 - R_yy^2 (the body y axis' world-y
                        component; 0 when the main axis is vertical)
horizontal()    1       mean over bodies of R_yy^2
==============  ======  ==========================================================

Scalars and vectors: ``com`` is the mean position, ``min``/``max`` per axis, ``x/y/z``
components, ``roll/pitch/yaw`` = |wrap(angle_t - angle_0)|, a tool string = the tool's
position (the mean of its body centres).

Sample specs. ``sample(tool, c...)`` becomes `SampleSpec(tool, constraints, score_fn)`.
Constraints (records for `jaxvl.solve.sample_pose`, masks over the scene's particles):
``grasp(o)`` (or a bare object) -> ``PoseConstraint("grasp", mask)``; ``above(o)`` ->
``"above"``; ``touch(o)`` -> ``"touch"`` (plus its score); ``l2(<tool>, com(o))`` ->
two ``"set_center"`` records (axis 0 and 2: the tool's x and z at the object's centre, as
the original's rule; the height stays free so the sampler can find a collision-free
pose, and the l2 score pulls it close); ``vertical()``/``horizontal()`` -> ``"vertical"``/``"horizontal"``;
an angle bound ``roll() < c`` (also ``lt``/``le``, pitch, yaw) -> ``"fix_roll"`` ...
with value 0; ``roll() > c`` (``gt``/``ge``) -> ``"turn"`` (the sampler then draws that
angle from [c, max(c, pi/2)] off the default pose instead of keeping it at rest). Every Cond written in ``sample`` (touch, comparisons, away, ...) is a term
of ``score_fn(x0, q)``: its weighted value on the initial scene with the tool at pose q
(angles relative to the tool's default pose), lower is better, 0 when all hold.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxvl import geom, sim
from jaxvl.dsl.checker import CheckedProgram, CheckedStage, Value, check
from jaxvl.dsl.errors import DSLError
from jaxvl.dsl.parser import parse
from jaxvl.scene import Scene

DEFAULT_WEIGHTS: dict[str, float] = {
    "similar": 10.0,
    "fix_place": 100.0,
    "fix_shape": 100.0,
    "touch": 0.5,
    "no_break": 0.2,
    "away": 0.1,
}
WEIGHTED_FUNCTIONS = ("similar", "fix_place", "fix_shape", "touch", "no_break", "away", "l2",
                      "lt", "le", "gt", "ge", "vertical", "horizontal")


@struct.dataclass
class CompileConfig:
    """Static settings of the compiled losses (all hashable; none is traced).

    Attributes:
        weights: (function, weight) pairs overriding `DEFAULT_WEIGHTS`; functions not
            listed weigh 1.
        temporal_weight: factor of every keep/require term (the original's 20).
        keep_reduce: "mean" (default) or "sum" (the original) over a keep's frames.
        touch_eps: contact tolerance of touch/away (unit-cube lengths).
        away_dist: the clearance away() asks for beyond touch_eps.
        blur: Sinkhorn blur of similar.
        no_break_k, no_break_r: neighbour query of no_break (k nearest within r).
        frame_batch: a keep evaluates its frames `frame_batch` at a time (vmapped within
            a batch, batches in sequence: `jax.lax.map`), which bounds the memory of a
            keep(similar(...)) over a long horizon.
        hinge_width: 0 (the original's relu) or w > 0: the comparisons lt/le/gt/ge use
            the Huber hinge h_w(z) = 0 for z <= 0, z^2 / 2w for 0 < z < w, z - w/2
            beyond. It is differentiable where relu has its kink, so a step that crosses
            a just-met comparison costs z^2 / 2w instead of z; it is still exactly 0
            where the comparison holds, and within w/2 of relu elsewhere. Not in the
            original; in unit-cube lengths (radians for angles).
    """

    weights: tuple = struct.field(pytree_node=False, default=())
    temporal_weight: float = struct.field(pytree_node=False, default=20.0)
    keep_reduce: str = struct.field(pytree_node=False, default="mean")
    touch_eps: float = struct.field(pytree_node=False, default=0.01)
    away_dist: float = struct.field(pytree_node=False, default=0.1)
    blur: float = struct.field(pytree_node=False, default=0.01)
    no_break_k: int = struct.field(pytree_node=False, default=10)
    no_break_r: float = struct.field(pytree_node=False, default=0.029)
    frame_batch: int = struct.field(pytree_node=False, default=16)
    hinge_width: float = struct.field(pytree_node=False, default=0.0)

    def weight(self, fn: str) -> float:
        table = dict(DEFAULT_WEIGHTS)
        table.update(dict(self.weights))
        return float(table.get(fn, 1.0))


@dataclasses.dataclass(frozen=True)
class PoseConstraint:
    """One constraint on a stage's initial tool pose (for `jaxvl.solve.sample_pose`).

    Attributes:
        kind: "grasp", "above", "touch", "set_center", "vertical", "horizontal",
            "fix_roll", "fix_pitch", "fix_yaw" (from ``roll() < c`` ...) or "turn" (from
            ``roll() > c`` ...: that angle at least c off the default pose).
        mask: (n,) bool, the particles it refers to, or None.
        value: the angle for fix_* and turn (radians), else None.
        axis: the rotation axis for fix_* and turn (0, 1, 2) or the coordinate axis for
            set_center (0 = x, 2 = z; None would mean all three).
    """

    kind: str
    mask: np.ndarray | None = None
    value: float | None = None
    axis: int | None = None


@dataclasses.dataclass(frozen=True)
class SampleSpec:
    """A stage's tool and the constraints on its initial pose.

    Attributes:
        tool: a `jaxvl.sim.TOOLS` key.
        constraints: `PoseConstraint`s, in program order.
        score_fn: (x0: (n, 3), q: (pose_dim,)) -> () penalty of the Conds written inside
            sample(...), 0 when there are none; pure and jit-able; lower is better.
        score_terms: names of the Conds in score_fn, in order.
    """

    tool: str
    constraints: tuple[PoseConstraint, ...]
    score_fn: Callable
    score_terms: tuple[str, ...] = ()


@dataclasses.dataclass(frozen=True)
class CompiledStage:
    """One compiled stage.

    Attributes:
        tool: a `jaxvl.sim.TOOLS` key.
        sample: the stage's `SampleSpec`.
        objective: (traj) -> (loss (), terms dict[str, ()]); pure, jit-able, reads
            traj.x (T+1, n, 3) and traj.tool_q (T+1, pose_dim).
        term_names: the keys of `terms`, in program order.
        feasible: (traj) -> () bool, whether every no_break(o) of optimize(...) holds as a
            hard test (o not torn at the last frame its term sees); None when there is
            none. The optimiser ranks iterates that hold it above those that do not.
        no_break_pairs: per no_break in the stage, (pairs (P, 2) int32, valid (P,) bool)
            at the stage start, for break checks in evaluation.
        n_particles: n, the particle count the objective expects.
        index: the stage's position in the program (0-based).
        line: the source line of the stage(...) call.
        touch_mask: (n,) bool union of the objects the objective's touch() terms name, or
            None; the pose sampler's distance score uses it when sample(...) names no
            object (DiffVL's sampler always scored the distance to the touched object).
    """

    tool: str
    sample: SampleSpec
    objective: Callable
    term_names: tuple[str, ...]
    feasible: Callable | None = None
    no_break_pairs: tuple = ()
    n_particles: int = 0
    index: int = 0
    line: int = 0
    touch_mask: np.ndarray | None = None


@dataclasses.dataclass(frozen=True)
class CompiledProgram:
    """The compiled stages of a program, plus the checked program they came from."""

    stages: tuple[CompiledStage, ...]
    checked: CheckedProgram


class Frame(NamedTuple):
    """What a Cond is evaluated on: one frame plus the stage's first frame."""

    x: jax.Array  # (n, 3) particle positions now
    q: jax.Array  # (pose_dim,) tool pose now
    x0: jax.Array  # (n, 3) particle positions at the stage's first frame
    q0: jax.Array  # (pose_dim,) tool pose at the stage's first frame


def huber_hinge(z: jax.Array, width: float) -> jax.Array:
    """relu(z) for width 0; else 0 for z <= 0, z^2 / 2 width below width, z - width / 2
    above (`CompileConfig.hinge_width`). Elementwise; its gradient is min(relu(z) / width, 1).
    """
    r = jax.nn.relu(z)
    if width <= 0:
        return r
    return jnp.where(r < width, 0.5 * r * r / width, r - 0.5 * width)


def _wrap(a):
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))


def _term_name(t: Value, counts: dict) -> str:
    """The objective's name of keep/require term `t`: "require(similar)", "keep(lt)#2"
    (`counts`: the labels so far in the stage, updated)."""
    cond = t.args[0]
    label = f"{t.op}({cond.op if cond.op != 'hinge' else cond.params[0]})"
    counts[label] = counts.get(label, 0) + 1
    return label if counts[label] == 1 else f"{label}#{counts[label]}"


class _StageCompiler:
    """Builds the closures of one stage. Host-side: masks, goals, pairs in NumPy."""

    def __init__(self, checked: CheckedProgram, stage: CheckedStage, scene: Scene,
                 goal_scene: Scene | None, cfg: CompileConfig):
        self.checked = checked
        self.stage = stage
        self.scene = scene
        self.goal_scene = goal_scene
        self.cfg = cfg
        self.spec = sim.get_tool(stage.tool)
        self.x_start = scene.positions().astype(np.float32)
        self.ids = scene.object_ids()
        self.n = int(self.x_start.shape[0])
        self.pairs: list = []
        self.touch_masks: list = []  # the objects touch() names, for the pose sampler

    def error(self, kind: str, message: str, v: Value) -> DSLError:
        return DSLError(kind, message, v.line, v.column, self.checked.program.source)

    # ----- static point sets -------------------------------------------------------
    def obj_mask(self, v: Value) -> np.ndarray:
        """(n,) bool mask of an Obj value over the stage's particles."""
        if v.op == "objects":
            mask = np.isin(self.ids, np.asarray(v.params[0], np.int32))
        elif v.op == "part":
            base = self.obj_mask(v.args[0])
            mask = np.asarray(geom.part_mask(self.x_start, base, v.params[0]), bool)
        else:
            raise self.error("type", f"expected an object; found {v.type} ({v.op})", v)
        if not mask.any():
            raise self.error("unknown_object", "this selects no particle in the stage's scene",
                             v)
        return mask

    def goal_points(self, v: Value) -> np.ndarray:
        """(m, 3) float32 goal positions of a Goal value."""
        if self.goal_scene is None:
            raise self.error("structure", "goal(...) needs the next key frame: pass goal_scene "
                             "to compile_program", v)
        if v.op == "goal_objects":
            names = [self.checked.scene.objects[i].name for i in v.params[0]]
            missing = [nm for nm in names if nm not in self.goal_scene.names]
            if missing:
                raise self.error("unknown_object", f"the goal key frame has no object "
                                 f"{missing[0]!r} (its objects: {self.goal_scene.names})", v)
            pts = np.concatenate([self.goal_scene.object(nm).x for nm in names], 0)
        elif v.op == "part":
            base = self.goal_points(v.args[0])
            mask = np.asarray(geom.part_mask(base, np.ones(len(base), bool), v.params[0]), bool)
            pts = base[mask]
        elif v.op == "goal_of":
            return self.goal_points(self._as_goal(v.args[0]))
        else:
            raise self.error("type", f"expected a goal; found {v.type} ({v.op})", v)
        if len(pts) == 0:
            raise self.error("unknown_object", "this goal has no points in the goal key frame",
                             v)
        return np.asarray(pts, np.float32)

    def _as_goal(self, v: Value) -> Value:
        if v.op == "objects":
            return dataclasses.replace(v, type="Goal", op="goal_objects")
        if v.op == "part":
            return dataclasses.replace(v, type="Goal", args=(self._as_goal(v.args[0]),))
        raise self.error("type", f"goal of {v.op} is not defined", v)

    def points(self, v: Value) -> Callable:
        """Frame -> (k, 3) positions of an Obj / Goal / Points value."""
        if v.type == "Points" or v.op == "pcd":
            return self.points(v.args[0])
        if v.type == "Obj":
            idx = np.nonzero(self.obj_mask(v))[0].astype(np.int32)
            return lambda f: f.x[idx]
        pts = self.goal_points(v)
        return lambda f: jnp.asarray(pts, f.x.dtype)

    # ----- values --------------------------------------------------------------------
    def value(self, v: Value) -> Callable:
        """Frame -> the value's array (Scalar (), Vec (3,), Cond ())."""
        op = v.op
        w = self.cfg.weight
        if op == "const":
            c = float(v.params[0])
            return lambda f: jnp.asarray(c, f.x.dtype)
        if op == "neg":
            a = self.value(v.args[0])
            return lambda f: -a(f)
        if op == "arith":
            a, b = self.value(v.args[0]), self.value(v.args[1])
            return (lambda f: a(f) + b(f)) if v.params[0] == "+" else (lambda f: a(f) - b(f))
        if op == "com":
            p = self.points(v.args[0])
            return lambda f: jnp.mean(p(f), axis=0)
        if op in ("min", "max"):
            p = self.points(v.args[0])
            red = jnp.min if op == "min" else jnp.max
            return lambda f: red(p(f), axis=0)
        if op == "component":
            a, axis = self.value(v.args[0]), int(v.params[0])
            return lambda f: a(f)[axis]
        if op == "tool_pos":
            spec = self.spec
            return lambda f: jnp.mean(sim.tool_body_poses(spec, f.q)[0], axis=0)
        if op == "angle":
            axis = int(v.params[0])
            ang = self._angles
            return lambda f: jnp.abs(_wrap(ang(f.q)[axis] - ang(f.q0)[axis]))
        if op == "l2":
            a, b, k = self.value(v.args[0]), self.value(v.args[1]), w("l2")
            return lambda f: k * geom.safe_norm(a(f) - b(f))
        if op == "hinge":
            a, b, fn = self.value(v.args[0]), self.value(v.args[1]), v.params[0]
            k, width = w(fn), float(self.cfg.hinge_width)
            if fn in ("lt", "le"):
                return lambda f: k * jnp.sum(huber_hinge(a(f) - b(f), width))
            return lambda f: k * jnp.sum(huber_hinge(b(f) - a(f), width))
        if op == "and":
            parts = [self.value(a) for a in v.args]
            return lambda f: sum((p(f) for p in parts[1:]), parts[0](f))
        if op == "similar":
            pa, pb = self.points(v.args[0]), self.points(v.args[1])
            k, blur = w("similar"), self.cfg.blur
            return lambda f: k * geom.sinkhorn_divergence(pa(f), pb(f), None, None, p=1, blur=blur)
        if op == "touch":
            if v.args[0].type == "Obj":
                self.touch_masks.append(self.obj_mask(v.args[0]))
            p, spec, eps, k = self.points(v.args[0]), self.spec, self.cfg.touch_eps, w("touch")
            return lambda f: k * jnp.sum(
                jax.nn.relu(jnp.min(sim.tool_sdf(spec, f.q, p(f)), axis=1) - eps))
        if op == "away":
            spec, eps, dist, k = self.spec, self.cfg.touch_eps, self.cfg.away_dist, w("away")

            def away(f):
                gap = jnp.min(jax.nn.relu(jnp.min(sim.tool_sdf(spec, f.q, f.x), axis=1) - eps))
                return k * jax.nn.relu(dist - gap)

            return away
        if op in ("fix_place", "fix_shape"):
            idx = np.nonzero(self.obj_mask(v.args[0]))[0].astype(np.int32)
            k, centre = w(op), op == "fix_shape"

            def fix(f):
                a, b = f.x[idx], f.x0[idx]
                if centre:
                    a = a - jnp.mean(a, axis=0, keepdims=True)
                    b = b - jnp.mean(b, axis=0, keepdims=True)
                return k * jnp.mean(jnp.sum((a - b) ** 2, axis=-1))

            return fix
        if op == "no_break":
            mask = self.obj_mask(v.args[0])
            pairs, valid = geom.neighbour_pairs(self.x_start, mask, k=self.cfg.no_break_k,
                                                r=self.cfg.no_break_r)
            pairs, valid = np.asarray(pairs, np.int32), np.asarray(valid, bool)
            self.pairs.append((pairs, valid))
            k = w("no_break")

            def no_break(f):
                rest = geom.pair_lengths(f.x0, pairs)
                return k * geom.no_break_loss(f.x, pairs, valid, rest_len=rest)

            return no_break
        if op in ("vertical", "horizontal"):
            spec, k, vert = self.spec, w(op), op == "vertical"

            def orient(f):
                ryy2 = sim.tool_body_poses(spec, f.q)[1][:, 1, 1] ** 2
                return k * jnp.mean(1.0 - ryy2 if vert else ryy2)

            return orient
        raise self.error("type", f"{v.type} {op} cannot be evaluated here", v)

    def _angles(self, q):
        if self.spec.layout == "pair":
            return 0.5 * (q[3:6] + q[9:12])
        return q[3:6]

    # ----- temporal terms and the objective ------------------------------------------
    def objective(self):
        names, fns, tears = [], [], []
        counts: dict[str, int] = {}
        for t in self.stage.optimize.args:
            cond = t.args[0]
            names.append(_term_name(t, counts))
            fns.append((t.op, t.params, self.value(cond)))
            if cond.op == "no_break":
                # the pairs its value() just made; checked at the term's last frame
                tears.append((t.op, t.params, *self.pairs[-1]))
        n, scale, reduce = self.n, self.cfg.temporal_weight, self.cfg.keep_reduce
        batch = self.cfg.frame_batch
        names = tuple(names)
        tool, pose_dim = self.spec.name, self.spec.pose_dim

        def objective(traj):
            x, tq = traj.x, traj.tool_q
            if x.ndim != 3 or x.shape[1:] != (n, 3):
                raise ValueError(f"objective: traj.x has shape {x.shape}; expected (T+1, {n}, 3)"
                                 " for this stage's scene")
            if tq.ndim != 2 or tq.shape != (x.shape[0], pose_dim):
                # another tool's poses would be read as this one's (a gripper's width as
                # a knife's yaw) or indexed past their end, which JAX clamps in silence
                raise ValueError(f"objective: traj.tool_q has shape {tq.shape}; expected "
                                 f"({x.shape[0]}, {pose_dim}): {pose_dim} pose coordinates "
                                 f"of the stage's tool {tool!r}")
            frames = x.shape[0]
            x0, q0 = x[0], tq[0]
            terms = {}
            for name, (kind, params, fn) in zip(names, fns):
                if kind == "require":
                    t = require_frame(frames, params[0])
                    val = fn(Frame(x[t], tq[t], x0, q0))
                else:
                    a, b = keep_frames(frames, params[0], params[1])
                    vals = jax.lax.map(lambda xq, fn=fn: fn(Frame(xq[0], xq[1], x0, q0)),
                                       (x[a:b], tq[a:b]), batch_size=min(batch, b - a))
                    val = jnp.mean(vals) if reduce == "mean" else jnp.sum(vals)
                terms[name] = scale * val
            loss = sum(terms.values(), jnp.zeros((), x.dtype))
            return loss, terms

        def feasible(traj):
            # Every no_break(o) of optimize(...) holds as a hard test: o is not torn
            # (`geom.is_broken`, the metric's test) at the last frame its term sees. A tear
            # of plastic dough does not close again, so that frame shows any tear before it.
            x, frames, ok = traj.x, traj.x.shape[0], jnp.ones((), bool)
            for kind, params, pairs, valid in tears:
                t = (require_frame(frames, params[0]) if kind == "require"
                     else keep_frames(frames, params[0], params[1])[1] - 1)
                ok &= ~geom.is_broken(x[t], pairs, valid)
            return ok

        return objective, names, (feasible if tears else None)

    def sample_spec(self) -> SampleSpec:
        constraints: list[PoseConstraint] = []
        score_names, score_fns = [], []
        for c in self.stage.sample.args:
            if c.op in ("grasp", "above"):
                constraints.append(PoseConstraint(c.op, mask=self.obj_mask(c.args[0])))
                continue
            constraints.extend(self._pose_constraints(c))
            score_names.append(c.op if c.op != "hinge" else c.params[0])
            score_fns.append(self.value(c))
        default = jnp.asarray(self.spec.default_pose, jnp.float32)

        tool, pose_dim = self.spec.name, self.spec.pose_dim

        def score_fn(x0, q):
            if q.shape != (pose_dim,):
                raise ValueError(f"sample score: the pose has shape {q.shape}; expected "
                                 f"({pose_dim},) for the stage's tool {tool!r}")
            f = Frame(x0, q, x0, default.astype(q.dtype))
            return sum((s(f) for s in score_fns), jnp.zeros((), q.dtype))

        return SampleSpec(self.stage.tool, tuple(constraints), score_fn, tuple(score_names))

    def _pose_constraints(self, c: Value) -> list[PoseConstraint]:
        """The sampler records a Cond written inside sample(...) implies (maybe none)."""
        if c.op == "touch":
            return [PoseConstraint("touch", mask=self.obj_mask(c.args[0]))]
        if c.op in ("vertical", "horizontal"):
            return [PoseConstraint(c.op)]
        if c.op == "l2":
            a, b = c.args
            if b.op == "tool_pos":
                a, b = b, a
            if a.op == "tool_pos" and b.op == "com":
                base = b.args[0].args[0] if b.args[0].type == "Points" else b.args[0]
                if base.type == "Obj":
                    mask = self.obj_mask(base)
                    return [PoseConstraint("set_center", mask=mask, axis=0),
                            PoseConstraint("set_center", mask=mask, axis=2)]
        if c.op == "hinge" and c.params[0] in ("lt", "le"):
            a, b = c.args
            if a.op == "angle" and b.op == "const":
                kind = ("fix_roll", "fix_pitch", "fix_yaw")[a.params[0]]
                return [PoseConstraint(kind, value=0.0, axis=int(a.params[0]))]
        if c.op == "hinge" and c.params[0] in ("gt", "ge"):
            a, b = c.args
            if a.op == "angle" and b.op == "const":
                # "turn the tool by at least c": the sampler draws that angle from
                # [c, max(c, pi / 2)] off the default pose, where the score is 0.
                return [PoseConstraint("turn", value=float(b.params[0]), axis=int(a.params[0]))]
        return []

    def build(self, index: int) -> CompiledStage:
        objective, names, feasible = self.objective()
        touch = self.touch_masks[:]  # those of optimize(...), before sample's own
        sample = self.sample_spec()
        return CompiledStage(
            tool=self.stage.tool,
            sample=sample,
            objective=objective,
            term_names=names,
            feasible=feasible,
            no_break_pairs=tuple(self.pairs),
            n_particles=self.n,
            index=index,
            line=self.stage.line,
            touch_mask=np.any(np.stack(touch), axis=0) if touch else None,
        )


# A fraction times a frame count that is an integer on paper (0.58 x 50 = 29) can come out
# of floating point a hair below it (28.999999999999996); the original's int() then took
# the frame before. The floor is taken this far above the product instead, so a fraction
# means the frame it names on paper (no program of the task set lands on such a product,
# so none of its stored results changes).
_FRAME_EPS = 1e-9


def _frame_floor(v: float) -> int:
    return math.floor(v + _FRAME_EPS)


def keep_frames(frames: int, start: float, end: float) -> tuple[int, int]:
    """The frame range [a, b) a keep(c, start, end) sees in a trajectory of `frames` frames
    (the original's rule: frames floor(start x frames) to floor(end x frames) - 1)."""
    a = min(_frame_floor(start * frames), frames - 1)
    b = min(max(_frame_floor(end * frames), a + 1), frames)
    return a, b


def require_frame(frames: int, end: float) -> int:
    """The frame a require(c, end) sees in a trajectory of `frames` frames: floor((frames
    - 1) x end), the frame at fraction `end` of the horizon."""
    return _frame_floor((frames - 1) * end)


def _config(weights, temporal_weight, keep_reduce, config) -> CompileConfig:
    if config is None:
        config = CompileConfig()
    changes = {}
    if weights is not None:
        unknown = sorted(set(weights) - set(WEIGHTED_FUNCTIONS))
        if unknown:
            raise ValueError(f"weights for {unknown} are unknown; weighted functions: "
                             f"{list(WEIGHTED_FUNCTIONS)}")
        bad = {k: v for k, v in weights.items() if not (math.isfinite(v) and v >= 0)}
        if bad:
            raise ValueError(f"weights must be finite and >= 0; found {bad}")
        changes["weights"] = tuple(sorted({**dict(config.weights), **weights}.items()))
    if temporal_weight is not None:
        changes["temporal_weight"] = float(temporal_weight)
    if keep_reduce is not None:
        changes["keep_reduce"] = keep_reduce
    config = config.replace(**changes) if changes else config
    if int(config.frame_batch) < 1:
        raise ValueError(f"frame_batch={config.frame_batch!r}; expected an integer >= 1")
    if not (math.isfinite(config.hinge_width) and config.hinge_width >= 0):
        raise ValueError(f"hinge_width={config.hinge_width!r}; expected a length >= 0 "
                         f"(0: the original's relu)")
    if config.keep_reduce not in ("mean", "sum"):
        raise ValueError(f"keep_reduce={config.keep_reduce!r}; expected 'mean' or 'sum'")
    return config


def compile_stage(checked: CheckedProgram, index: int, scene: Scene | None = None,
                  goal_scene: Scene | None = None, *, config: CompileConfig | None = None
                  ) -> CompiledStage:
    """Compile one stage of a checked program, from the scene it actually starts from.

    Later stages of a multi-stage program start where the previous one ended; call this
    with ``scene.with_positions(x_end)`` so that parts, no_break pairs and fix_* refer to
    that state. Object descriptions stay resolved as checked (object identities persist).

    Args:
        checked: from `check`.
        index: 0-based stage index.
        scene: the stage's start (default: the scene the program was checked against).
        goal_scene: the next key frame (default: the checked program's goal scene).
        config: `CompileConfig` (default weights, mean keep).

    Returns:
        The `CompiledStage`.
    """
    if not 0 <= index < len(checked.stages):
        raise IndexError(f"stage {index} does not exist; the program has "
                         f"{len(checked.stages)} stage(s)")
    scene = checked.scene if scene is None else scene
    goal_scene = checked.goal_scene if goal_scene is None else goal_scene
    if scene.names != checked.scene.names:
        raise ValueError(f"compile_stage: the scene's objects {scene.names} differ from the "
                         f"checked program's {checked.scene.names}")
    comp = _StageCompiler(checked, checked.stages[index], scene, goal_scene,
                          config or CompileConfig())
    try:
        return comp.build(index)
    except DSLError as err:
        if err.line and not err.source_line:
            raise err.with_source(checked.program.source) from None
        raise


@dataclasses.dataclass(frozen=True)
class ToolDeadline:
    """A `require` of a stage that puts one coordinate of the tool's centre against a
    bound that does not involve the tool, by a time: `require(y("knife") <
    y(max(pcd(dough))), end=0.3)`. What a validator needs to ask whether the tool can get
    there in time from where the sampler puts it.

    Attributes:
        term: the objective's term name (`CompiledStage.term_names`).
        end: the require's time, a fraction of the horizon.
        axis: the coordinate (0 = x, 1 = y, 2 = z).
        op: "lt" (the tool below the bound) or "gt" (above it); "le" / "ge" read as these.
        bound: Frame -> (): the bound, on the frame it is evaluated on.
        line: the require's source line.
    """

    term: str
    end: float
    axis: int
    op: str
    bound: Callable
    line: int


def _tool_coordinate(v: Value) -> int | None:
    """The axis of `v` where it is one coordinate of the tool's centre, else None."""
    if v.op == "component" and v.args and v.args[0].op == "tool_pos":
        return int(v.params[0])
    return None


def _uses_tool(v: Value) -> bool:
    return v.op in ("tool_pos", "angle", "touch", "away") or any(
        _uses_tool(a) for a in v.args if isinstance(a, Value))


def tool_deadlines(checked: CheckedProgram, index: int, scene: Scene | None = None,
                   goal_scene: Scene | None = None) -> list[ToolDeadline]:
    """The `require(...)`s of stage `index` that bound one coordinate of the tool's centre
    by a time (`ToolDeadline`), with their bounds as functions of a frame, built as the
    stage's objective builds them."""
    scene = checked.scene if scene is None else scene
    goal_scene = checked.goal_scene if goal_scene is None else goal_scene
    comp = _StageCompiler(checked, checked.stages[index], scene, goal_scene, CompileConfig())
    out, counts = [], {}
    for t in checked.stages[index].optimize.args:
        cond, name = t.args[0], _term_name(t, counts)
        if t.op != "require" or cond.op != "hinge":
            continue
        a, b = cond.args
        fn = cond.params[0]
        axis, other, flip = _tool_coordinate(a), b, False
        if axis is None:
            axis, other, flip = _tool_coordinate(b), a, True
        if axis is None or _uses_tool(other):
            continue
        op = "lt" if (fn in ("lt", "le")) != flip else "gt"
        out.append(ToolDeadline(name, float(t.params[0]), axis, op, comp.value(other), t.line))
    return out


def compile_program(
    text: str,
    scene: Scene,
    goal_scene: Scene | None = None,
    *,
    n_stage: int | None = None,
    weights: Mapping[str, float] | None = None,
    temporal_weight: float | None = None,
    keep_reduce: str | None = None,
    config: CompileConfig | None = None,
) -> CompiledProgram:
    """Parse, check and compile a program against its key frames.

    Args:
        text: the program source.
        scene: the key frame the program starts from.
        goal_scene: the next key frame (the goals); needed when the program uses goal().
        n_stage: when given, the program must have exactly this many stages (a
            ``structure`` DSLError otherwise).
        weights: per-function weight overrides, e.g. ``{"similar": 5.0}``.
        temporal_weight: factor of every keep/require (default 20).
        keep_reduce: "mean" (default) or "sum" over a keep's frames.
        config: a full `CompileConfig` (the keyword overrides apply on top of it).

    Returns:
        The `CompiledProgram`; every stage compiled from `scene` (see `compile_stage` to
        recompile a later stage from its real start).

    Raises:
        DSLError: any problem of the program (syntax, names, types, structure, range).
        ValueError: bad options.
    """
    cfg = _config(weights, temporal_weight, keep_reduce, config)
    checked = check(parse(text), scene, goal_scene)
    if n_stage is not None and len(checked.stages) != n_stage:
        where = checked.stages[min(n_stage, len(checked.stages) - 1)]
        raise DSLError("structure", f"found {len(checked.stages)} stage(s); expected "
                       f"{n_stage}", where.line, where.column, text)
    stages = tuple(compile_stage(checked, i, scene, goal_scene, config=cfg)
                   for i in range(len(checked.stages)))
    return CompiledProgram(stages=stages, checked=checked)
