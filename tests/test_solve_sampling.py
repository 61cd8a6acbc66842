"""Tool-pose sampling: constraints narrow the box, the score is vmapped, results are feasible."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxvl.sim import get_tool, tool_sdf
from jaxvl.solve.sampling import approach_path, make_score_fn, pose_box, sample_pose


@dataclasses.dataclass
class Constraint:  # the fields of jaxvl.dsl's PoseConstraint that the sampler reads
    kind: str
    mask: np.ndarray | None = None
    value: float | None = None
    axis: int | None = None


@dataclasses.dataclass
class Spec:
    tool: str
    constraints: tuple
    score_fn: object = None


def cube(centre, half=0.05, n=8):
    g = np.linspace(-half, half, n, dtype=np.float32)
    pts = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    return pts + np.asarray(centre, np.float32)


X = cube((0.5, 0.1, 0.5))
ALL = np.ones(len(X), bool)


def test_grasp_centres_the_gripper_and_is_collision_free():
    spec = get_tool("gripper")
    r = sample_pose(spec, Spec("gripper", (Constraint("grasp", ALL),)), X, jax.random.PRNGKey(0))
    assert r.collision_free and r.min_sdf >= 0.005
    # grasp narrows x, z to within 15 % of the object's size around its centre
    assert abs(r.q[0] - 0.5) <= 0.15 * 0.1 + 1e-6 and abs(r.q[2] - 0.5) <= 0.15 * 0.1 + 1e-6
    d = np.asarray(tool_sdf(spec, jnp.asarray(r.q), jnp.asarray(X))).min(axis=1)
    # Both fingers outside the cube and pulled in by the soft score to the clearance the
    # sampler keeps (0.005-0.006 from it here). The pose box lets a finger be up to 0.045
    # away (half the gap's 0.05 range plus 0.015 off centre), so 0.012 is the pull's doing.
    assert np.all(d > 0) and np.all(d < 0.012)


def test_above_puts_the_tool_over_the_top():
    spec = get_tool("board")
    r = sample_pose(spec, Spec("board", (Constraint("above", ALL),)), X, jax.random.PRNGKey(1))
    top = X[:, 1].max()
    assert r.collision_free
    assert r.q[1] - 0.03 > top  # board half height 0.03 (preset): its bottom above the cube
    # The box itself starts there (collision-free alone would also hold for a pose whose
    # bottom dips beside the cube, or that sits lower but off to the side).
    box = pose_box(spec, (Constraint("above", ALL),), X)
    assert box.lo[1] >= top + spec.bodies[0].size[1] - 1e-6


def test_fixed_angles_and_set_center():
    spec = get_tool("knife")
    cons = (Constraint("fix_yaw", value=0.3), Constraint("set_center", ALL, axis=0))
    box = pose_box(spec, cons, X)
    assert box.lo[5] == box.hi[5] == pytest.approx(0.3)
    assert box.lo[0] == box.hi[0] == pytest.approx(0.5, abs=1e-6)


def test_turn_opens_the_angle_and_the_sample_is_turned():
    # "turn the knife so the blade runs left to right": pitch (about the vertical y) >= 1.4.
    spec = get_tool("knife")
    cons = (Constraint("above", ALL), Constraint("turn", value=1.4, axis=1))
    box = pose_box(spec, cons, X)
    assert box.lo[4] == pytest.approx(1.4) and box.hi[4] == pytest.approx(np.pi / 2)
    assert box.lo[3] == box.hi[3] == 0.0 and box.lo[5] == box.hi[5] == 0.0  # others at rest
    r = sample_pose(spec, Spec("knife", cons), X, jax.random.PRNGKey(2))
    assert r.collision_free and 1.4 <= r.q[4] <= np.pi / 2 + 1e-6


def test_unknown_constraint_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown to the sampler"):
        pose_box(get_tool("knife"), (Constraint("levitate"),), X)
    with pytest.raises(ValueError, match="empty set"):
        pose_box(get_tool("knife"), (Constraint("grasp", np.zeros(len(X), bool)),), X)


def test_vmapped_scores_equal_a_loop():
    spec = get_tool("gripper")
    score = make_score_fn(spec, Spec("gripper", (Constraint("grasp", ALL),)), jnp.asarray(X), 0.005)
    cand = jnp.asarray(np.random.default_rng(0).uniform(0.1, 0.9, (7, 7)), jnp.float32)
    batched = np.asarray(jax.vmap(score)(cand)[0])
    looped = np.array([float(score(c)[0]) for c in cand])
    np.testing.assert_allclose(batched, looped, rtol=1e-6)  # same float32 ops either way


def test_double_pushers_face_each_other_around_the_object():
    spec = get_tool("double_pushers")
    r = sample_pose(spec, Spec("double_pushers", (Constraint("grasp", ALL),)), X,
                    jax.random.PRNGKey(2))
    assert r.q.shape == (12,) and r.collision_free
    mid = 0.5 * (r.q[0:3] + r.q[6:9])
    assert np.linalg.norm(mid[[0, 2]] - 0.5) < 0.03  # centred on the cube in x, z


def test_approach_path_lifts_over_the_object():
    spec = get_tool("pusher")
    q_from = np.array([0.25, 0.1, 0.5, 0, 0, 0], np.float32)
    q_to = np.array([0.75, 0.1, 0.5, 0, 0, 0], np.float32)
    way, ok = approach_path(spec, q_from, q_to, X)
    assert ok
    assert len(way) == 4 and way[1][1] > X[:, 1].max() + 0.06  # lifted above the cube


def test_without_a_previous_pose_the_tool_comes_down_from_above_its_target():
    """The first stage's tool, or one that takes over from another tool, has no pose of
    its own to start from: it descends from a safe height onto its target, and a descent
    through the cube is reported."""
    spec = get_tool("pusher")
    q_to = np.array([0.75, 0.1, 0.5, 0, 0, 0], np.float32)
    way, ok = approach_path(spec, None, q_to, X)
    assert ok and len(way) == 2
    np.testing.assert_array_equal(way[1], q_to)
    assert way[0][1] > X[:, 1].max() + 0.06 and np.array_equal(way[0][[0, 2, 3, 4, 5]],
                                                                 q_to[[0, 2, 3, 4, 5]])
    below = np.array([0.5, X[:, 1].min() + 0.01, 0.5, 0, 0, 0], np.float32)  # in the cube
    assert not approach_path(spec, None, below, X)[1]
    # another tool's 12-entry pose is not a start either
    assert len(approach_path(spec, np.zeros(12, np.float32), q_to, X)[0]) == 2


def test_a_tool_that_was_pressing_lifts_out_straight_and_turns_up_high():
    """A tool leaves the particles it was working in (a tilted knife in its cut): the
    lift, which starts in them by design, is not held against it, and the tool keeps its
    angles until it is up, clear of the cube at any angle; the travel and descent are
    checked."""
    spec = get_tool("knife")
    q_from = np.array([0.5, X[:, 1].max() - 0.02, 0.5, 1.0, 0.5, 0.3], np.float32)  # in it
    q_to = np.array([0.8, 0.15, 0.5, 0, 1.47, 0], np.float32)
    assert float(jnp.min(tool_sdf(spec, jnp.asarray(q_from), jnp.asarray(X)))) < 0
    way, ok = approach_path(spec, q_from, q_to, X)
    assert ok and len(way) == 4
    np.testing.assert_array_equal(way[1][3:], q_from[3:])  # turned only once up there
    d_up = float(jnp.min(tool_sdf(spec, jnp.asarray(way[1]), jnp.asarray(X))))
    assert d_up > 0.03  # the tilted blade is clear of the cube at the top of the lift
    # the same travel onto a pose inside the cube is a collision
    assert not approach_path(spec, q_from, np.array([0.5, 0.1, 0.5, 0, 0, 0], np.float32), X)[1]


def test_refinement_never_worsens_the_score():
    spec = get_tool("gripper")
    sspec = Spec("gripper", (Constraint("grasp", ALL),))
    key = jax.random.PRNGKey(3)
    plain = sample_pose(spec, sspec, X, key, n=32)
    refined = sample_pose(spec, sspec, X, key, n=32, refine_steps=5)
    assert refined.score <= plain.score + 1e-6  # a step is only taken when it improves
    assert refined.collision_free == plain.collision_free or refined.collision_free


def test_without_named_objects_the_sampler_approaches_the_touched_object():
    # Two cubes; the spec names none, the objective touches the right one.
    far = cube((0.25, 0.1, 0.5))
    near = cube((0.7, 0.1, 0.5))
    x = np.concatenate([far, near])
    target = np.r_[np.zeros(len(far), bool), np.ones(len(near), bool)]
    spec = get_tool("pusher")
    r = sample_pose(spec, Spec("pusher", ()), x, jax.random.PRNGKey(4), target_mask=target)
    d = np.asarray(tool_sdf(spec, jnp.asarray(r.q), jnp.asarray(x)))[0]
    assert r.collision_free
    assert d[target].min() < d[~target].min()  # closer to the touched cube
    assert d[target].min() < 0.02  # and right next to it


def _block(lo, hi, step=0.01):
    axes = [np.arange(a, b + 1e-6, step, dtype=np.float32) for a, b in zip(lo, hi)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


@pytest.mark.parametrize("case", ["rope_end", "front_strip"])
def test_grasp_of_an_attached_part_falls_back_to_the_other_closing_axis(case):
    # The first guess closes the fingers across the part's thinner side. For a part that
    # is attached on that side it puts a finger inside the object, as in wind_post (the
    # rope's right end: as wide as long, so along x, into the rope) and deform_pinch (the
    # block's front strip: thin in z, so along z, into the block). The sampler must then
    # close along the other axis and find a collision-free grasp.
    if case == "rope_end":  # a rope along x, 2 cm thick; its last 3.6 cm are the part
        x = _block((0.25, 0.10, 0.38), (0.67, 0.14, 0.42))
        part = x[:, 0] >= 0.634
        want = "z"
    else:  # a 12 x 6 x 28 cm block; its front 3 cm are the part
        x = _block((0.44, 0.10, 0.36), (0.56, 0.16, 0.64))
        part = x[:, 2] <= 0.39
        want = "x"
    spec = get_tool("gripper")
    from jaxvl.solve.sampling import grasp_axes

    cons = (Constraint("grasp", part),)
    assert grasp_axes(spec, cons, x)[1] == want  # the guess is the other one, and fails
    first = pose_box(spec, cons, x)
    u = np.random.default_rng(0).uniform(size=(200, first.lo.size))
    d0 = [float(jnp.min(tool_sdf(spec, jnp.asarray(first.lo + (first.hi - first.lo) * ui,
                                                        jnp.float32), jnp.asarray(x))))
          for ui in u[:20]]
    assert max(d0) < 0.0  # the first axis really collides
    r = sample_pose(spec, Spec("gripper", cons), x, jax.random.PRNGKey(0))
    assert r.grasp_axis == want and r.collision_free and r.min_sdf >= 0.005
    assert r.n_candidates == 2000  # both axes were drawn
    # and the fingers straddle the part: centred on it along the closing axis (within the
    # grasp box's 15 % of the part's size), their inner faces wider apart than the part
    i = "xyz".index(want)
    lo, hi = x[part].min(0), x[part].max(0)
    assert abs(r.q[i] - 0.5 * (lo[i] + hi[i])) <= 0.15 * (hi[i] - lo[i]) + 1e-6
    finger = 2 * spec.bodies[0].size[0]
    assert r.q[6] - finger > hi[i] - lo[i]


def test_a_grasp_feasible_on_the_first_axis_draws_only_that_axis():
    r = sample_pose(get_tool("gripper"), Spec("gripper", (Constraint("grasp", ALL),)), X,
                    jax.random.PRNGKey(0))
    assert r.collision_free and r.n_candidates == 1000 and r.grasp_axis == "x"


@pytest.mark.parametrize("turned", [False, True])
def test_double_pushers_grasp_takes_the_closing_axis_from_an_explicit_pitch(turned):
    # fold_wrap_rope says "on the left and right of the mat" (pitch() < 0.1) and
    # fold_wrap_core "in front of and behind" (pitch() > 1.4). The program's angle, not
    # the thin-side guess, must decide the axis, and the gap must span the part along it.
    x = _block((0.32, 0.10, 0.43), (0.68, 0.13, 0.57))  # a mat, long along x
    spec = get_tool("double_pushers")
    from jaxvl.solve.sampling import grasp_axes

    pitch = (Constraint("turn", value=1.4, axis=1) if turned else Constraint("fix_pitch", value=0.0))
    cons = (Constraint("grasp", np.ones(len(x), bool)), pitch)
    want = "z" if turned else "x"
    assert grasp_axes(spec, cons, x) == [want]
    r = sample_pose(spec, Spec("double_pushers", cons), x, jax.random.PRNGKey(0))
    assert r.collision_free and r.grasp_axis == want and r.n_candidates == 1000
    k = "xyz".index(want)
    lo, hi = x.min(0), x.max(0)
    a, b = sorted([r.q[k], r.q[6 + k]])  # the two plates' centres along the closing axis
    assert a < lo[k] and b > hi[k]  # one on each side of the mat
    # ...and close to it: within the grasp's 1-6 cm of slack plus a plate's half thickness
    assert lo[k] - a < 0.06 + 0.02 and b - hi[k] < 0.06 + 0.02


def test_a_drawn_gripper_gap_never_starts_below_the_fingers_stop():
    """The gap is drawn from [0.02, 0.3], but the fingers touch at min_gap (0.06): a draw
    below it started them inside each other, and the first step opened them by up to
    0.04 at once. It starts at the stop; a gap at or above it is kept to the bit."""
    from jaxvl.solve.sampling import params_to_pose
    from jaxvl.solve.stage import random_pose, stream_key

    spec = get_tool("gripper")
    assert spec.min_gap == pytest.approx(0.06)
    p = jnp.asarray(spec.default_pose, jnp.float32)
    assert float(params_to_pose(spec, p.at[6].set(0.03))[6]) == pytest.approx(spec.min_gap)
    kept = params_to_pose(spec, p.at[6].set(0.0725))
    assert np.array_equal(np.asarray(kept), np.asarray(p.at[6].set(0.0725)))
    box = pose_box(spec, (), X)
    assert box.lo[6] < spec.min_gap  # draws below the stop do happen
    for k in range(6):  # a few streams, as "- Sample" draws them
        q, _ = random_pose(spec, X, stream_key(0, f"t{k}/stage 0"), n=64)
        assert q[6] >= np.float32(spec.min_gap)


def test_a_score_that_pays_for_going_in_never_buys_a_collision():
    """Collision-free is a hard rule of the sampler (ANCHORS.md), not one more soft term:
    a program's score that rewards depth (500 per unit of SDF, five times the depth
    penalty's slope) must still get a pose outside the particles by the clearance, where
    a penalty of 100 x depth alone would sell it a pose just inside."""
    spec = get_tool("pusher")

    def deeper_is_better(x0, q):
        return 500.0 * jnp.min(tool_sdf(spec, q, x0))

    cons = (Constraint("set_center", ALL, axis=0), Constraint("set_center", ALL, axis=2))
    r = sample_pose(spec, Spec("pusher", cons, deeper_is_better), X, jax.random.PRNGKey(3),
                    n=2000)
    assert r.collision_free and r.min_sdf >= 0.005
    # ... and the draw did offer poses just inside: the score pulled the pick to the edge
    assert r.min_sdf < 0.02
