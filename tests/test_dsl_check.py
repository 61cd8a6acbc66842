"""Checker: object descriptions, coercions, and every error kind with message and position."""

import numpy as np
import pytest
from test_dsl_helpers import obj, scene

from jaxvl import dsl
from jaxvl.dsl import DSLError, check, parse, resolve

SCENE = scene(
    obj("blue_rope", "blue", "rope", (0.2, 0.05, 0.5)),
    obj("mat_a", "white", "mat", (0.5, 0.03, 0.3), seed=1),
    obj("mat_b", "white", "mat", (0.8, 0.03, 0.7), seed=2),
    obj("cube", "red", "cube", (0.5, 0.2, 0.5), seed=3),
)


def _err(text, sc=SCENE, goal=None):
    with pytest.raises(DSLError) as info:
        check(parse(text), sc, goal)
    return info.value


def _ok(text, sc=SCENE):
    return check(parse(text), sc, sc)


def _stage(opt="require(away())", smp="'knife'"):
    return f"stage(sample({smp}), optimize({opt}))"


@pytest.mark.parametrize(
    "desc,expected",
    [
        ("blue_rope", (0,)),
        ("blue rope", (0,)),  # spaces and underscores are the same in names
        ("BLUE ROPE", (0,)),
        ("rope", (0,)),
        ("blue", (0,)),
        ("the red cube", (3,)),
        ("box", (3,)),  # shape synonym
        ("left white mat", (1,)),
        ("right mat", (2,)),
        ("front mat", (1,)),  # z 0.3 < 0.7
        ("back mat", (2,)),
        ("top", (3,)),  # the highest centroid among all objects
        ("bottom white mat", (1, 2)[:1] if False else None),
        ("mats", (1, 2)),
        ("white mats", (1, 2)),
        ("all white", (1, 2)),
        ("all", (0, 1, 2, 3)),
        ("leftmost", (0,)),
    ],
)
def test_resolve_descriptions(desc, expected):
    if expected is None:  # equal heights: 'bottom' cannot choose between the two mats
        with pytest.raises(DSLError) as info:
            resolve(desc, SCENE)
        assert info.value.kind == "ambiguous_object"
        return
    assert resolve(desc, SCENE) == expected


def test_an_exact_name_wins():
    """A name as written is the object so named (case and spaces too), before the
    word-by-word reading ("Dough" and "dough" read alike; `get("dough")` was "Dough")."""
    sc = scene(obj("Dough", "white", "box", (0.2, 0.05, 0.3)),
               obj("dough", "white", "box", (0.8, 0.05, 0.7), seed=1),
               obj("red_cube", "red", "cube", (0.5, 0.1, 0.5), seed=2),
               obj("red cube", "red", "cube", (0.5, 0.1, 0.2), seed=3),
               obj("all", "blue", "sphere", (0.3, 0.1, 0.8), seed=4))
    assert resolve("dough", sc) == (1,) and resolve("Dough", sc) == (0,)
    assert resolve("red cube", sc) == (3,) and resolve("red_cube", sc) == (2,)
    assert resolve("all", sc) == (4,)
    assert resolve("everything", sc) == (0, 1, 2, 3, 4)


def test_an_object_named_like_a_tool_is_the_object_where_one_may_stand():
    """com takes an object: with an object called "board", com("board") is it (it was
    the board tool, and with a gripper stage an unknown_tool error). Where no object is
    so named, a tool's name is still the tool."""
    sc = scene(obj("board", "white", "box", (0.7, 0.2, 0.5)),
               obj("cube", "red", "cube", (0.3, 0.2, 0.5), seed=1))
    for tool in ("board", "gripper"):
        ck = check(parse(f'stage(sample("{tool}"), optimize(require(gt(0, x(com("board"))))))'),
                   sc, sc)
        ops = [(n.op, n.params) for n in ck.stages[0].optimize.walk()
               if n.op in ("tool_pos", "objects")]
        assert ops == [("objects", ((0,),))]
    ck = check(parse('stage(sample("knife"), optimize(require(gt(0, x(com("knife"))))))'), sc, sc)
    assert [n.op for n in ck.stages[0].optimize.walk() if n.op == "tool_pos"] == ["tool_pos"]


