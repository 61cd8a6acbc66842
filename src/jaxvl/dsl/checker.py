"""Names, types and structure: `Program` -> `CheckedProgram` (typed, resolved IR).

The checker walks the statements in order with an environment of assigned names. Each
expression becomes a `Value`: a typed, position-carrying IR node whose object
descriptions are already resolved to object indices of the scene. The compiler turns
`Value`s into JAX functions; nothing here touches JAX.

Types (see the package docstring for the full table): ``Obj``, ``Goal``, ``Points``,
``Vec``, ``Scalar``, ``Cond``, ``Temporal``, ``PoseCond``, ``Sample``, ``Optimize``,
``Stage``, plus the literal types ``Str`` and ``Number`` (a Number is a Scalar).

Coercions (applied where an argument's expected type asks for them):

- ``Str`` -> ``Obj``: the string is an object description (``touch('all')``);
- ``Str`` -> ``Goal`` is *not* automatic: write ``goal('x')``;
- ``Str`` naming a tool -> ``Vec``: the tool's position (``y("board")``), and
  ``com("knife")`` is the knife's position too;
- ``Number`` -> ``Scalar``; ``Obj``/``Goal`` -> ``Points`` where points are expected
  (``max(obj)`` = ``max(pcd(obj))``);
- inside ``sample(...)``, a bare ``Obj`` means ``grasp(obj)`` (the paper's
  ``sample("gripper", rightpart(left))``);
- ``a < b``, ``a <= b`` are ``lt(a, b)``, ``le(a, b)``; ``a > b``, ``a >= b`` are
  ``gt(a, b)``, ``ge(a, b)``; ``+``/``-`` add Scalars and Vecs (a Scalar broadcasts onto
  a Vec), ``Cond + Cond`` is ``and``; unary minus negates a Scalar or a Vec.
"""

from __future__ import annotations

import dataclasses
import difflib

from jaxvl import sim
from jaxvl.dsl import nodes
from jaxvl.dsl.errors import DSLError
from jaxvl.dsl.resolve import object_list, resolve
from jaxvl.scene import Scene

MAX_STAGES = 3

PART_SELECTORS = (
    "leftpart", "rightpart", "frontpart", "backpart", "toppart", "bottompart", "uppart",
    "leftend", "rightend", "frontend", "backend", "topend", "bottomend",
)
# Names the geometry kernels know (uppart is the paper's spelling of toppart).
PART_CANONICAL = {name: name for name in PART_SELECTORS} | {"uppart": "toppart"}

