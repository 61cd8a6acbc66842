"""Compiler: each function's value on hand-made scenes, temporal frames, gradients, samples.

Values are checked against numbers worked out by hand (in the comments) on a scene of
two tiny objects:

    a (red box):   (0.1, 0.1, 0.1) (0.3, 0.1, 0.1) (0.1, 0.3, 0.1) (0.3, 0.3, 0.5)
                   com (0.2, 0.2, 0.2), min (0.1, 0.1, 0.1), max (0.3, 0.3, 0.5)
    b (blue rope): (0.6, 0.1, 0.5) (0.8, 0.1, 0.5), com (0.7, 0.1, 0.5)

Most programs are `require(<cond>)` compiled with temporal_weight=1 on a one-frame
trajectory, so the loss is the Cond's value. Tolerances: float32 arithmetic on values of
order 1 (1e-6 relative); Sinkhorn values against the exact EMD within the blur (0.01).
"""

import math

import jax
import jax.numpy as jnp
import numpy as np
import ot
import pytest
from jax.test_util import check_grads

from jaxvl import dsl, geom
from jaxvl.scene import Scene, SceneObject
from jaxvl.sim import Trajectory, get_tool

XA = np.array([[0.1, 0.1, 0.1], [0.3, 0.1, 0.1], [0.1, 0.3, 0.1], [0.3, 0.3, 0.5]], np.float32)
XB = np.array([[0.6, 0.1, 0.5], [0.8, 0.1, 0.5]], np.float32)
SCENE = Scene([SceneObject("a", "red", "box", "dough", XA),
               SceneObject("b", "blue", "rope", "dough", XB)])
D = np.array([0.1, 0.0, 0.0], np.float32)
GOAL = Scene([o.replace(x=o.x + D) for o in SCENE.objects])
KNIFE_Q = np.array([0.55, 0.1, 0.5, 0.0, 0.0, 0.0], np.float32)  # sdf 0.03 at b's first point
RTOL = 1e-5  # float32 on O(1) values


def _traj(xs, qs):
    return Trajectory(x=jnp.asarray(np.asarray(xs, np.float32)),
                      tool_q=jnp.asarray(np.asarray(qs, np.float32)))


def _still(frames=1, q=KNIFE_Q, x=None):
    x = SCENE.positions() if x is None else x
    return _traj(np.broadcast_to(x, (frames,) + x.shape), np.broadcast_to(q, (frames, len(q))))


def value(cond, traj=None, tool="knife", jit=False, **kw):
    """The value of a Cond: require(cond) with weight 1 on a one-frame trajectory."""
    text = f"stage(sample('{tool}'), optimize(require({cond})))"
    st = dsl.compile_program(text, SCENE, GOAL, temporal_weight=1.0, **kw).stages[0]
    objective = jax.jit(st.objective) if jit else st.objective
    loss, terms = objective(_still() if traj is None else traj)
    assert np.isclose(float(loss), sum(float(v) for v in terms.values()))
    return float(loss)


@pytest.mark.parametrize(
    "cond,expected",
    [
        ("lt(x(com('a')), 0)", 0.2),  # lt(v, 0) = relu(v) = v for v > 0
        ("lt(y(com(get('a'))), 0)", 0.2),
        ("lt(z(com(pcd('a'))), 0)", 0.2),
        ("lt(y(min(pcd('a'))), 0)", 0.1),
        ("lt(z(max(pcd('a'))), 0)", 0.5),
        ("lt(z(max('a')), 0)", 0.5),  # Obj where Points are expected
        ("lt(x(com('b')), 0)", 0.7),
        ("lt(x(com('all')), 0)", (0.8 + 1.4) / 6),  # all 6 particles
        ("lt(x(com(others('a'))), 0)", 0.7),
        ("lt(x(com(goal('a'))), 0)", 0.3),  # the goal is a moved by 0.1 in x
        ("lt(x(com(others_goals('a'))), 0)", 0.8),
        ("lt(x(com('a')) + y(com('b')) - 0.05, 0)", 0.25),
        ("-x(com('a')) < -1", 0.8),  # lt(-0.2, -1) = relu(0.8)
        ("x(com('a')) > 0.5", 0.3),  # gt(0.2, 0.5) = relu(0.3)
        ("x(com('a')) >= 0.5", 0.3),
        ("x(com('a')) <= 0.5", 0.0),
        ("gt(x(com('b')), x(com('a')))", 0.0),
        ("lt(x(com('b')), x(com('a')))", 0.5),
        ("le(x(com('b')), x(com('a')))", 0.5),
        ("ge(x(com('a')), x(com('b')))", 0.5),
        ("lt(com('a'), com('b'))", 0.1),  # Vecs: sum of relu(a - b) = relu(-0.5, 0.1, -0.3)
        ("gt(com('a'), com('b'))", 0.8),  # relu(b - a) = 0.5 + 0 + 0.3
        ("l2(com('a'), com('b'))", math.sqrt(0.35)),  # |(-0.5, 0.1, -0.3)|
        ("l2(com('a') + 0.1, com('a'))", math.sqrt(3) * 0.1),  # a Scalar broadcasts
        ("l2(com('a'), com('a'))", 0.0),
        ("and(lt(x(com('a')), 0), lt(y(com('b')), 0))", 0.3),
        ("lt(x(com('a')), 0) + lt(y(com('b')), 0)", 0.3),
        ("lt(y('knife'), 0)", 0.1),  # the tool's position
        ("lt(x(com('knife')), 0)", 0.55),
        ("touch('b')", 0.5 * (0.03 - 0.01)),  # centre 0.05 from (0.6, .1, .5), half 0.02: sdf 0.03
        ("away()", 0.1 * (0.1 - (0.03 - 0.01))),  # nearest particle at sdf 0.03 (b)
        ("fix_place('a')", 0.0),
        ("roll() < 0", 0.0),
    ],
)
def test_function_values(cond, expected):
    assert value(cond) == pytest.approx(expected, rel=RTOL, abs=1e-6)