def test_plurals_in_s_and_in_es():
    """"ropes" is rope + s, "boxes" box + es: both endings are tried (stripping "es"
    first read "ropes" as "rop" and "spheres" as "spher", names of nothing)."""
    sc = scene(obj("r1", "blue", "rope", (0.2, 0.05, 0.3)),
               obj("r2", "red", "rope", (0.8, 0.05, 0.7), seed=1),
               obj("ball", "green", "sphere", (0.5, 0.1, 0.5), seed=2),
               obj("b2", "green", "box", (0.5, 0.1, 0.8), seed=3))
    assert resolve("ropes", sc) == (0, 1)
    assert resolve("blue ropes", sc) == (0,)
    assert resolve("spheres", sc) == (2,)
    assert resolve("boxes", sc) == (3,) and resolve("cubes", sc) == (3,)
    with pytest.raises(DSLError) as info:
        resolve("knives", sc)
    assert info.value.kind == "unknown_object"


def test_position_words_filter_then_pick_the_extreme():
    sc = scene(
        obj("m1", "white", "mat", (0.2, 0.3, 0.5)),
        obj("m2", "white", "mat", (0.8, 0.3, 0.5)),
        obj("m3", "white", "mat", (0.3, 0.05, 0.5)),
        obj("m4", "white", "mat", (0.7, 0.05, 0.5)),
    )
    assert resolve("top left mat", sc) == (0,)
    assert resolve("top right mat", sc) == (1,)
    assert resolve("bottom left mat", sc) == (2,)
    assert resolve("bottom right mat", sc) == (3,)
    assert resolve("top mats", sc) == (0, 1)


def test_unknown_and_ambiguous_descriptions_list_the_objects():
    text = _stage("require(similar('green rope', goal('blue rope')))")
    err = _err(text)
    assert err.kind == "unknown_object"
    assert (err.line, err.column) == (1, text.index("'green rope'") + 1)
    assert "no object is green" in err.message
    assert "'blue_rope' (blue rope)" in err.message and "'cube' (red cube)" in err.message
    text = _stage("keep(touch('mat'))")
    err = _err(text)
    assert err.kind == "ambiguous_object"
    assert (err.line, err.column) == (1, text.index("'mat'") + 1)
    assert "'mat_a' (white mat), 'mat_b' (white mat)" in err.message
    err = _err(_stage("keep(touch('sphere above box'))"))
    assert err.kind == "unknown_object" and "'sphere'" in err.message


def test_coercions():
    st = _ok(
        "stage(sample('board', y('board') > y(max(pcd('all')))),\n"
        "      optimize(keep(touch('all')), require(x(com('cube')) + 0.1 < 0.9)))"
    ).stages[0]
    (cmp,) = st.sample.args
    assert cmp.op == "hinge" and cmp.params == ("gt",)
    assert cmp.args[0].args[0].op == "tool_pos"  # y("board") is the board's position
    touch = st.optimize.args[0].args[0]
    assert touch.args[0].op == "objects" and touch.args[0].params == ((0, 1, 2, 3),)
    arith = st.optimize.args[1].args[0].args[0]
    assert arith.op == "arith" and arith.args[1].op == "const"
    st = _ok(
        "stage(sample('gripper', rightpart(get('cube')), vertical()), "
        "optimize(keep(touch('cube') + away())))"
    ).stages[0]
    assert [c.op for c in st.sample.args] == ["grasp", "vertical"]  # bare Obj -> grasp
    assert st.optimize.args[0].args[0].op == "and"  # Cond + Cond -> and
    st = _ok(
        "stage(sample('rolling pin'), optimize(require(l2(com('rolling_pin'), com('cube')))))"
    ).stages[0]
    assert st.tool == "rolling_pin"
    assert st.optimize.args[0].args[0].args[0].op == "tool_pos"


def test_names_and_functions_live_apart():
    # a variable may reuse a function's name: calls and names never mix
    prog = _ok("goal = goal('cube')\nx = get('cube')\n"
               "stage(sample('knife'), optimize(require(similar(x, goal))))")
    (term,) = prog.stages[0].optimize.args
    assert [a.op for a in term.args[0].args] == ["objects", "goal_objects"]


def test_assignments_bind_any_value_and_stages_read_them():
    text = (
        "c = get('cube')\nt = touch(c)\ns = sample('gripper', grasp(c))\n"
        "o = optimize(keep(t), require(similar(c, goal(c))))\nstage(s, o)"
    )
    prog = _ok(text)
    assert prog.stages[0].tool == "gripper" and len(prog.stages[0].optimize.args) == 2


