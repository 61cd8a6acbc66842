"""Scene builders, shapes, edit operators, validity checks and descriptions."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from jaxvl import geom
from jaxvl import scene as S
from jaxvl.scene import Scene, SceneError

LOW = 1.0e5  # a low density keeps the tests fast (spacing ~0.0215)


def test_shape_sdfs_match_geom():
    """The NumPy SDFs equal jaxvl.geom's JAX SDFs (an independent implementation)."""
    rng = np.random.default_rng(0)
    p = rng.uniform(0.0, 1.0, (200, 3))
    c = np.array([0.5, 0.4, 0.45])
    rpy = np.array([0.3, -0.5, 0.8])
    rot = np.asarray(geom.euler_to_matrix(jnp.asarray(rpy)))
    np.testing.assert_allclose(S.shapes.euler_matrix(rpy), rot, atol=1e-6)  # float32 trig

    def ref(fn, *args, rot=None):
        rot = np.eye(3) if rot is None else rot
        f = jax.vmap(lambda q: geom.sdf_in_frame(fn, q, jnp.asarray(c), jnp.asarray(rot), *args))
        return np.asarray(f(jnp.asarray(p, jnp.float32)))

    # float32 reference: 1e-5 is ~100 ulp of distances of order 1
    tol = 1e-5
    np.testing.assert_allclose(S.Sphere(c, 0.2).sdf(p), ref(geom.sdf_sphere, 0.2), atol=tol)
    half = jnp.asarray([0.1, 0.05, 0.2])
    box = S.Box(c, 2 * np.asarray(half), rpy)
    np.testing.assert_allclose(box.sdf(p), ref(geom.sdf_box, half, rot=rot), atol=tol)
    cyl = S.Cylinder(c, 0.1, 0.3, axis="y")
    np.testing.assert_allclose(cyl.sdf(p), ref(geom.sdf_cylinder, 0.1, 0.15), atol=tol)
    tube = S.Tube([c - [0, 0.2, 0], c + [0, 0.2, 0]], 0.05)
    np.testing.assert_allclose(tube.sdf(p), ref(geom.sdf_capsule, 0.05, 0.2), atol=tol)


def test_axis_matrix_maps_y_to_axis():
    for axis in ("x", "y", "z", (1.0, 1.0, 0.0), (0.0, -1.0, 0.0)):
        r = S.shapes.axis_matrix(axis)
        a = np.asarray({"x": (1, 0, 0), "y": (0, 1, 0), "z": (0, 0, 1)}.get(axis, axis), float)
        np.testing.assert_allclose(r @ [0, 1, 0], a / np.linalg.norm(a), atol=1e-12)
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)  # a rotation
    with pytest.raises(ValueError, match="axis"):
        S.shapes.axis_matrix("w")


def test_builders_fill_their_shapes_at_the_density():
    b = S.box("b", (0.5, 0.3, 0.5), (0.2, 0.1, 0.2), density=LOW)
    assert b.x.dtype == np.float32 and b.shape == "box"
    assert np.all(S.Box((0.5, 0.3, 0.5), (0.2, 0.1, 0.2)).sdf(b.x) < 0)
    # lattice sampling: count within 20 % of volume x density (boundary layers are partial)
    assert abs(b.n - 0.004 * LOW) < 0.2 * 0.004 * LOW
    # jitter 0.5 moves each coordinate by at most s / 4, so lattice neighbours (s apart on
    # one axis) stay at least s / 2 apart; the median nearest neighbour is a bit below s
    from scipy.spatial import cKDTree

    s = S.spacing(LOW)
    d, _ = cKDTree(b.x).query(b.x, k=2)
    assert d[:, 1].min() >= 0.5 * s - 1e-6  # float32 positions
    assert 0.6 * s < np.median(d[:, 1]) < 1.0 * s
    sp = S.sphere("s", (0.5, 0.5, 0.5), 0.1, density=LOW)
    np.testing.assert_allclose(sp.x.mean(axis=0), (0.5, 0.5, 0.5), atol=0.01)  # symmetric lattice
    r = S.rope("r", center=(0.5, 0.2, 0.5), length=0.4, axis="x", radius=0.03, density=LOW)
    ext = np.ptp(r.x, axis=0)
    assert ext[0] > 0.4 and ext[1] < 0.06 and ext[2] < 0.06
    c = S.cylinder("c", (0.5, 0.2, 0.5), 0.05, 0.2, axis="z", density=LOW)
    assert np.ptp(c.x, axis=0)[2] > np.ptp(c.x, axis=0)[0]
    m = S.mat("m", (0.5, 0.2, 0.5), 0.3, 0.2, thickness=0.04, density=LOW)
    assert m.shape == "mat" and np.ptp(m.x[:, 1]) < 0.04
    cu = S.cube("cu", (0.5, 0.5, 0.5), 0.1, density=LOW)
    assert cu.shape == "cube"
    poly = S.rope(
        "p", [(0.2, 0.2, 0.2), (0.5, 0.2, 0.2), (0.5, 0.2, 0.5)], radius=0.02, density=LOW
    )
    assert np.all(S.Tube(((0.2, 0.2, 0.2), (0.5, 0.2, 0.2), (0.5, 0.2, 0.5)), 0.02).sdf(poly.x) < 0)