def test_touch_sums_over_tool_bodies_and_uses_the_object_only():
    # Gripper fingers (half 0.03) at x = 0.7 -/+ 0.15: finger centres 0.55 and 0.85; b's
    # points at 0.6 and 0.8 are 0.05 from each centre: sdf 0.02 each -> 2 * relu(0.02-0.01)
    q = np.array([0.7, 0.1, 0.5, 0.0, 0.0, 0.0, 0.3], np.float32)
    assert value("touch('b')", _still(q=q), tool="gripper") == pytest.approx(0.5 * 0.02,
                                                                             rel=RTOL)
    assert value("lt(x('gripper'), 0)", _still(q=q), tool="gripper") == pytest.approx(0.7,
                                                                                     rel=RTOL)
    # touch('a') ignores b although b is closer
    far = np.hypot(0.55 - 0.3 - 0.03, 0.3 - 0.1 - 0.08)  # nearest a point (0.3,.3,.5) to finger 0
    assert value("touch('a')", _still(q=q), tool="gripper") == pytest.approx(
        0.5 * (far - 0.01) + 0.5 * (np.hypot(0.85 - 0.3 - 0.03, 0.3 - 0.1 - 0.08) - 0.01),
        rel=1e-4)


def test_fix_place_and_fix_shape():
    x0 = SCENE.positions()
    x1 = x0.copy()
    x1[:4] += D  # a translates by 0.1 in x
    x1[0, 1] += 0.2  # and one point moves up by 0.2
    traj = _traj([x0, x1], [KNIFE_Q, KNIFE_Q])
    disp = x1[:4] - x0[:4]
    place = 100 * np.mean(np.sum(disp**2, -1))  # weight 100
    centred = disp - disp.mean(0)
    shape = 100 * np.mean(np.sum(centred**2, -1))
    assert value("fix_place('a')", traj) == pytest.approx(place, rel=RTOL)
    assert value("fix_shape('a')", traj) == pytest.approx(shape, rel=RTOL)
    assert value("fix_place('b')", traj) == 0.0
    x2 = x0.copy()
    x2[:4] += D
    assert value("fix_shape('a')", _traj([x0, x2], [KNIFE_Q, KNIFE_Q])) == pytest.approx(
        0.0, abs=1e-6)  # a pure translation keeps the shape


def test_tool_angles_relative_to_frame_zero_and_wrapped():
    q0 = KNIFE_Q.copy()
    q1 = KNIFE_Q.copy()
    q1[3:6] = (0.3, -0.2, 0.1)
    traj = _traj([SCENE.positions()] * 2, [q0, q1])
    assert value("lt(roll(), 0)", traj) == pytest.approx(0.3, rel=RTOL)
    assert value("lt(pitch(), 0)", traj) == pytest.approx(0.2, rel=RTOL)
    assert value("lt(yaw(), 0)", traj) == pytest.approx(0.1, rel=RTOL)
    assert value("roll() < 0.1", traj) == pytest.approx(0.2, rel=RTOL)
    q0[5], q1[5] = 3.0, -3.0  # 6 rad apart the short way is 2 pi - 6
    traj = _traj([SCENE.positions()] * 2, [q0, q1])
    assert value("lt(yaw(), 0)", traj) == pytest.approx(2 * np.pi - 6, rel=1e-4)