# name -> (signature for messages, one-line meaning). The single function table: the
# checker dispatches on it, suggestions come from it, the docs print it.
FUNCTIONS: dict[str, tuple[str, str]] = {
    "get": ("get(desc: Str | Obj) -> Obj", "objects matching a description, or 'all'"),
    "goal": ("goal(desc: Str | Obj) -> Goal", "the same object(s) in the next key frame"),
    "others": ("others(desc: Str | Obj) -> Obj", "every object except those described"),
    "others_goals": ("others_goals(desc: Str | Obj) -> Goal",
                     "goals of every object except those described"),
    **{p: (f"{p}(o: Obj | Goal) -> Obj | Goal", "a part of the object") for p in PART_SELECTORS},
    "pcd": ("pcd(o: Obj | Goal) -> Points", "the positions of an object"),
    "com": ("com(o: Obj | Goal | Points | Tool) -> Vec", "centre of mass (tool: its position)"),
    "min": ("min(p: Points) -> Vec", "per-axis minimum"),
    "max": ("max(p: Points) -> Vec", "per-axis maximum"),
    "x": ("x(v: Vec) -> Scalar", "x component (left to right)"),
    "y": ("y(v: Vec) -> Scalar", "y component (up)"),
    "z": ("z(v: Vec) -> Scalar", "z component (front to back)"),
    "l2": ("l2(a: Vec, b: Vec) -> Cond", "Euclidean distance"),
    "lt": ("lt(a: Scalar | Vec, b: Scalar | Vec) -> Cond",
           "relu(a - b); for Vecs summed over x, y, z (a Scalar is broadcast), as the paper's table allows"),
    "le": ("le(a: Scalar | Vec, b: Scalar | Vec) -> Cond", "relu(a - b), as lt"),
    "gt": ("gt(a: Scalar | Vec, b: Scalar | Vec) -> Cond", "relu(b - a), as lt"),
    "ge": ("ge(a: Scalar | Vec, b: Scalar | Vec) -> Cond", "relu(b - a), as lt"),
    "similar": ("similar(a: Obj | Goal, b: Obj | Goal) -> Cond", "Sinkhorn EMD shape distance"),
    "touch": ("touch(o: Obj) -> Cond", "tool-to-object distance"),
    "away": ("away() -> Cond", ("0.1 relu(0.1 - gap): the tool at least 0.1 beyond eps (0.01) from "
             "every object (the original's -min(gap, 0.1))")),
    "fix_place": ("fix_place(o: Obj) -> Cond", "mean squared displacement from the start"),
    "fix_shape": ("fix_shape(o: Obj) -> Cond", "fix_place after removing the c.o.m. motion"),
    "no_break": ("no_break(o: Obj) -> Cond", "neighbour pairs of the first frame stay close"),
    "roll": ("roll() -> Scalar", "|tool rotation about x| since the stage start"),
    "pitch": ("pitch() -> Scalar", "|tool rotation about y| since the stage start"),
    "yaw": ("yaw() -> Scalar", "|tool rotation about z| since the stage start"),
    "vertical": ("vertical() -> Cond", "the tool's main (body y) axis is vertical"),
    "horizontal": ("horizontal() -> Cond", "the tool's main (body y) axis is horizontal"),
    "and": ("and(c: Cond, ...) -> Cond", "all of them (sum)"),
    "keep": ("keep(c: Cond, start: Number = 0, end: Number = 1) -> Temporal",
             ("c over frames floor(start T) .. floor(end T) - 1 of T = horizon + 1 (the original's "
             "rule: end=0.5 stops before the middle frame)")),
    "require": ("require(c: Cond, end: Number = 1) -> Temporal", "c at fraction end"),
    "grasp": ("grasp(o: Obj) -> PoseCond", "gripper centred on the object, open around it"),
    "above": ("above(o: Obj) -> PoseCond", "tool centre over the object's top"),
    "sample": ("sample(tool: Str, c: PoseCond | Cond | Obj, ...) -> Sample",
               "the tool and its initial pose"),
    "optimize": ("optimize(t: Temporal, ...) -> Optimize", "the stage's objective"),
    "stage": ("stage(s: Sample, o: Optimize) -> Stage", "one sample + optimise episode"),
}

_CONTROL_TYPES = ("Temporal", "PoseCond", "Sample", "Optimize", "Stage")


@dataclasses.dataclass(frozen=True)
class Value:
    """A typed IR node.

    Attributes:
        type: the DSL type name.
        op: what computes it (see `jaxvl.dsl.compiler` for each op's meaning).
        args: child `Value`s.
        params: static parameters (object indices, axis, constants, names).
        line, column: source position of the expression it came from.
    """

    type: str
    op: str
    args: tuple[Value, ...] = ()
    params: tuple = ()
    line: int = 0
    column: int = 0

    def walk(self):
        """This node and every node below it, depth first."""
        yield self
        for a in self.args:
            yield from a.walk()


@dataclasses.dataclass(frozen=True)
class CheckedStage:
    """One stage: its tool, the Sample value and the Optimize value."""

    tool: str
    sample: Value
    optimize: Value
    line: int
    column: int


@dataclasses.dataclass(frozen=True)
class CheckedProgram:
    """A type-checked program: stages in order, resolved against `scene`."""

    program: nodes.Program
    stages: tuple[CheckedStage, ...]
    scene: Scene = dataclasses.field(compare=False, repr=False)
    goal_scene: Scene | None = dataclasses.field(compare=False, repr=False)


def tool_names() -> dict[str, str]:
    """Spellings accepted for each tool: lower-case key with spaces/dashes/underscores."""
    out = {}
    for name in sim.TOOLS:
        out[name] = name
        out[name.replace("_", " ")] = name
        out[name.replace("_", "")] = name
    return out


def canonical_tool(text: str) -> str | None:
    """The `jaxvl.sim.TOOLS` key a string names ("rolling pin" -> "rolling_pin"), or None."""
    key = " ".join(text.strip().lower().replace("-", " ").replace("_", " ").split())
    names = tool_names()
    return names.get(key) or names.get(key.replace(" ", "_"))