def test_builders_are_deterministic_and_seeded():
    a = S.sphere("s", (0.5, 0.5, 0.5), 0.08, density=LOW, seed=3)
    b = S.sphere("s", (0.5, 0.5, 0.5), 0.08, density=LOW, seed=3)
    c = S.sphere("s", (0.5, 0.5, 0.5), 0.08, density=LOW, seed=4)
    np.testing.assert_array_equal(a.x, b.x)
    assert a.x.shape != c.x.shape or np.any(a.x != c.x)


def test_paper_scale_density():
    assert S.DENSITY["paper"] == pytest.approx(10_000 / 0.2**3, rel=1e-12)  # 0.2**3 rounds
    assert S.resolve_density(scale="paper") == 1.25e6
    with pytest.raises(SceneError, match="scale"):
        S.resolve_density(scale="huge")
    with pytest.raises(SceneError, match="density"):
        S.box("b", (0.5, 0.5, 0.5), (0.1, 0.1, 0.1), density=-1)


def test_from_mesh_samples_inside():
    mesh = trimesh.creation.box(extents=(2.0, 1.0, 1.0))
    o = S.from_mesh("m", mesh, center=(0.5, 0.3, 0.5), size=0.2, density=LOW)
    ext = np.ptp(o.x, axis=0)
    assert ext[0] == pytest.approx(0.2, abs=0.03) and ext[1] == pytest.approx(0.1, abs=0.03)
    # the same box built directly has (almost) the same particle count
    b = S.box("b", (0.5, 0.3, 0.5), (0.2, 0.1, 0.1), density=LOW)
    assert abs(o.n - b.n) <= 0.1 * b.n
    torus = trimesh.creation.torus(major_radius=1.0, minor_radius=0.3)
    t = S.from_mesh("t", torus, center=(0.5, 0.5, 0.5), size=0.3, density=LOW)
    # the hole in the middle stays empty
    assert np.min(np.linalg.norm(t.x[:, :2] - 0.5, axis=1)) > 0.05
    broken = trimesh.Trimesh(mesh.vertices, mesh.faces[:-2])
    with pytest.raises(SceneError, match="watertight"):
        S.from_mesh("x", broken, density=LOW)


def test_builder_errors():
    with pytest.raises(SceneError, match="too small"):
        S.sphere("tiny", (0.5, 0.5, 0.5), 1e-4, density=LOW)
    with pytest.raises(SceneError, match="colour"):
        S.sphere("s", (0.5, 0.5, 0.5), 0.1, color="mauve", density=LOW)
    with pytest.raises(SceneError, match="material"):
        S.sphere("s", (0.5, 0.5, 0.5), 0.1, material="jelly", density=LOW)
    with pytest.raises(SceneError, match="points or center"):
        S.rope("r", density=LOW)
    with pytest.raises(SceneError, match="rope 'r': length must be > 0, got -0.4"):
        S.rope("r", center=(0.5, 0.2, 0.5), length=-0.4, density=LOW)
    with pytest.raises(SceneError, match="radius"):
        S.sphere("s", (0.5, 0.5, 0.5), -0.1, density=LOW)