def test_the_double_pushers_angles_are_the_mean_of_their_plates():
    """A pair tool's roll/pitch/yaw are the mean of its two plates' (each a 6-D pose):
    plates turned by 0.3 and 0.1 in roll read 0.2, which either plate alone does not."""
    q0 = np.array([0.3, 0.3, 0.5, 0, 0, 0, 0.7, 0.3, 0.5, 0, 0, 0], np.float32)
    q1 = q0.copy()
    q1[3:6], q1[9:12] = (0.3, -0.2, 0.05), (0.1, -0.4, 0.15)
    traj = _traj([SCENE.positions()] * 2, [q0, q1])
    assert value("lt(roll(), 0)", traj, tool="double_pushers") == pytest.approx(0.2, rel=RTOL)
    assert value("lt(pitch(), 0)", traj, tool="double_pushers") == pytest.approx(0.3, rel=RTOL)
    assert value("lt(yaw(), 0)", traj, tool="double_pushers") == pytest.approx(0.1, rel=RTOL)


@pytest.mark.parametrize("roll,vertical", [(0.0, 0.0), (np.pi / 2, 1.0), (np.pi / 3, 0.75),
                                           (np.pi, 0.0)])
def test_vertical_horizontal(roll, vertical):
    q = KNIFE_Q.copy()
    q[3] = roll  # R_yy = cos(roll): vertical = 1 - cos^2, horizontal = cos^2
    assert value("vertical()", _still(q=q)) == pytest.approx(vertical, abs=1e-6)
    assert value("horizontal()", _still(q=q)) == pytest.approx(1 - vertical, abs=1e-6)


def test_weights_default_and_overridden():
    base = value("touch('b')")
    assert value("touch('b')", weights={"touch": 1.0}) == pytest.approx(2 * base, rel=RTOL)
    assert value("l2(com('a'), com('b'))", weights={"l2": 3.0}) == pytest.approx(
        3 * math.sqrt(0.35), rel=RTOL)
    with pytest.raises(ValueError, match="unknown"):
        value("touch('b')", weights={"tuch": 1.0})
    with pytest.raises(ValueError, match="keep_reduce"):
        value("touch('b')", keep_reduce="median")


def test_similar_is_weighted_sinkhorn_close_to_exact_emd():
    got = value("similar('a', goal('a'))", jit=True)  # Sinkhorn loops run faster jitted
    sinkhorn = jax.jit(lambda a, b: geom.sinkhorn_divergence(a, b, p=1, blur=0.01))
    ref = float(sinkhorn(jnp.asarray(XA), jnp.asarray(XA + D)))
    assert got == pytest.approx(10 * ref, rel=1e-5)  # weight 10
    emd = ot.emd2(np.full(4, 0.25), np.full(4, 0.25), ot.dist(XA, XA + D, metric="euclidean"))
    assert got / 10 == pytest.approx(emd, abs=0.01)  # Sinkhorn with blur 0.01 ~ W1
    assert value("similar('a', 'a')", jit=True) == pytest.approx(0.0, abs=1e-4)


def test_parts_are_fixed_at_the_stage_start():
    text = "stage(sample('gripper', grasp(leftpart('a')), above(toppart('a'))), " \
           "optimize(require(touch(rightend('a')))))"
    st = dsl.compile_program(text, SCENE, GOAL).stages[0]
    grasp, above = st.sample.constraints
    assert grasp.kind == "grasp" and above.kind == "above"
    np.testing.assert_array_equal(grasp.mask, [True, False, True, False, False, False])  # x<0.2
    np.testing.assert_array_equal(above.mask, [False, False, True, True, False, False])  # y>0.2
    for which in ("leftpart", "rightpart", "frontpart", "backpart", "toppart", "bottompart",
                  "leftend", "rightend", "frontend", "backend", "topend", "bottomend"):
        want = np.asarray(geom.part_mask(SCENE.positions(), SCENE.object_ids() == 0, which))
        st = dsl.compile_program(f"stage(sample('gripper', grasp({which}('a'))), "
                                 "optimize(require(away())))", SCENE, GOAL).stages[0]
        np.testing.assert_array_equal(st.sample.constraints[0].mask, want)
    up = dsl.compile_program("stage(sample('gripper', grasp(uppart('a'))), "
                             "optimize(require(away())))", SCENE, GOAL).stages[0]
    np.testing.assert_array_equal(up.sample.constraints[0].mask, above.mask)


