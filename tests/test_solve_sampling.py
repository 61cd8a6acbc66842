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
    # Both fingers close to the cube (soft score pulls them in) but outside it.
    assert np.all(d > 0) and np.all(d < 0.07)


def test_above_puts_the_tool_over_the_top():
    spec = get_tool("board")
    r = sample_pose(spec, Spec("board", (Constraint("above", ALL),)), X, jax.random.PRNGKey(1))
    top = X[:, 1].max()
    assert r.collision_free
    assert r.q[1] - 0.03 > top  # board half height 0.03 (preset): its bottom above the cube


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