def _scene():
    a = S.box("dough", (0.5, 0.15, 0.5), (0.2, 0.08, 0.2), density=LOW)
    b = S.sphere("ball", (0.25, 0.15, 0.3), 0.05, color="blue", density=LOW)
    return Scene([a, b])


def test_move_rotate_scale_are_pure():
    sc = _scene()
    x0 = sc.positions().copy()
    moved = S.move(sc, (0.1, 0.0, 0.0), name="ball")
    np.testing.assert_array_equal(sc.positions(), x0)  # input untouched
    np.testing.assert_allclose(moved.object("ball").x, sc.object("ball").x + [0.1, 0, 0], atol=1e-7)
    np.testing.assert_array_equal(moved.object("dough").x, sc.object("dough").x)
    whole = S.move(sc, (0.0, 0.1, 0.0))
    np.testing.assert_allclose(whole.positions(), x0 + [0, 0.1, 0], atol=1e-7)
    rot = S.rotate(sc, (0.0, np.pi / 2, 0.0), name="dough")
    d0, d1 = sc.object("dough").x, rot.object("dough").x
    np.testing.assert_allclose(d1.mean(axis=0), d0.mean(axis=0), atol=1e-5)  # about centroid
    np.testing.assert_allclose(np.ptp(d1, axis=0), np.ptp(d0, axis=0)[[2, 1, 0]], atol=1e-5)
    about = S.rotate(sc.object("ball"), (0, 0, np.pi), about=(0.5, 0.15, 0.3))
    np.testing.assert_allclose(about.x.mean(axis=0), (0.75, 0.15, 0.3), atol=1e-3)
    big = S.scale(sc, 2.0, name="ball")
    np.testing.assert_allclose(
        np.ptp(big.object("ball").x, 0), 2 * np.ptp(sc.object("ball").x, 0), rtol=1e-5
    )
    with pytest.raises(SceneError, match="positive"):
        S.scale(sc, 0.0, name="ball")
    with pytest.raises(SceneError, match="no object named 'cup'"):
        S.move(sc, (0, 0, 0), name="cup")


def test_carve_and_draw():
    sc = _scene()
    hole = S.Sphere((0.5, 0.19, 0.5), 0.05)
    carved = S.carve(sc, hole, name="dough")
    d = carved.object("dough")
    assert d.n < sc.object("dough").n and np.all(hole.sdf(d.x) >= 0)
    with pytest.raises(SceneError, match="misses"):
        S.carve(sc, S.Sphere((0.9, 0.9, 0.9), 0.01), name="dough")
    with pytest.raises(SceneError, match="covers all"):
        S.carve(sc, S.Box((0.5, 0.5, 0.5), (1, 1, 1)), name="ball")
    with pytest.raises(SceneError, match="name="):
        S.carve(sc, hole)
    line = [(0.3, 0.5, 0.7), (0.7, 0.5, 0.7)]
    drawn = S.draw(sc, line, 0.02, name="worm", color="green", density=LOW)
    assert drawn.names == ["dough", "ball", "worm"] and drawn.object("worm").shape == "rope"
    # drawing over an existing object adds only particles outside it
    over = S.draw(sc, [(0.45, 0.15, 0.5), (0.7, 0.15, 0.5)], 0.03, name="dough", density=LOW)
    x = over.object("dough").x
    assert x.shape[0] > sc.object("dough").n
    assert S.object_spacing(x) > 0.4 * S.spacing(LOW)  # no doubled particles
    with pytest.raises(SceneError, match="color"):
        S.draw(sc, line, 0.02, name="worm", density=LOW)