def test_goal_parts_use_the_goal_points():
    # leftpart of a's goal: the two goal points with x < 0.3 (x = 0.2)
    got = value("lt(x(com(leftpart(goal('a')))), 0)")
    assert got == pytest.approx(0.2, rel=RTOL)
    assert value("lt(x(com(goal(leftpart('a')))), 0)") == pytest.approx(0.2, rel=RTOL)


def test_no_break_uses_start_pairs():
    rng = np.random.default_rng(0)
    rope = (np.array([0.5, 0.05, 0.5]) + np.stack([np.linspace(-0.1, 0.1, 24),
            rng.uniform(-0.005, 0.005, 24), rng.uniform(-0.005, 0.005, 24)], 1)).astype(np.float32)
    sc = Scene([SceneObject("rope", "blue", "rope", "dough", rope)])
    text = "stage(sample('knife'), optimize(require(no_break('rope'))))"
    st = dsl.compile_program(text, sc, sc, temporal_weight=1.0).stages[0]
    (pairs, valid), = st.no_break_pairs
    want_pairs, want_valid = geom.neighbour_pairs(rope, np.ones(24, bool), k=10, r=0.029)
    np.testing.assert_array_equal(pairs, np.asarray(want_pairs))
    np.testing.assert_array_equal(valid, np.asarray(want_valid))
    q = KNIFE_Q
    still = _traj([rope, rope], [q, q])
    assert float(st.objective(still)[0]) == pytest.approx(0.0, abs=1e-6)
    torn = rope.copy()
    torn[12:] += np.array([0.1, 0.0, 0.0], np.float32)
    # the widest stretch: a pair across the cut, stretched by its x gap change of 0.1
    d0 = rope[pairs[:, 0]] - rope[pairs[:, 1]]
    d1 = torn[pairs[:, 0]] - torn[pairs[:, 1]]
    stretch = np.linalg.norm(d1, axis=-1) - np.linalg.norm(d0, axis=-1)
    want = 0.2 * max(stretch[valid].max() - 0.01, 0.0)  # weight 0.2, margin 0.01
    got = float(st.objective(_traj([rope, torn], [q, q]))[0])
    assert want > 0.01 and got == pytest.approx(want, rel=1e-4)


# ----- temporal semantics -------------------------------------------------------------------
FRAMES = 11  # a horizon of 10 env steps, frame 0 included


def _binary_traj():
    """Frame t has com_x(a) = 2^t / 1024: a sum over frames spells out which frames."""
    xs = []
    for t in range(FRAMES):
        x = SCENE.positions().copy()
        x[:4, 0] = 2.0**t / 1024
        xs.append(x)
    return _traj(xs, [KNIFE_Q] * FRAMES)


def _frames_seen(temporal, reduce="sum"):
    text = f"stage(sample('knife'), optimize({temporal}))"
    st = dsl.compile_program(text, SCENE, GOAL, temporal_weight=1.0, keep_reduce=reduce).stages[0]
    total = float(st.objective(_binary_traj())[0]) * 1024
    assert total == round(total)  # powers of two sum exactly in float32
    return {t for t in range(FRAMES) if round(total) >> t & 1}


C = "lt(x(com('a')), 0)"


@pytest.mark.parametrize(
    "temporal,frames",
    [
        (f"require({C})", {10}),  # int((T - 1) * 1)
        (f"require({C}, end=0.5)", {5}),  # int(10 * 0.5)
        (f"require({C}, 0.33)", {3}),  # int(3.3)
        (f"require({C}, end=0)", {0}),
        (f"keep({C})", set(range(11))),  # int(0 * 11) .. int(1 * 11) - 1
        (f"keep({C}, start=0.25, end=0.5)", {2, 3, 4}),  # int(2.75) .. int(5.5) - 1
        (f"keep({C}, end=0.5)", {0, 1, 2, 3, 4}),
        (f"keep({C}, 0.5)", {5, 6, 7, 8, 9, 10}),
        (f"keep({C}, 0.5, 0.5)", {5}),  # an empty range widens to its first frame
        (f"keep({C}, 1, 1)", {10}),  # clipped to the last frame
    ],
)
def test_temporal_frames_exact(temporal, frames):
    assert _frames_seen(temporal) == frames
    if temporal.startswith("keep"):
        a, b = dsl.keep_frames(FRAMES, *_fractions(temporal))
        assert set(range(a, b)) == frames