def _param_types(signature: str) -> str:
    """'similar(a: Obj | Goal, b: Obj | Goal) -> Cond' -> 'similar(Obj | Goal, Obj | Goal)'."""
    head = signature.split(" -> ")[0]
    name, _, params = head.partition("(")
    types = [p.split(":", 1)[-1].split("=")[0].strip() for p in params.rstrip(")").split(", ")]
    return f"{name}({', '.join(t for t in types if t)})"


class _Checker:
    def __init__(self, program: nodes.Program, scene: Scene, goal_scene: Scene | None):
        self.program = program
        self.scene = scene
        self.goal_scene = goal_scene
        self.env: dict[str, Value] = {}

    def error(self, kind: str, message: str, where) -> DSLError:
        return DSLError(kind, message, where.line, where.column, self.program.source)

    # ----- statements --------------------------------------------------------------
    def run(self) -> CheckedProgram:
        stages: list[CheckedStage] = []
        for st in self.program.statements:
            if isinstance(st, nodes.Assign):
                value = self.expr(st.value)
                if value.type == "Stage":
                    raise self.error("structure", "a stage(...) must be a statement of its "
                                     "own, not assigned to a name", st.value)
                self.env[st.name] = value
                continue
            value = self.expr(st.expr)
            if value.type != "Stage":
                raise self.error(
                    "structure",
                    f"found a top-level {self.describe(value)}; expected stage(sample(...), "
                    "optimize(...)) (other statements must be assignments)",
                    st.expr,
                )
            if len(stages) == MAX_STAGES:
                raise self.error("structure", f"found a stage number {MAX_STAGES + 1}; a "
                                 f"program has at most {MAX_STAGES} stages", st.expr)
            sample, optimize = value.args
            stages.append(CheckedStage(sample.params[0], sample, optimize,
                                       value.line, value.column))
        if not stages:
            lines = self.program.source.splitlines()
            raise DSLError("structure", "found no stage; expected at least one "
                           "stage(sample(...), optimize(...))", max(len(lines), 1), 1,
                           self.program.source)
        return CheckedProgram(self.program, tuple(stages), self.scene, self.goal_scene)

    # ----- expressions -------------------------------------------------------------
    def expr(self, e) -> Value:
        if isinstance(e, nodes.Number):
            return Value("Number", "const", params=(e.value,), line=e.line, column=e.column)
        if isinstance(e, nodes.String):
            return Value("Str", "str", params=(e.value,), line=e.line, column=e.column)
        if isinstance(e, nodes.Name):
            if e.id in self.env:
                v = self.env[e.id]
                return dataclasses.replace(v, line=e.line, column=e.column)
            hint = ""
            if e.id in FUNCTIONS:
                hint = f"; {e.id} is a function: call it, {e.id}(...)"
            else:
                close = difflib.get_close_matches(e.id, list(self.env), n=1)
                if close:
                    hint = f"; did you mean {close[0]!r}?"
                else:
                    hint = f" (to name an object write get('{e.id}'))"
            defined = sorted(self.env) or "none yet"
            raise self.error("unknown_object", f"the name {e.id!r} is not defined{hint}; "
                             f"defined names: {defined}; {object_list(self.scene)}", e)
        if isinstance(e, nodes.Neg):
            v = self.expr(e.operand)
            if v.type == "Number":
                return Value("Number", "const", params=(-v.params[0],), line=e.line,
                             column=e.column)
            v = self.operand(v, "-", e.operand, (v,))
            return Value(v.type, "neg", (v,), line=e.line, column=e.column)
        if isinstance(e, nodes.BinOp):
            return self.binop(e)
        if isinstance(e, nodes.Call):
            return self.call(e)
        raise self.error("syntax", f"found an unexpected expression {type(e).__name__}", e)

    def binop(self, e: nodes.BinOp) -> Value:
        a, b = self.expr(e.left), self.expr(e.right)
        if e.op in ("<", "<=", ">", ">="):
            fn = {"<": "lt", "<=": "le", ">": "gt", ">=": "ge"}[e.op]
            return self.compare(fn, a, b, e, (e.left, e.right))
        if a.type == "Cond" and b.type == "Cond" and e.op == "+":
            return Value("Cond", "and", (a, b), line=e.line, column=e.column)
        a, b = self.operand(a, e.op, e.left, (a, b)), self.operand(b, e.op, e.right, (a, b))
        out = "Vec" if "Vec" in (a.type, b.type) else "Scalar"
        return Value(out, "arith", (a, b), params=(e.op,), line=e.line, column=e.column)

    def compare(self, fn: str, a: Value, b: Value, where, arg_nodes) -> Value:
        raw = (a, b)
        try:
            a = self.operand(a, fn, arg_nodes[0], raw)
            b = self.operand(b, fn, arg_nodes[1], raw)
        except DSLError as err:
            if err.kind != "type":
                raise
            raise self.type_error(fn, raw, err) from None
        return Value("Cond", "hinge", (a, b), params=(fn,), line=where.line,
                     column=where.column)

    # ----- coercion and messages ---------------------------------------------------
    def describe(self, v: Value) -> str:
        """The type a value shows in messages (a string naming an object shows Obj)."""
        if v.type == "Str":
            text = v.params[0]
            try:
                resolve(text, self.scene)
                return "Obj"
            except DSLError:
                return "Tool" if canonical_tool(text) is not None else "Str"
        return v.type

    def signature(self, fn: str, values) -> str:
        return f"{fn}({', '.join(self.describe(v) for v in values)})"

    def type_error(self, fn: str, values, where, expected: str | None = None) -> DSLError:
        sig = expected or _param_types(FUNCTIONS.get(fn, (fn + "()",))[0])
        return self.error("type", f"{fn} expects {sig}; found {self.signature(fn, values)}",
                          where)

    def coerce(self, v: Value, want: tuple[str, ...], fn: str, where, all_args) -> Value:
        """`v` as one of the types `want`, applying the coercions; or an error."""
        if v.type in want:
            return v
        if v.type == "Number" and "Scalar" in want:
            return Value("Scalar", "const", params=v.params, line=v.line, column=v.column)
        if v.type == "Str":
            text = v.params[0]
            # An object named exactly so is that object where one may stand ("board" is
            # the object called board, not the board tool, in com("board")).
            named = ("Obj" in want or "Points" in want) and any(
                o.name == text for o in self.scene.objects)
            if "Vec" in want and canonical_tool(text) is not None and not named:
                return Value("Vec", "tool_pos", params=(canonical_tool(text),), line=v.line,
                             column=v.column)
            if "Obj" in want or "Points" in want:
                try:
                    idx = resolve(text, self.scene, v.line, v.column)
                except DSLError:
                    if canonical_tool(text) is not None:  # a tool is not an object
                        raise self.type_error(fn, all_args, where) from None
                    raise
                v = Value("Obj", "objects", params=(idx,), line=v.line, column=v.column)
                if "Obj" in want:
                    return v
        if v.type in ("Obj", "Goal") and "Points" in want:
            return Value("Points", "pcd", (v,), line=v.line, column=v.column)
        if v.type in _CONTROL_TYPES:
            raise self.misplaced(v, fn, where)
        raise self.type_error(fn, all_args, where)

    def operand(self, v: Value, op: str, where, operands) -> Value:
        """An operand of + - < > <= >= (or unary -): a Scalar or a Vec."""
        if v.type == "Number":
            return Value("Scalar", "const", params=v.params, line=v.line, column=v.column)
        if v.type in ("Scalar", "Vec"):
            return v
        if v.type == "Str" and canonical_tool(v.params[0]) is not None:
            return self.coerce(v, ("Vec",), op, where, operands)
        if v.type in _CONTROL_TYPES:
            raise self.misplaced(v, op, where)
        shown = f" {op} ".join(self.describe(a) for a in operands)
        if len(operands) == 1:
            shown = f"{op}{shown}"
        raise self.error("type", f"{op} expects Scalar or Vec operands; found {shown}", where)

    def misplaced(self, v: Value, fn: str, where) -> DSLError:
        what = {
            "Temporal": "a Temporal (keep/require) can only appear directly inside "
                        "optimize(...)",
            "PoseCond": "a PoseCond (grasp/above) can only appear directly inside "
                        "sample(...)",
            "Sample": "sample(...) can only be the first argument of stage(...)",
            "Optimize": "optimize(...) can only be the second argument of stage(...)",
            "Stage": "stage(...) can only be a top-level statement",
        }[v.type]
        return self.error("structure", f"found {v.type} as an argument of {fn}; {what}", where)

    # ----- calls -------------------------------------------------------------------
    def bind(self, e: nodes.Call, names: tuple[str, ...], n_required: int,
             defaults: dict | None = None) -> list:
        """Positional + keyword arguments -> the AST nodes in parameter order."""
        fn = e.func
        if len(e.args) > len(names):
            raise self.error("type", f"{fn} takes at most {len(names)} argument(s); found "
                             f"{len(e.args)}: {FUNCTIONS[fn][0]}", e.args[len(names)])
        bound: dict[str, object] = dict(zip(names, e.args))
        for kw in e.keywords:
            if kw.name not in names:
                raise self.error("type", f"{fn} has no argument {kw.name!r}; expected "
                                 f"{FUNCTIONS[fn][0]}", kw)
            if kw.name in bound:
                raise self.error("type", f"{fn} got the argument {kw.name!r} twice", kw)
            bound[kw.name] = kw.value
        missing = [n for n in names[:n_required] if n not in bound]
        if missing:
            raise self.error("type", f"{fn} is missing the argument {missing[0]!r}: "
                             f"{FUNCTIONS[fn][0]}", e)
        return [bound.get(n, (defaults or {}).get(n)) for n in names]

    def call(self, e: nodes.Call) -> Value:
        fn = e.func
        if fn not in FUNCTIONS:
            close = difflib.get_close_matches(fn, list(FUNCTIONS), n=1, cutoff=0.6)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            raise self.error("unknown_function", f"{fn!r} is not a function of the DSL{hint}"
                             f" (functions: {', '.join(sorted(FUNCTIONS))})", e)
        if fn in ("and", "sample", "optimize"):
            if e.keywords:
                raise self.error("type", f"{fn} takes no keyword arguments; found "
                                 f"{e.keywords[0].name}=", e.keywords[0])
            return getattr(self, f"fn_{fn}")(e)
        if fn == "stage":
            return self.fn_stage(e)
        if fn in ("keep", "require"):
            return getattr(self, f"fn_{fn}")(e)
        if fn in PART_SELECTORS:
            (a,) = self.bind(e, ("o",), 1)
            v = self.coerce(self.expr(a), ("Obj", "Goal"), fn, a, (self.expr(a),))
            return Value(v.type, "part", (v,), params=(PART_CANONICAL[fn],), line=e.line,
                         column=e.column)
        return getattr(self, f"fn_{fn}")(e)

    def simple(self, e: nodes.Call, want: tuple[tuple[str, ...], ...]) -> list[Value]:
        if e.keywords:
            raise self.error("type", f"{e.func} takes no keyword arguments; found "
                             f"{e.keywords[0].name}=: {FUNCTIONS[e.func][0]}", e.keywords[0])
        if len(e.args) != len(want):
            where = e.args[len(want)] if len(e.args) > len(want) else e
            raise self.error("type", f"{e.func} takes {len(want)} argument(s); found "
                             f"{len(e.args)}: {FUNCTIONS[e.func][0]}", where)
        raw = [self.expr(a) for a in e.args]
        return [self.coerce(v, w, e.func, a, raw) for v, w, a in zip(raw, want, e.args)]

    def _objects(self, e: nodes.Call, goal: bool, invert: bool) -> Value:
        (v,) = self.simple(e, (("Str", "Obj"),))
        if v.type == "Str":
            idx = resolve(v.params[0], self.scene, v.line, v.column)
        elif v.op == "objects":
            idx = v.params[0]
        else:
            if invert:
                raise self.error("type", f"{e.func} expects a whole object (a description or "
                                 f"get(...)); found a part of one", e.args[0])
            if goal:
                base = v
                while base.op == "part":
                    base = base.args[0]
                if base.type == "Goal":
                    raise self.type_error(e.func, (v,), e.args[0])
                self.check_goal(base.params[0], e)
                return Value("Goal", "goal_of", (v,), line=e.line, column=e.column)
            return v
        if invert:
            idx = tuple(i for i in range(len(self.scene.objects)) if i not in idx)
            if not idx:
                raise self.error("unknown_object", f"{e.func} leaves no object: the "
                                 f"description covers every object; "
                                 f"{object_list(self.scene)}", e.args[0])
        if goal:
            self.check_goal(idx, e)
            return Value("Goal", "goal_objects", params=(idx,), line=e.line, column=e.column)
        return Value("Obj", "objects", params=(idx,), line=e.line, column=e.column)

    def check_goal(self, idx, where):
        if self.goal_scene is None:
            return
        goal_names = set(self.goal_scene.names)
        for i in idx:
            name = self.scene.objects[i].name
            if name not in goal_names:
                raise self.error("unknown_object", f"the object {name!r} is not in the goal "
                                 f"key frame (its objects: {sorted(goal_names)})", where)

    def fn_get(self, e):
        return self._objects(e, goal=False, invert=False)

    def fn_goal(self, e):
        return self._objects(e, goal=True, invert=False)

    def fn_others(self, e):
        return self._objects(e, goal=False, invert=True)

    def fn_others_goals(self, e):
        return self._objects(e, goal=True, invert=True)

    def fn_pcd(self, e):
        (v,) = self.simple(e, (("Obj", "Goal"),))
        return Value("Points", "pcd", (v,), line=e.line, column=e.column)

    def fn_com(self, e):
        (v,) = self.simple(e, (("Obj", "Goal", "Points", "Vec"),))
        if v.op == "tool_pos":
            return v
        if v.type == "Vec":
            raise self.type_error("com", (v,), e.args[0])
        return Value("Vec", "com", (v,), line=e.line, column=e.column)

    def _minmax(self, e):
        (v,) = self.simple(e, (("Points",),))
        return Value("Vec", e.func, (v,), line=e.line, column=e.column)

    fn_min = _minmax
    fn_max = _minmax

    def _component(self, e):
        (v,) = self.simple(e, (("Vec",),))
        return Value("Scalar", "component", (v,), params=("xyz".index(e.func),), line=e.line,
                     column=e.column)

    fn_x = _component
    fn_y = _component
    fn_z = _component

    def fn_l2(self, e):
        a, b = self.simple(e, (("Vec",), ("Vec",)))
        return Value("Cond", "l2", (a, b), line=e.line, column=e.column)

    def _hinge(self, e):
        if e.keywords or len(e.args) != 2:
            self.simple(e, (("Scalar", "Vec"), ("Scalar", "Vec")))
        a, b = (self.expr(x) for x in e.args)
        return self.compare(e.func, a, b, e, e.args)

    fn_lt = _hinge
    fn_le = _hinge
    fn_gt = _hinge
    fn_ge = _hinge

    def fn_similar(self, e):
        a, b = self.simple(e, (("Obj", "Goal"), ("Obj", "Goal")))
        return Value("Cond", "similar", (a, b), line=e.line, column=e.column)

    def _obj_cond(self, e):
        (v,) = self.simple(e, (("Obj",),))
        return Value("Cond", e.func, (v,), line=e.line, column=e.column)

    fn_touch = _obj_cond
    fn_fix_place = _obj_cond
    fn_fix_shape = _obj_cond
    fn_no_break = _obj_cond

    def fn_away(self, e):
        self.simple(e, ())
        return Value("Cond", "away", line=e.line, column=e.column)

    def _angle(self, e):
        self.simple(e, ())
        return Value("Scalar", "angle", params=(("roll", "pitch", "yaw").index(e.func),),
                     line=e.line, column=e.column)

    fn_roll = _angle
    fn_pitch = _angle
    fn_yaw = _angle

    def _orient(self, e):
        self.simple(e, ())
        return Value("Cond", e.func, line=e.line, column=e.column)

    fn_vertical = _orient
    fn_horizontal = _orient

    def fn_and(self, e):
        if not e.args:
            raise self.error("type", "and expects at least one Cond; found and()", e)
        raw = [self.expr(a) for a in e.args]
        vals = [self.coerce(v, ("Cond",), "and", a, raw) for v, a in zip(raw, e.args)]
        return Value("Cond", "and", tuple(vals), line=e.line, column=e.column)

    def fraction(self, node, fn: str, name: str, default: float) -> float:
        if node is None:
            return default
        v = self.expr(node)
        if v.type != "Number":
            if v.type in _CONTROL_TYPES:
                raise self.misplaced(v, fn, node)
            raise self.error("type", f"{fn} expects {name}: Number (a fraction of the "
                             f"horizon, 0 to 1); found {self.describe(v)}: "
                             f"{FUNCTIONS[fn][0]}", node)
        t = float(v.params[0])
        if not 0.0 <= t <= 1.0:
            raise self.error("range", f"{fn}: {name}={t:g} is outside [0, 1] (fractions of "
                             f"the stage's horizon)", node)
        return t

    def temporal_cond(self, node, fn) -> Value:
        v = self.expr(node)
        return self.coerce(v, ("Cond",), fn, node, (v,))

    def fn_keep(self, e):
        c, s, t = self.bind(e, ("cond", "start", "end"), 1)
        cond = self.temporal_cond(c, "keep")
        start = self.fraction(s, "keep", "start", 0.0)
        end = self.fraction(t, "keep", "end", 1.0)
        if start > end:
            raise self.error("range", f"keep: start={start:g} is after end={end:g}; expected "
                             "start <= end", s if s is not None else e)
        return Value("Temporal", "keep", (cond,), params=(start, end), line=e.line,
                     column=e.column)

    def fn_require(self, e):
        c, t = self.bind(e, ("cond", "end"), 1)
        cond = self.temporal_cond(c, "require")
        end = self.fraction(t, "require", "end", 1.0)
        return Value("Temporal", "require", (cond,), params=(end,), line=e.line,
                     column=e.column)

    def fn_grasp(self, e):
        (v,) = self.simple(e, (("Obj",),))
        return Value("PoseCond", "grasp", (v,), line=e.line, column=e.column)

    def fn_above(self, e):
        (v,) = self.simple(e, (("Obj",),))
        return Value("PoseCond", "above", (v,), line=e.line, column=e.column)

    def fn_sample(self, e):
        if not e.args:
            raise self.error("type", "sample expects a tool name first; found sample()", e)
        tool_v = self.expr(e.args[0])
        if tool_v.type != "Str":
            raise self.error("type", f"sample expects a tool name (Str) first; found "
                             f"{self.signature('sample', [tool_v])}", e.args[0])
        tool = canonical_tool(tool_v.params[0])
        if tool is None:
            raise self.error("unknown_tool", f"the tool {tool_v.params[0]!r} is unknown; "
                             f"tools: {', '.join(sorted(sim.TOOLS))} (also 'rolling pin', "
                             "'double pushers')", e.args[0])
        conds = []
        for a in e.args[1:]:
            v = self.expr(a)
            if v.type == "Str":
                try:
                    v = self.coerce(v, ("Obj",), "sample", a, (v,))
                except DSLError:
                    raise self.error("type", f"sample expects PoseCond, Cond or Obj after the "
                                     f"tool; found Str {v.params[0]!r}", a) from None
            if v.type == "Obj":
                v = Value("PoseCond", "grasp", (v,), line=v.line, column=v.column)
            if v.type not in ("PoseCond", "Cond"):
                if v.type in ("Temporal", "Sample", "Optimize", "Stage"):
                    what = ("a Temporal (keep/require) belongs in optimize(...), not in "
                            "sample(...)" if v.type == "Temporal" else self.misplaced(
                                v, "sample", a).message)
                    raise self.error("structure", f"found {v.type} in sample; {what}", a)
                raw = [tool_v] + [self.expr(x) for x in e.args[1:]]
                raise self.type_error("sample", raw, a, "sample(tool: Str, "
                                      "PoseCond | Cond | Obj, ...)")
            conds.append(v)
        self.check_tool_refs(conds, tool, "sample")
        return Value("Sample", "sample", tuple(conds), params=(tool,), line=e.line,
                     column=e.column)

    def fn_optimize(self, e):
        terms = []
        for a in e.args:
            v = self.expr(a)
            if v.type != "Temporal":
                if v.type == "PoseCond":
                    raise self.misplaced(v, "optimize", a)
                if v.type in ("Sample", "Optimize", "Stage"):
                    raise self.misplaced(v, "optimize", a)
                hint = (" (wrap a Cond in require(...) or keep(...))"
                        if v.type == "Cond" else "")
                raise self.error("type", f"optimize expects Temporal arguments (keep/require); "
                                 f"found {self.describe(v)}{hint}", a)
            terms.append(v)
        if not terms:
            raise self.error("structure", "found optimize() with nothing to optimise; expected "
                             "at least one keep(...) or require(...)", e)
        return Value("Optimize", "optimize", tuple(terms), line=e.line, column=e.column)

    def fn_stage(self, e):
        if e.keywords:
            raise self.error("type", f"stage takes no keyword arguments; found "
                             f"{e.keywords[0].name}=", e.keywords[0])
        vals = [self.expr(a) for a in e.args]
        types = [v.type for v in vals]
        if types != ["Sample", "Optimize"]:
            if "Sample" not in types:
                problem = "it has no sample(...)"
            elif "Optimize" not in types:
                problem = "it has no optimize(...)"
            else:
                problem = f"found stage({', '.join(self.describe(v) for v in vals)})"
            raise self.error("structure", f"a stage needs exactly stage(sample(...), "
                             f"optimize(...)); {problem}", e)
        sample, optimize = vals
        self.check_tool_refs(optimize.args, sample.params[0], "this stage")
        return Value("Stage", "stage", (sample, optimize), line=e.line, column=e.column)

    def check_tool_refs(self, values, tool: str, where: str):
        for v in values:
            for n in v.walk():
                if n.op == "tool_pos" and n.params[0] != tool:
                    raise self.error("unknown_tool", f"{n.params[0]!r} is not the tool of "
                                     f"{where}, which uses {tool!r}", n)