@pytest.mark.parametrize(
    "text,kind,line,at,words",
    [
        # unknown function, with the nearest known name
        (_stage("requre(away())"), "unknown_function", 1, "requre(", ["'requre'", "'require'"]),
        (
            "a = get('cube')\nstage(sample('knife'), optimize(keep(tuch(a))))",
            "unknown_function",
            2,
            "tuch(",
            ["'tuch'", "'touch'"],
        ),
        # unknown object / undefined name
        (
            _stage("keep(touch(mat))"),
            "unknown_object",
            1,
            "mat))",
            ["'mat' is not defined", "get('mat')"],
        ),
        (
            "cube = get('cube')\n" + _stage("keep(touch(cub))"),
            "unknown_object",
            2,
            "cub))",
            ["did you mean 'cube'"],
        ),
        # unknown tool
        (_stage(smp="'knif'"), "unknown_tool", 1, "'knif'", ["'knif'", "gripper", "rolling_pin"]),
        (
            "stage(sample('gripper'), optimize(require(y('knife') > 0.5)))",
            "unknown_tool",
            1,
            "'knife')",
            ["'knife' is not the tool", "'gripper'"],
        ),
        # types: expected and found
        (
            _stage("require(similar('cube', y(max(pcd('cube')))))"),
            "type",
            1,
            "y(max(pcd('cube')))",
            ["similar(Obj | Goal, Obj | Goal)", "found similar(Obj, Scalar)"],
        ),
        (_stage("require(l2(com('cube'), 1))"), "type", 1, "1))", ["found l2(Vec, Number)"]),
        (
            _stage("require(touch(com('cube')))"),
            "type",
            1,
            "com('cube')))",
            ["touch(Obj)", "found touch(Vec)"],
        ),
        (_stage("keep(touch('cube'), 0.1, 0.5, 0.9)"), "type", 1, "0.9)", ["at most 3"]),
        (_stage("keep(touch('cube'), stop=0.5)"), "type", 1, "stop=", ["no argument 'stop'"]),
        (_stage("keep(touch('cube'), 0.1, start=0.2)"), "type", 1, "start=0.2", ["twice"]),
        (
            _stage("keep(touch('cube'), end=x(com('cube')))"),
            "type",
            1,
            "x(com('cube')))",
            ["end: Number", "found Scalar"],
        ),
        (_stage("keep(touch())"), "type", 1, "touch())", ["takes 1 argument"]),
        (
            _stage("touch('cube')"),
            "type",
            1,
            "touch('cube'))",
            ["Temporal", "require(...) or keep(...)"],
        ),
        (
            _stage("require(com('cube') + touch('cube'))"),
            "type",
            1,
            "touch('cube'))",
            ["Scalar or Vec operands", "Vec + Cond"],
        ),
        (_stage(smp="3"), "type", 1, "3)", ["tool name"]),
        # structure
        ("stage(optimize(require(away())))", "structure", 1, "stage(", ["no sample"]),
        ("stage(sample('knife'))", "structure", 1, "stage(", ["no optimize"]),
        (
            "stage(sample('knife'), optimize())",
            "structure",
            1,
            "optimize())",
            ["nothing to optimise"],
        ),
        (
            "\n".join([_stage()] * 4),
            "structure",
            4,
            "stage(sample('knife'), optimize(require(away())))",
            ["at most 3 stages"],
        ),
        ("a = get('cube')\n", "structure", 1, "a = get", ["no stage"]),
        ("touch('cube')", "structure", 1, "touch('cube')", ["top-level Cond"]),
        (
            _stage("keep(and(require(away())))"),
            "structure",
            1,
            "require(away())))",
            ["Temporal", "inside optimize"],
        ),
        (
            _stage(smp="'knife', keep(away())"),
            "structure",
            1,
            "keep(away())",
            ["Temporal", "optimize"],
        ),
        (
            _stage("keep(grasp('cube'))"),
            "structure",
            1,
            "grasp('cube'))",
            ["PoseCond", "inside sample"],
        ),
        (
            _stage("keep(touch('cube'), grasp('cube'))"),
            "structure",
            1,
            "grasp('cube'))",
            ["PoseCond"],
        ),
        (
            "s = stage(sample('knife'), optimize(require(away())))",
            "structure",
            1,
            "stage(",
            ["statement of its own"],
        ),
        (
            _stage("require(similar(stage(sample('knife'), optimize(require(away()))), 'cube'))"),
            "structure",
            1,
            "stage(sample('knife'), optimize(require(away()))), 'cube'",
            ["top-level statement"],
        ),
        # range
        (_stage("keep(touch('cube'), end=1.5)"), "range", 1, "1.5)", ["end=1.5", "[0, 1]"]),
        (_stage("require(away(), end=-0.5)"), "range", 1, "-0.5)", ["end=-0.5"]),
        (
            _stage("keep(away(), start=0.8, end=0.2)"),
            "range",
            1,
            "0.8,",
            ["start=0.8 is after", "end=0.2"],
        ),
    ],
)
def test_error_kinds_messages_and_positions(text, kind, line, at, words):
    column = text.splitlines()[line - 1].index(at) + 1  # the caret sits on `at`
    err = _err(text)
    assert err.kind == kind, str(err)
    assert (err.line, err.column) == (line, column), str(err)
    for w in words:
        assert w in err.message, err.message
    shown = str(err).splitlines()
    assert shown[0] == f"line {line}:{column}: {kind} error: {err.message}"
    assert shown[1] == "    " + text.splitlines()[line - 1]
    assert shown[2] == "    " + " " * (column - 1) + "^"