def test_a_fraction_names_the_frame_it_says_despite_rounding():
    """0.58 x 50 is 28.999999999999996 in floating point: the original's int() took frame
    28 for require(c, end=0.58) at horizon 50, and keep(c, end=0.58) stopped a frame short
    at 51 frames x 0.58 = 29.58 only by luck. The frame is now the one the fraction names."""
    assert 0.58 * 50 < 29 and 0.29 * 100 < 29 and 0.57 * 100 < 57  # the products themselves
    assert dsl.require_frame(51, 0.58) == 29
    assert dsl.require_frame(101, 0.29) == 29 and dsl.require_frame(101, 0.57) == 57
    assert dsl.keep_frames(100, 0.29, 0.57) == (29, 57)
    assert dsl.require_frame(11, 0.33) == 3 and dsl.keep_frames(11, 0.25, 0.5) == (2, 5)
    # require counts over the frames - 1 steps (ANCHORS.md), keep over the frames: at 11
    # frames, end 0.95 is frame 9 for require (9.5) and the range up to 10 for keep (10.45)
    assert dsl.require_frame(11, 0.95) == 9 and dsl.keep_frames(11, 0.0, 0.95) == (0, 10)
    assert dsl.require_frame(11, 1.0) == 10  # the last frame, never one past it


def _fractions(temporal):
    args = temporal[len(f"keep({C}"):].strip(", )").replace("start=", "").replace("end=", "e")
    parts = [p.strip() for p in args.split(",") if p.strip()]
    start, end = 0.0, 1.0
    for i, p in enumerate(parts):
        if p.startswith("e"):
            end = float(p[1:])
        elif i == 0:
            start = float(p)
        else:
            end = float(p)
    return start, end


def test_keep_mean_vs_sum_and_the_weight_of_20():
    text = f"stage(sample('knife'), optimize(keep({C}, start=0.25, end=0.5)))"
    mean = dsl.compile_program(text, SCENE, GOAL).stages[0]
    loss, terms = mean.objective(_binary_traj())
    assert float(loss) == pytest.approx(20 * (4 + 8 + 16) / 3 / 1024, rel=RTOL)
    assert list(terms) == ["keep(lt)"]
    total = dsl.compile_program(text, SCENE, GOAL, keep_reduce="sum").stages[0]
    assert float(total.objective(_binary_traj())[0]) == pytest.approx(20 * 28 / 1024, rel=RTOL)


def test_frame_batches_do_not_change_keep():
    text = f"stage(sample('knife'), optimize(keep({C}, start=0.1, end=0.9), keep(touch('b'))))"
    traj = _binary_traj()
    whole = dsl.compile_program(text, SCENE, GOAL).stages[0].objective(traj)[0]
    for batch in (1, 3):
        cfg = dsl.CompileConfig(frame_batch=batch)
        got = dsl.compile_program(text, SCENE, GOAL, config=cfg).stages[0].objective(traj)[0]
        assert float(got) == pytest.approx(float(whole), rel=1e-6)
    with pytest.raises(ValueError, match="frame_batch"):
        dsl.compile_program(text, SCENE, GOAL, config=dsl.CompileConfig(frame_batch=0))


def test_term_names_and_sum():
    text = ("stage(sample('knife'), optimize(require(touch('b')), keep(touch('b')), "
            "keep(away(), 0.5), require(x(com('a')) > 0.5, end=0.5)))")
    st = dsl.compile_program(text, SCENE, GOAL).stages[0]
    loss, terms = st.objective(_still(frames=3))
    assert st.term_names == ("require(touch)", "keep(touch)", "keep(away)", "require(gt)")
    assert tuple(terms) == st.term_names
    assert float(loss) == pytest.approx(sum(float(v) for v in terms.values()), rel=RTOL)
    assert float(terms["require(touch)"]) == pytest.approx(20 * 0.5 * 0.02, rel=RTOL)
    text2 = "stage(sample('knife'), optimize(keep(touch('b')), keep(touch('a'))))"
    assert dsl.compile_program(text2, SCENE, GOAL).stages[0].term_names == (
        "keep(touch)", "keep(touch)#2")


# ----- gradients, jit, determinism -------------------------------------------------------------
PROGRAM = """a = get('a')
stage(
    sample('knife', touch(a)),
    optimize(
        require(similar(a, goal('a'))),
        keep(touch(a)),
        keep(fix_shape('b')),
        keep(fix_place(others('a')), 0.2, 0.8),
        require(l2(com(a), com(goal('a'))), end=0.5),
        keep(roll() < 0.1),
        keep(vertical()),
        keep(away(), 0.9),
        require(y(com(a)) > y(max(pcd('b'))) + 0.05),
    )
)
"""


def _moving_traj(frames=5, seed=0):
    rng = np.random.default_rng(seed)
    x0 = SCENE.positions()
    xs = [x0 + 0.01 * t * rng.standard_normal(x0.shape).astype(np.float32)
          for t in range(frames)]
    qs = [KNIFE_Q + 0.02 * t * rng.standard_normal(6).astype(np.float32) for t in range(frames)]
    return _traj(xs, qs)