def test_merge_split_rename_recolor_material():
    sc = _scene()
    merged = S.merge(sc, "dough", "ball", name="lump")
    assert merged.names == ["lump"] and merged.object("lump").n == sc.n
    a, b = S.split(sc.object("dough"), plane=((0.5, 0, 0), (1, 0, 0)), names=("l", "r"))
    assert a.n + b.n == sc.object("dough").n
    assert a.x[:, 0].max() < 0.5 <= b.x[:, 0].min()
    sp = S.split(sc, name="dough", plane=((0.5, 0, 0), (1, 0, 0)))
    assert sp.names == ["dough", "dough_2", "ball"]
    # connected components: two lumps merged into one object come apart again
    two = S.split(merged, name="lump", components=True, names=("big", "small"))
    assert two.object("big").n == sc.object("dough").n
    assert two.object("small").n == sc.object("ball").n
    with pytest.raises(SceneError, match="one connected piece"):
        S.split(sc, name="dough", components=True)
    with pytest.raises(SceneError, match="does not cut"):
        S.split(sc, name="dough", plane=((0.9, 0, 0), (1, 0, 0)))
    with pytest.raises(SceneError, match="itself"):
        S.merge(sc, "ball", "ball")
    r = S.rename(sc, "sphere", name="ball")
    assert r.names == ["dough", "sphere"]
    with pytest.raises(SceneError, match="already has"):
        S.rename(sc, "dough", name="ball")
    c = S.recolor(sc, "yellow", name="ball")
    assert c.object("ball").color == "yellow" and sc.object("ball").color == "blue"
    with pytest.raises(SceneError, match="colour"):
        S.recolor(sc, "mauve", name="ball")
    m = S.set_material(sc, "dough", name="ball", yield_stress=2.0)
    _, _, ys = m.material_arrays()
    ids = m.object_ids()
    assert np.all(ys[ids == 1] == 2.0) and np.all(ys[ids == 0] == 50.0)
    with pytest.raises(SceneError, match="material"):
        S.set_material(sc, "jelly", name="ball")


def test_domain_and_overlap_checks():
    sc = _scene()
    assert S.check_domain(sc) == [] and S.check_overlap(sc) == []
    lo, hi = S.domain_bounds()
    assert lo == pytest.approx(3 / 32) and hi == pytest.approx(29 / 32)
    low = S.move(sc, (0, -0.1, 0), name="dough")
    problems = S.check_domain(low)
    assert len(problems) == 1 and "'dough'" in problems[0] and "outside" in problems[0]
    clash = S.move(sc, (0.2, 0.0, 0.15), name="ball")
    problems = S.check_overlap(clash)
    assert len(problems) == 1 and "overlap" in problems[0]
    with pytest.raises(SceneError, match="overlap"):
        S.validate(clash, strict=True)
    merged = S.merge(clash, "dough", "ball")
    assert S.validate(merged) == []


def test_describe_is_deterministic_and_relational():
    sc = _scene()
    text = S.describe(sc)
    assert text == S.describe(_scene())
    assert "'dough': a white box of dough" in text
    assert "'ball': a blue sphere" in text
    assert "'dough' is to the right of and behind 'ball'." in text
    up = S.move(sc, (0.25, 0.2, 0.2), name="ball")
    assert S.relations(up, "ball", "dough") == ["above"]
    assert "'dough' is below 'ball'." in S.describe(up)


def test_rest_check_with_the_simulator():
    """A box on the floor stays put; the same box in the air falls (check_rest flags it)."""
    lo, _ = S.domain_bounds()
    box = S.box("dough", (0.5, 0.3, 0.5), (0.12, 0.06, 0.12), density=LOW)
    on_floor = Scene([S.move(box, (0.0, lo + 0.002 - float(box.x[:, 1].min()), 0.0))])
    assert S.check_rest(on_floor, steps=20) == []
    # 20 env steps = 0.04 s of free fall: 30 * 0.04^2 / 2 = 0.024 > dx / 2 = 0.0156
    floating = S.move(on_floor, (0.0, 0.2, 0.0))
    problems = S.check_rest(floating, steps=20)
    assert len(problems) == 1 and "'dough' is not at rest" in problems[0]
    assert S.validate(floating, rest=True, rest_steps=20) == problems