def test_every_error_kind_is_covered_and_known():
    assert set(dsl.KINDS) == {
        "syntax",
        "unknown_function",
        "unknown_object",
        "ambiguous_object",
        "unknown_tool",
        "type",
        "structure",
        "range",
    }
    with pytest.raises(ValueError):
        DSLError("oops", "x")


def test_goal_objects_must_exist_in_the_goal_frame():
    goal = scene(obj("blue_rope", "blue", "rope", (0.3, 0.05, 0.5)))
    err = _err(_stage("require(similar('cube', goal('cube')))"), goal=goal)
    assert err.kind == "unknown_object" and "not in the goal key frame" in err.message


def test_function_table_covers_the_reference():
    names = {
        "get",
        "goal",
        "others",
        "others_goals",
        "pcd",
        "com",
        "min",
        "max",
        "x",
        "y",
        "z",
        "l2",
        "lt",
        "gt",
        "le",
        "ge",
        "similar",
        "touch",
        "away",
        "fix_place",
        "fix_shape",
        "no_break",
        "roll",
        "pitch",
        "yaw",
        "vertical",
        "horizontal",
        "and",
        "keep",
        "require",
        "grasp",
        "above",
        "sample",
        "optimize",
        "stage",
        "leftpart",
        "rightpart",
        "frontpart",
        "backpart",
        "toppart",
        "bottompart",
        "uppart",
        "leftend",
        "rightend",
        "frontend",
        "backend",
        "topend",
        "bottomend",
    }
    assert names <= set(dsl.FUNCTIONS)
    for name in names:  # every function is reachable: a call with no args never crashes
        with pytest.raises(DSLError) as info:
            check(parse(f"stage(sample('knife'), optimize(require({name}(1, 2, 3, 4))))"), SCENE)
        assert info.value.kind in ("type", "structure"), (name, str(info.value))


def test_check_is_deterministic_and_values_hashable():
    text = _stage("require(similar('cube', goal('cube'))), keep(touch('cube'), 0.2)")
    a, b = _ok(text), _ok(text)
    assert a.stages == b.stages
    assert hash(a.stages[0].optimize) == hash(b.stages[0].optimize)
    assert np.isclose(a.stages[0].optimize.args[1].params[0], 0.2)


def test_error_formats_for_the_command_line_and_pickles():
    import pickle

    err = _err(_stage("keep(touch('cube'), end=1.5)"))
    assert err.format("prog.dsl") == f"prog.dsl:1:{err.column}: range error: {err.message}"
    back = pickle.loads(pickle.dumps(err))
    assert (back.kind, back.line, back.column, str(back)) == (err.kind, err.line, err.column,
                                                               str(err))


def test_check_names_an_argument_of_the_wrong_kind():
    """Python callers get a TypeError that names the argument, not an AttributeError from
    deep inside the checker."""
    prog = parse("stage(sample('pusher'), optimize(keep(touch('cube'))))")
    with pytest.raises(TypeError, match="check expects scene to be a jaxvl.scene.Scene .the "
                                        "key frame the stage starts from.; found NoneType"):
        check(prog, None)
    with pytest.raises(TypeError, match="expects goal_scene .* or None; found ndarray"):
        check(prog, SCENE, np.zeros((3, 3)))
    assert check(prog, SCENE, None).stages[0].tool == "pusher"