def test_gradients_finite_under_jit():
    st = dsl.compile_program(PROGRAM, SCENE, GOAL).stages[0]
    traj = _moving_traj()
    (loss, terms), g = jax.jit(jax.value_and_grad(st.objective, has_aux=True))(traj)
    assert set(terms) == set(st.term_names)  # jit returns dicts in sorted key order
    assert np.isfinite(float(loss)) and all(np.isfinite(float(v)) for v in terms.values())
    assert np.isfinite(np.asarray(g.x)).all() and np.isfinite(np.asarray(g.tool_q)).all()
    assert np.abs(np.asarray(g.x)).sum() > 0 and np.abs(np.asarray(g.tool_q)).sum() > 0


LIGHT = ("stage(sample('knife'), optimize(keep(touch('b')), require(l2(com('a'), "
         "com(goal('a')))), keep(fix_shape('a')), require(x(com('a')) > 0.5), keep(yaw() < 0.1), "
         "keep(vertical(), 0.5), require(away())))")


def test_gradients_match_finite_differences_float64():
    with jax.enable_x64(True):
        st = dsl.compile_program(LIGHT, SCENE, GOAL).stages[0]
        traj = _moving_traj(frames=3, seed=1)
        x = jnp.asarray(traj.x, jnp.float64)
        q = jnp.asarray(traj.tool_q, jnp.float64)
        fn = jax.jit(lambda x, q: st.objective(Trajectory(x=x, tool_q=q))[0])
        check_grads(fn, (x, q), order=1, modes=("rev",), atol=1e-5,
                    rtol=1e-5)  # float64 central differences: error ~1e-8 on O(1) values


def test_jit_matches_eager_and_compiling_twice_gives_the_same_function():
    traj = _moving_traj()
    a = dsl.compile_program(LIGHT, SCENE, GOAL).stages[0]
    b = dsl.compile_program(LIGHT, SCENE, GOAL).stages[0]
    la, ta = a.objective(traj)
    lb, tb = b.objective(traj)
    assert float(la) == float(lb) and list(ta) == list(tb)
    jitted = jax.jit(a.objective)
    lj, tj = jitted(traj)
    assert float(lj) == pytest.approx(float(la), rel=1e-5)  # XLA may fuse differently
    assert {k: pytest.approx(float(v), rel=1e-5, abs=1e-7) for k, v in ta.items()} == {
        k: float(v) for k, v in tj.items()}
    jitted(_moving_traj(seed=3))
    assert jitted._cache_size() == 1  # no retrace for new values of the same shapes


def test_objective_rejects_a_trajectory_of_another_scene():
    st = dsl.compile_program(PROGRAM, SCENE, GOAL).stages[0]
    with pytest.raises(ValueError, match=r"expected \(T\+1, 6, 3\)"):
        st.objective(_traj(np.zeros((2, 5, 3)), np.zeros((2, 6))))


def test_objective_and_score_reject_another_tools_poses():
    """A gripper's 7-coordinate poses given to a knife's stage (6) would be read as the
    knife's, the width as nothing; a 5-wide one would index past its end, which JAX clamps
    without a word. Both are refused, naming the tool and its pose width."""
    st = dsl.compile_program(PROGRAM, SCENE, GOAL).stages[0]
    assert st.tool == "knife"
    x = np.broadcast_to(SCENE.positions(), (2, 6, 3))
    for width in (5, 7):
        with pytest.raises(ValueError, match=r"expected \(2, 6\): 6 pose coordinates of the "
                                             r"stage's tool 'knife'"):
            st.objective(_traj(x, np.zeros((2, width))))
        with pytest.raises(ValueError, match=r"expected \(6,\) for the stage's tool 'knife'"):
            st.sample.score_fn(jnp.asarray(SCENE.positions()), jnp.zeros(width))
    loss, _ = st.objective(_traj(x, np.zeros((2, 6))))  # the right width still works
    assert np.isfinite(float(loss))


