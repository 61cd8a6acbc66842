"""Every program of the paper's appendix (diffvl_paper.tex) parses, checks and compiles,
or, for those the paper shows as wrong or that are malformed, fails with the right error.

The programs are copied verbatim from the appendix (prompt examples, GPT-3.5 and GPT-4
outputs of test cases 1 to 4). Two prompt examples are malformed in the paper itself
(`frontend(blue rope)`, `requre(away())`): they fail with a syntax / unknown-function
error, and their obvious fix compiles.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_dsl_helpers import obj, scene, shifted

from jaxvl import dsl
from jaxvl.sim import Trajectory, get_tool

ROPE_MAT = scene(obj("blue rope", "blue", "rope", (0.3, 0.05, 0.3), seed=1),
                 obj("mat", "white", "mat", (0.7, 0.03, 0.7), seed=2))
MAT = scene(obj("mat", "white", "mat", (0.5, 0.03, 0.5)))
AB = scene(obj("A", "red", "box", (0.3, 0.05, 0.5)), obj("B", "green", "box", (0.6, 0.05, 0.5)))
TWO = scene(obj("dough", "white", "sphere", (0.3, 0.05, 0.5)),
            obj("rope", "blue", "rope", (0.7, 0.05, 0.5), seed=3))
RED_GREEN = scene(obj("red", "red", "sphere", (0.3, 0.05, 0.5)),
                  obj("green", "green", "sphere", (0.7, 0.05, 0.5), seed=4))
ROPE = scene(obj("rope", "blue", "rope", (0.5, 0.05, 0.5), n=16))
CUBE_WALL = scene(obj("white cube", "white", "cube", (0.3, 0.03, 0.5)),
                  obj("black wall", "black", "box", (0.5, 0.1, 0.5), seed=5))
WHITE = scene(obj("white", "white", "box", (0.5, 0.05, 0.5), n=12))
MATS = scene(obj("top left mat", "white", "mat", (0.3, 0.1, 0.3)),
             obj("bottom mat", "grey", "mat", (0.6, 0.03, 0.6), seed=6))

PROMPT_1 = """blue_rope = get("blue rope")
stage(
    sample("gripper", grasp(frontend(blue rope)), vertical()),
    optimize(
        require(similar(blue_rope, goal('blue rope'))),
        keep(touch(blue_rope)),
        keep(no_break(blue_rope))
    )
)
mat = get("mat")
stage(
    sample("gripper", grasp(backpart(mat))),
    optimize(
        require(l2(com(get(mat)), com(goal("mat")))),
        keep(touch(backpart(mat)))
    )
)
"""

PROMPT_2 = """mat = get("mat")
stage(
    sample("knife", touch(mat)),
    optimize(
        require(similar(mat, goal('mat'))),
        keep(touch(mat), end=0.5),
        requre(away())
    )
)
"""

PROMPT_3 = """A = get('A')
B = get('B')
stage(
    sample("gripper", grasp(A)),
    optimize(
        require(lt(x(com(A)), x(com(B))), end=0.5),
        require(gt(x(com(A)), x(com(B))), end=1),
        keep(touch(A))
    )
)
"""

PROMPT_4 = """stage(
    sample("board", gt(y("board"), y(max(pcd('all'))))),
    optimize(
        require(similar('all', goal('all'))),
        keep(touch('all')),
        keep(no_break('all')),
    )
)
"""

PROMPT_5 = """left = get('left')
stage(
    sample("gripper", rightpart(left)),
    optimize(
        require(similar(left, goal('left'))),
        keep(fix_place(others('left'))),
        keep(touch(rightpart(left))),
    )
)
"""

PROMPT_6 = """stage(
    sample("board", touch("red")),
    optimize(
        keep(touch('red')),
        require(similar("red", goal("red")))
    )
)
stage(
    sample("board", touch("green")),
    optimize(
        keep(touch('green')),
        require(similar("green", goal("green")))
    )
)
"""

CASE1_GPT35 = """rope = get("rope")
stage(
    sample("gripper", grasp(frontend(rope))),
    optimize(
        keep(touch(rope)),
        require(similar(rope, goal('rope'))),
        keep(no_break(rope))
    )
)
stage(
    sample("gripper", grasp(backpart(rope))),
    optimize(
        keep(touch(rope)),
        require(similar(rope, goal('rope'))),
        keep(no_break(rope))
    )
)
"""

CASE1_GPT4 = """rope = get("rope")
stage(
    sample("gripper", grasp(frontend(rope))),
    optimize(
        keep(touch(frontend(rope))),
        require(similar(rope, goal("rope")), end=0.5)
    )
)
stage(
    sample("gripper", grasp(backend(rope))),
    optimize(
        keep(touch(backend(rope))),
        require(similar(rope, goal("rope")), end=1.0)
    )
)
"""

CASE2_GPT35 = """white_cube = get("white cube")
black_wall = get("black wall")
stage(
    sample("gripper", lift(white_cube)),
    optimize(
        require(gt(y(com(white_cube)), y(max(pcd(black_wall))))),
        keep(touch(white_cube)),
        keep(no_break(white_cube))
    )
)
stage(
    sample("gripper", gt(x(com(white_cube)), x(com(black_wall)))),
    optimize(
        require(l2(com(white_cube), com(goal("white cube")))),
        keep(touch(white_cube)),
        keep(no_break(white_cube))
    )
)
"""

CASE2_GPT4 = """white_cube = get("white cube")
black_wall = get("black wall")