def _shape(v: Value) -> tuple:
    """A Value without its source positions: two equal shapes compute the same thing."""
    return (v.type, v.op, v.params, tuple(_shape(a) for a in v.args))


# Conds that are 0 when their two arguments are the same value, whatever the tool does.
_ZERO_ON_EQUAL = {"similar": "similar", "l2": "l2", "hinge": "the comparison"}


def lint(checked: CheckedProgram) -> list[str]:
    """Warnings on a program that checks but cannot mean what it says (`jaxvl check` and
    `jaxvl tasks validate` print them; nothing refuses them): a term comparing a value
    with itself, such as `similar(dough, dough)` where `goal(dough)` was meant, is 0 for
    every trajectory and so gives the optimiser nothing. Each is `line:col: message`."""
    out = []
    for st in checked.stages:
        for v in (*st.sample.walk(), *st.optimize.walk()):
            what = _ZERO_ON_EQUAL.get(v.op)
            if what and len(v.args) == 2 and _shape(v.args[0]) == _shape(v.args[1]):
                name = f"{v.params[0]}(...)" if v.op == "hinge" else f"{v.op}(...)"
                out.append(f"{v.line}:{v.column}: {name} compares a value with itself, so it "
                           f"is 0 whatever the tool does (is a goal(...) missing?)")
    return out