# ----- sample specs ----------------------------------------------------------------------------
def test_sample_constraints_and_score():
    text = ("stage(sample('knife', touch('b'), vertical(), roll() < 0.1, lt(yaw(), 0.2), "
            "l2(com('knife'), com('a')), gt(y('knife'), y(max(pcd('all'))))), "
            "optimize(require(away())))")
    spec = dsl.compile_program(text, SCENE, GOAL).stages[0].sample
    assert spec.tool == "knife"
    kinds = [(c.kind, c.value, c.axis) for c in spec.constraints]
    assert kinds == [("touch", None, None), ("vertical", None, None), ("fix_roll", 0.0, 0),
                     ("fix_yaw", 0.0, 2), ("set_center", None, 0), ("set_center", None, 2)]
    np.testing.assert_array_equal(spec.constraints[0].mask, [False] * 4 + [True] * 2)
    np.testing.assert_array_equal(spec.constraints[4].mask, [True] * 4 + [False] * 2)
    np.testing.assert_array_equal(spec.constraints[5].mask, spec.constraints[4].mask)
    assert spec.score_terms == ("touch", "vertical", "lt", "lt", "l2", "gt")
    x0 = jnp.asarray(SCENE.positions())
    q = jnp.asarray(KNIFE_Q)
    want = (0.5 * 0.02  # touch('b') as in test_function_values
            + 0.0 + 0.0 + 0.0  # upright, no roll or yaw
            + math.sqrt(0.35**2 + 0.1**2 + 0.3**2)  # knife (0.55, 0.1, 0.5) to com(a)
            + (0.3 - 0.1))  # gt(0.1, 0.3): the knife is 0.2 below the top of everything
    assert float(spec.score_fn(x0, q)) == pytest.approx(want, rel=1e-5)
    assert float(jax.jit(spec.score_fn)(x0, q)) == pytest.approx(want, rel=1e-5)


def test_an_angle_lower_bound_in_sample_turns_the_tool():
    text = "stage(sample('knife', above('a'), pitch() > 1.4), optimize(require(away())))"
    spec = dsl.compile_program(text, SCENE, GOAL).stages[0].sample
    kinds = [(c.kind, c.value, c.axis) for c in spec.constraints]
    assert kinds == [("above", None, None), ("turn", pytest.approx(1.4), 1)]
    x0 = jnp.asarray(SCENE.positions())
    # The score is the hinge relu(1.4 - |pitch|): 1.4 at rest, 0 once turned by 1.5 either way.
    q = jnp.asarray(KNIFE_Q)
    assert spec.score_terms == ("gt",)
    assert float(spec.score_fn(x0, q)) == pytest.approx(1.4, rel=1e-6)
    assert float(spec.score_fn(x0, q.at[4].set(1.5))) == 0.0
    assert float(spec.score_fn(x0, q.at[4].set(-1.5))) == 0.0


def test_sample_without_conditions_scores_zero():
    spec = dsl.compile_program("stage(sample('board'), optimize(require(away())))", SCENE,
                               GOAL).stages[0].sample
    assert spec.constraints == () and spec.score_terms == ()
    assert float(spec.score_fn(jnp.asarray(SCENE.positions()), jnp.zeros(6))) == 0.0


def test_compile_stage_recompiles_from_a_later_state():
    text = ("stage(sample('gripper', grasp(leftpart('a'))), optimize(require(away())))\n"
            "stage(sample('gripper', grasp(leftpart('a'))), optimize(keep(fix_place('a'))))")
    prog = dsl.compile_program(text, SCENE, GOAL, n_stage=2)
    moved = SCENE.positions().copy()
    moved[0, 0], moved[1, 0] = 0.5, 0.0  # x of a: 0.5 0.0 0.1 0.3, centroid 0.225
    later = dsl.compile_stage(prog.checked, 1, SCENE.with_positions(moved), GOAL)
    np.testing.assert_array_equal(prog.stages[1].sample.constraints[0].mask,
                                  [True, False, True, False, False, False])
    np.testing.assert_array_equal(later.sample.constraints[0].mask,
                                  [False, True, True, False, False, False])
    with pytest.raises(dsl.DSLError) as info:
        dsl.compile_program(text, SCENE, GOAL, n_stage=1)
    assert info.value.kind == "structure" and "found 2 stage(s)" in info.value.message


def test_goal_needs_the_goal_scene():
    with pytest.raises(dsl.DSLError) as info:
        dsl.compile_program("stage(sample('knife'), optimize(require(similar('a', goal('a')))))",
                            SCENE, None)
    assert info.value.kind == "structure" and "goal_scene" in info.value.message


def test_tools_all_compile():
    for tool in ("gripper", "knife", "board", "rolling pin", "pusher", "double pushers"):
        st = dsl.compile_program(f"stage(sample('{tool}', touch('a')), optimize(keep(touch('a')),"
                                 " keep(vertical()), keep(yaw() < 0.1)))", SCENE, GOAL).stages[0]
        spec = get_tool(st.tool)
        q = np.broadcast_to(np.asarray(spec.default_pose, np.float32), (3, spec.pose_dim))
        loss, _ = st.objective(_traj([SCENE.positions()] * 3, q))
        assert np.isfinite(float(loss)), tool