stage(
    sample("gripper", grasp(white_cube)),
    optimize(
        require(gt(y(com(white_cube)), y(max(pcd(black_wall)))), end=0.5),
        require(l2(com(white_cube), com(goal("white cube"))), end=1),
        keep(touch(white_cube))
    )
)
"""

CASE3_GPT35 = """white_obj = get("white")
stage(
    sample("knife", gt(z(com("knife")), z(max(pcd(white_obj))))),
    optimize(
        require(l2(com("knife"), com(white_obj))),
        require(similar("knife", goal("white"))),
        keep(pitch() < 0.1, yaw() < 0.1)
    )
)
"""

CASE3_GPT4 = """stage(
    sample("knife", above(get("white"))),
    optimize(
        require(similar(get("white"), goal("white"))),
        keep(touch("white")),
        keep(roll() < 0.1),
        keep(pitch() < 0.1),
        keep(yaw() < 0.1)
    )
)
"""

CASE4_GPT35 = """mat = get("top left mat")
stage(
    sample("gripper", grasp(frontpart(mat)), away()),
    optimize(
        require(similar(mat, goal('top left mat'))),
        keep(touch(mat)),
        keep(no_break(mat))
    )
)
"""

CASE4_GPT4 = """stage(
    sample("gripper", grasp(frontpart(get("top left mat")))),
    optimize(
        require(l2(com(get("top left mat")), com(goal("top left mat")))),
        keep(touch(frontpart(get("top left mat")))),
        keep(no_break(get("top left mat")))
    )
)
"""

# (name, program, scene, number of stages). All compile as written.
COMPILES = [
    ("prompt_3_left_then_right", PROMPT_3, AB, 1),
    ("prompt_4_board_above_all", PROMPT_4, TWO, 1),
    ("prompt_5_right_part_of_left", PROMPT_5, TWO, 1),
    ("prompt_6_red_then_green", PROMPT_6, RED_GREEN, 2),
    ("case1_gpt35", CASE1_GPT35, ROPE, 2),
    ("case1_gpt4", CASE1_GPT4, ROPE, 2),
    ("case2_gpt4", CASE2_GPT4, CUBE_WALL, 1),
    ("case3_gpt4", CASE3_GPT4, WHITE, 1),
    ("case4_gpt35", CASE4_GPT35, MATS, 1),
    ("case4_gpt4", CASE4_GPT4, MATS, 1),
    # The two malformed prompt examples with the obvious fix.
    ("prompt_1_fixed", PROMPT_1.replace("frontend(blue rope)", "frontend(blue_rope)"),
     ROPE_MAT, 2),
    ("prompt_2_fixed", PROMPT_2.replace("requre(", "require("), MAT, 1),
]

# (name, program, scene, kind, line, column, words in the message)
FAILS = [
    ("prompt_1_name_with_space", PROMPT_1, ROPE_MAT, "syntax", 3, 43, ["'rope'", "blue_rope"]),
    ("prompt_2_typo", PROMPT_2, MAT, "unknown_function", 7, 9, ["'requre'", "'require'"]),
    ("case2_gpt35_lift", CASE2_GPT35, CUBE_WALL, "unknown_function", 4, 23, ["'lift'"]),
    ("case3_gpt35_similar_knife", CASE3_GPT35, WHITE, "type", 6, 25,
     ["similar(Tool, Goal)", "Obj | Goal"]),
]


def _traj(sc, tool, frames=4):
    spec = get_tool(tool)
    x = np.broadcast_to(sc.positions(), (frames, sc.n, 3)).copy()
    q = np.broadcast_to(np.asarray(spec.default_pose, np.float32), (frames, spec.pose_dim))
    return Trajectory(x=jnp.asarray(x), tool_q=jnp.asarray(q))


@pytest.mark.parametrize("name,text,sc,n_stages", COMPILES, ids=[c[0] for c in COMPILES])
def test_paper_program_compiles(name, text, sc, n_stages):
    goal = shifted(sc, (0.05, 0.0, 0.0))
    prog = dsl.compile_program(text, sc, goal)
    assert len(prog.stages) == n_stages
    for st in prog.stages:
        assert st.tool in ("gripper", "knife", "board")
        assert st.sample.tool == st.tool
        # Tracing (no XLA compilation) proves the closure is jit-able; values are tested in
        # test_dsl_compile.
        loss, terms = jax.eval_shape(st.objective, _traj(sc, st.tool))
        assert loss.shape == () and set(terms) == set(st.term_names), name
        score = st.sample.score_fn(jnp.asarray(sc.positions()),
                                   jnp.asarray(get_tool(st.tool).default_pose, jnp.float32))
        assert np.isfinite(float(score))


@pytest.mark.parametrize("name,text,sc,kind,line,column,words", FAILS, ids=[f[0] for f in FAILS])
def test_paper_program_fails_with_the_right_error(name, text, sc, kind, line, column, words):
    with pytest.raises(dsl.DSLError) as info:
        dsl.compile_program(text, sc, shifted(sc, (0.05, 0.0, 0.0)))
    err = info.value
    assert err.kind == kind, str(err)
    assert (err.line, err.column) == (line, column), str(err)
    for w in words:
        assert w in err.message, err.message
    assert err.source_line == text.splitlines()[line - 1]


def test_prompt_5_picks_the_left_object_and_its_right_part():
    prog = dsl.compile_program(PROMPT_5, TWO, shifted(TWO, (0.05, 0, 0)))
    (grasp,) = prog.stages[0].sample.constraints
    assert grasp.kind == "grasp"  # a bare Obj in sample means grasp(obj)
    ids = TWO.object_ids()
    x = TWO.positions()
    dough = ids == 0  # 'left' resolves to the leftmost object, the dough at x = 0.3
    assert not grasp.mask[~dough].any()
    assert grasp.mask[dough].sum() == 4  # blob corners: half the object is right of centre
    assert (x[grasp.mask, 0] > x[dough, 0].mean()).all()


def test_paper_failure_cases_of_the_text():
    sc = scene(obj("sphere", "white", "sphere", (0.3, 0.1, 0.5)),
               obj("box", "black", "box", (0.6, 0.05, 0.5), seed=7))
    head = "stage(sample('gripper', grasp('sphere')), optimize({}))"
    with pytest.raises(dsl.DSLError) as info:
        dsl.compile_program(head.format("require(similar('sphere', goal('sphere above box')))"),
                            sc, sc)
    assert info.value.kind == "unknown_object"
    assert "'above'" in info.value.message and "'box' (black box)" in info.value.message
    with pytest.raises(dsl.DSLError) as info:
        dsl.compile_program(head.format("require(similar('sphere', y(max(pcd('box')))))"),
                            sc, sc)
    assert info.value.kind == "type"
    assert "found similar(Obj, Scalar)" in info.value.message


def test_prompt_fragments_compose():
    sc = scene(obj("obj0", "red", "box", (0.3, 0.05, 0.5)),
               obj("obj1", "blue", "box", (0.6, 0.05, 0.6), seed=8))
    fragments = [
        "lt(x(com(obj0)), x(com(obj1)))",
        "gt(y(com(frontend(obj0))), y(max(pcd(obj1))))",
        "lt(z(com(obj0)), z(min(pcd(obj1))))",
        "similar('red', goal('red'))",
        "x(com(obj0)) < x(min(pcd(obj0))) + 0.1",
    ]
    for frag in fragments:
        text = ("obj0 = get('obj0')\nobj1 = get('obj1')\n"
                f"stage(sample('gripper', grasp(obj0)), optimize(require({frag}), "
                "keep(fix_place(others('red'))), keep(roll() < 0.1)))")
        prog = dsl.compile_program(text, sc, shifted(sc, (0.0, 0.05, 0.0)))
        loss, terms = jax.eval_shape(prog.stages[0].objective, _traj(sc, "gripper"))
        assert loss.shape == () and len(terms) == 3, frag
