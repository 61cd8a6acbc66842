"""jaxvl.dsl: the optimisation-program language of DiffVL, as a real language.

A program says, for one step of a task (from one key frame to the next), which tool to
use, where it starts, and what the trajectory must achieve. It is parsed by a grammar
(``grammar/diffvl.lark``), checked against the scene (names, types, structure) and
compiled to pure JAX functions; nothing is ever ``exec``-ed.

Example (the paper's appendix)::

    white_cube = get("white cube")
    black_wall = get("black wall")
    stage(
        sample("gripper", grasp(white_cube)),
        optimize(
            require(gt(y(com(white_cube)), y(max(pcd(black_wall)))), end=0.5),
            require(l2(com(white_cube), com(goal("white cube"))), end=1),
            keep(touch(white_cube))
        )
    )

Use::

    from jaxvl import dsl
    prog = dsl.compile_program(text, scene, goal_scene)   # DSLError on any problem
    st = prog.stages[0]
    st.sample          # SampleSpec(tool, constraints, score_fn): for jaxvl.solve
    loss, terms = jax.jit(st.objective)(traj)              # traj: jaxvl.sim.Trajectory

Program shape
-------------
One statement per line: ``NAME = expr`` or an expression; calls may span lines inside
their parentheses; ``#`` starts a comment; strings take '...' or "..."; numbers like
``0.5``, ``1e-3``. Expressions are calls with positional then keyword arguments (a
trailing comma is fine), names, strings, numbers, ``a + b``, ``a - b``, ``-a``,
``(a)`` and one comparison ``a < b`` / ``>`` / ``<=`` / ``>=`` (no chains). The top
level is at most three ``stage(sample(...), optimize(...))`` statements, in order, with
assignments between them; a stage is never assigned.

Types
-----
======== ==========================================================================
Obj      a set of particles of the current state (a static mask; follows them in time)
Goal     target points from the next key frame (same object identities)
Points   the positions of an Obj or Goal
Vec      a (3,) vector; Scalar a () value; Number a literal (a Scalar)
Cond     a () differentiable penalty, 0 when satisfied
Temporal a Cond with the frames it applies to (keep / require), only inside optimize
PoseCond a constraint on the tool's initial pose (grasp / above), only inside sample
Sample, Optimize, Stage: the parts of a stage
======== ==========================================================================

Coercions: a string describing objects where an Obj is expected is ``get(string)``
(``touch('all')``); a string naming a tool where a Vec is expected is the tool's position
(``y("board")``, also ``com("knife")``); Obj/Goal where Points are expected are their
positions (``max(obj)``); a bare Obj inside sample is ``grasp(obj)``; ``a < b`` is
``lt(a, b)``, ``a > b`` is ``gt(a, b)`` (``<=``/``>=``: le/ge); ``+``/``-`` work on
Scalars and Vecs (a Scalar broadcasts), ``Cond + Cond`` is ``and``.

Functions
---------
=================================  ====================================================
get(desc) -> Obj                   objects matching a description (see below); also
                                   get(obj) = obj
goal(desc) -> Goal                 the same object(s) in the next key frame; goal(obj),
                                   goal(part) too
others(desc) -> Obj                every object except those described
others_goals(desc) -> Goal         goals of every object except those described
leftpart rightpart frontpart       half of an object split at its centroid along x / z / y
backpart toppart bottompart        (uppart = toppart); chosen at the stage start
leftend rightend frontend backend  the outer 10 % of the bounding box along that axis
topend bottomend
pcd(o) -> Points                   positions
com(o) -> Vec                      centre of mass (mean position); com(tool) = its position
min(p), max(p) -> Vec              per-axis min / max
x(v), y(v), z(v) -> Scalar         components (x left to right, y up, z front to back)
l2(a, b) -> Cond                   |a - b|
lt/le(a, b), gt/ge(a, b) -> Cond   relu(a - b), relu(b - a)
similar(a, b) -> Cond              shape distance (Sinkhorn EMD), weight 10
touch(o) -> Cond                   tool-to-object distance, weight 0.5
away() -> Cond                     the tool keeps 0.1 away from every object, weight 0.1
fix_place(o), fix_shape(o) -> Cond the object does not move / deform, weight 100
no_break(o) -> Cond                neighbour pairs of the start stay close, weight 0.2
roll(), pitch(), yaw() -> Scalar   |tool rotation about x / y / z| since the stage start
vertical(), horizontal() -> Cond   the tool's main (body y) axis vertical / horizontal;
                                   in sample also a pose constraint
and(c, ...) -> Cond                the sum
keep(c, start=0, end=1)            c over the frames in [start, end] (mean x 20)
require(c, end=1)                  c at the frame at fraction end (x 20)
grasp(o), above(o) -> PoseCond     the tool starts around / above the object
sample(tool, c, ...) -> Sample     the tool ("gripper", "knife", "board", "rolling pin",
                                   "pusher", "double pushers", ...) and its start
optimize(t, ...) -> Optimize       the Temporal terms of the stage's objective
stage(s, o) -> Stage               one sample + optimise episode
=================================  ====================================================

The exact semantics (frames, weights, SDF tolerances) are in `jaxvl.dsl.compiler`; the
coercions in `jaxvl.dsl.checker`; object descriptions in `jaxvl.dsl.resolve`; errors in
`jaxvl.dsl.errors`.

Object descriptions
-------------------
``"all"``; an exact object name; or words: colours (``PALETTE``), shape words (rope,
sphere/ball, box/cube/block, mat, cylinder, ...), words of object names, plurals
(``"ropes"``, ``"all red"``) and position words (left right front back top bottom) that
pick the extreme object by centroid among the candidates (``"top left mat"``). No match,
or several for a singular description, is a DSLError listing the scene's objects.

Errors
------
Every problem is a `DSLError` with ``.kind`` (syntax, unknown_function, unknown_object,
ambiguous_object, unknown_tool, type, structure, range), ``.line``, ``.column`` and
``.message``; ``str(err)`` shows ``line:col``, the source line and a caret.
"""

from jaxvl.dsl.checker import FUNCTIONS, CheckedProgram, CheckedStage, Value, check, lint
from jaxvl.dsl.compiler import (
    DEFAULT_WEIGHTS,
    CompileConfig,
    CompiledProgram,
    CompiledStage,
    Frame,
    PoseConstraint,
    SampleSpec,
    compile_program,
    compile_stage,
    keep_frames,
    require_frame,
)
from jaxvl.dsl.errors import KINDS, DSLError
from jaxvl.dsl.nodes import Program
from jaxvl.dsl.parser import grammar_path, parse
from jaxvl.dsl.resolve import resolve

__all__ = [
    "DEFAULT_WEIGHTS",
    "FUNCTIONS",
    "KINDS",
    "CheckedProgram",
    "CheckedStage",
    "CompileConfig",
    "CompiledProgram",
    "CompiledStage",
    "DSLError",
    "Frame",
    "PoseConstraint",
    "Program",
    "SampleSpec",
    "Value",
    "check",
    "compile_program",
    "compile_stage",
    "grammar_path",
    "keep_frames",
    "lint",
    "parse",
    "require_frame",
    "resolve",
]