def check(program: nodes.Program, scene: Scene, goal_scene: Scene | None = None
          ) -> CheckedProgram:
    """Resolve names and object descriptions, check types and structure.

    Args:
        program: from `jaxvl.dsl.parse`.
        scene: the key frame the program's (first) stage starts from.
        goal_scene: the next key frame; when given, every `goal(...)` object must exist in
            it.

    Returns:
        The `CheckedProgram`.

    Raises:
        DSLError: unknown_function, unknown_object, ambiguous_object, unknown_tool, type,
            structure or range.
    """
    if not isinstance(program, nodes.Program):
        raise TypeError(f"check expects a Program from jaxvl.dsl.parse; found "
                        f"{type(program).__name__}")
    for name, value, optional in (("scene", scene, False), ("goal_scene", goal_scene, True)):
        if not isinstance(value, Scene) and not (optional and value is None):
            raise TypeError(f"check expects {name} to be a jaxvl.scene.Scene (the key frame "
                            f"the stage {'starts from' if name == 'scene' else 'ends at'})"
                            f"{' or None' if optional else ''}; found {type(value).__name__}")
    try:
        return _Checker(program, scene, goal_scene).run()
    except DSLError as err:
        if err.line and not err.source_line:
            raise err.with_source(program.source) from None
        raise