def test_feasible_is_the_hard_no_break_test_at_the_terms_last_frame():
    rng = np.random.default_rng(0)
    rope = (np.array([0.5, 0.05, 0.5]) + np.stack([np.linspace(-0.1, 0.1, 24),
            rng.uniform(-0.005, 0.005, 24), rng.uniform(-0.005, 0.005, 24)], 1)).astype(np.float32)
    sc = Scene([SceneObject("rope", "blue", "rope", "dough", rope)])
    q = KNIFE_Q
    torn = rope.copy()
    torn[12:] += np.array([0.1, 0.0, 0.0], np.float32)  # a 0.1 gap: more than 2 x 0.029
    stretched = rope.copy()
    stretched[12:] += np.array([0.02, 0.0, 0.0], np.float32)  # penalised, but no tear
    whole = "stage(sample('knife'), optimize(keep(no_break('rope'))))"
    st = dsl.compile_program(whole, sc, sc).stages[0]
    assert bool(st.feasible(_traj([rope, rope, rope], [q] * 3)))
    assert not bool(st.feasible(_traj([rope, rope, torn], [q] * 3)))
    assert bool(st.feasible(_traj([rope, rope, stretched], [q] * 3)))
    assert float(st.objective(_traj([rope, rope, stretched], [q] * 3))[0]) > 0
    # keep(..., end=0.5) of 5 frames sees frames [0, 2): it is tested at frame 1, and a
    # tear after it is not its concern
    early = "stage(sample('knife'), optimize(keep(no_break('rope'), end=0.5)))"
    st = dsl.compile_program(early, sc, sc).stages[0]
    assert bool(st.feasible(_traj([rope, rope, torn, torn, torn], [q] * 5)))
    assert not bool(st.feasible(_traj([rope, torn, torn, torn, torn], [q] * 5)))
    # no no_break: nothing to keep, no test
    assert dsl.compile_program("stage(sample('knife'), optimize(require(similar('rope', "
                               "goal('rope')))))", sc, sc).stages[0].feasible is None


@pytest.mark.parametrize("width", [0.05, 0.5])
def test_rounded_hinges_are_huber_and_still_zero_where_a_comparison_holds(width):
    from jaxvl.dsl.compiler import huber_hinge

    cfg = dsl.CompileConfig(hinge_width=width)
    # z = x(com(a)) - c for lt(x(com(a)), c): x(com(a)) = 0.2 (module docstring). By hand,
    # h_w(z) = z^2 / 2w below w, z - w/2 above, 0 for z <= 0, for a z on each side.
    for c, z in [(0.1, 0.1), (0.19, 0.01), (0.2, 0.0), (0.3, -0.1)]:
        h = 0.0 if z <= 0 else (z * z / (2 * width) if z < width else z - width / 2)
        assert value(f"lt(x(com('a')), {c})", config=cfg) == pytest.approx(h, rel=RTOL, abs=1e-7)
        # gt is the same hinge of the other difference
        assert value(f"gt({c}, x(com('a')))", config=cfg) == pytest.approx(h, rel=RTOL, abs=1e-7)
    # Width 0 is the relu, and with a width the value never leaves relu by more than w/2.
    assert value("lt(x(com('a')), 0.1)") == pytest.approx(0.1, rel=RTOL)
    z = jnp.linspace(-1.0, 1.0, 2001)
    gap = jax.nn.relu(z) - huber_hinge(z, width)
    assert float(jnp.min(gap)) >= 0.0 and float(jnp.max(gap)) <= width / 2 + 1e-7
    # Its derivative is min(relu(z) / w, 1), continuous at 0 and at w where relu's jumps
    # from 0 to 1; the adjoint is checked against central differences away from the two
    # joints (float32 values of order 1: rounding 6e-8 over 2 eps = 2e-3 gives 6e-5; the
    # quadratic part's second-order error is 0 for a central difference).
    g = jax.vmap(jax.grad(lambda t: huber_hinge(t, width)))(z)
    assert np.allclose(g, np.minimum(np.maximum(np.asarray(z), 0) / width, 1.0), atol=1e-6)
    pts = jnp.asarray([-0.3, 0.3 * width, 0.7 * width, width + 0.2], jnp.float32)
    check_grads(lambda t: huber_hinge(t, width), (pts,), order=1, modes=("rev",), eps=1e-3,
                atol=1e-3, rtol=1e-3)


def test_a_negative_or_nan_hinge_width_is_refused():
    for bad in (-0.01, float("nan")):
        with pytest.raises(ValueError, match="hinge_width"):
            value("lt(x(com('a')), 0.1)", config=dsl.CompileConfig(hinge_width=bad))
