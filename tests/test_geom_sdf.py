"""SDFs against trimesh's signed distance on meshes of the same primitives.

Tolerance from tessellation: every mesh here is inscribed in its primitive (its vertices
lie on the true surface, its flat faces cut slightly inside). The signed distance is
1-Lipschitz in the surface (|sdf_A(p) - sdf_B(p)| <= Hausdorff(dA, dB)), and the
Hausdorff distance between an inscribed mesh and the surface is the deepest sag of a face
below the surface. We measure that sag on the mesh itself (true SDF at face centroids and
edge midpoints, where flat faces are deepest) and allow 1.25x it (centroids and midpoints
slightly under-sample the deepest point of a face) plus 1e-6 for trimesh's float
arithmetic. The box mesh is exact, so it gets 1e-6 alone.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from jax.test_util import check_grads
from scipy.spatial.transform import Rotation

from jaxvl.geom import (
    euler_to_matrix,
    safe_norm,
    sdf_box,
    sdf_capsule,
    sdf_cylinder,
    sdf_difference,
    sdf_in_frame,
    sdf_intersection,
    sdf_rounded_box,
    sdf_smooth_union,
    sdf_sphere,
    sdf_union,
)

N_POINTS = 2000
# z-axis meshes (trimesh's convention) -> our y-axis primitives
Z_TO_Y = trimesh.transformations.rotation_matrix(-np.pi / 2, [1, 0, 0])


def _rounded_box_mesh(half, r):
    """Convex hull of spheres at the corners of the inner box: exactly a rounded box."""
    ball = trimesh.creation.icosphere(subdivisions=3, radius=r)
    corners = np.array(np.meshgrid(*[[-1, 1]] * 3)).reshape(3, -1).T * (np.asarray(half) - r)
    return trimesh.convex.convex_hull(np.concatenate([ball.vertices + c for c in corners]))


CASES = {
    "box": (lambda p: sdf_box(p, jnp.array([0.1, 0.05, 0.15])),
            lambda: trimesh.creation.box(extents=(0.2, 0.1, 0.3))),
    "sphere": (lambda p: sdf_sphere(p, 0.1),
               lambda: trimesh.creation.icosphere(subdivisions=3, radius=0.1)),
    "capsule": (lambda p: sdf_capsule(p, 0.04, 0.08),
                lambda: trimesh.creation.capsule(height=0.16, radius=0.04, count=[32, 32])
                .apply_transform(Z_TO_Y)),
    "cylinder": (lambda p: sdf_cylinder(p, 0.05, 0.1),
                 lambda: trimesh.creation.cylinder(radius=0.05, height=0.2, sections=96)
                 .apply_transform(Z_TO_Y)),
    "rounded_box": (lambda p: sdf_rounded_box(p, jnp.array([0.1, 0.06, 0.12]), 0.03),
                    lambda: _rounded_box_mesh([0.1, 0.06, 0.12], 0.03)),
}


def _tessellation_error(sdf, mesh):
    tri = mesh.vertices[mesh.faces]
    probes = np.concatenate([tri.mean(1), 0.5 * (tri + np.roll(tri, 1, axis=1)).reshape(-1, 3)])
    return float(np.max(np.abs(np.asarray(jax.vmap(sdf)(jnp.asarray(probes))))))


@pytest.mark.parametrize("name", sorted(CASES))
def test_matches_trimesh(name):
    with jax.enable_x64(True):
        sdf, make_mesh = CASES[name]
        mesh = make_mesh()
        assert mesh.is_watertight
        rng = np.random.default_rng(0)
        # half the points around the primitive, half close in, so many fall inside
        pts = rng.uniform(-0.2, 0.2, (N_POINTS, 3)) * np.repeat([[1.0], [0.4]], N_POINTS // 2, 0)
        ours = np.asarray(jax.jit(jax.vmap(sdf))(jnp.asarray(pts)))
        ref = -trimesh.proximity.signed_distance(mesh, pts)  # trimesh: positive inside
        tol = 1e-6 if name == "box" else 1.25 * _tessellation_error(sdf, mesh) + 1e-6
        assert tol < 2e-3  # the meshes are fine enough for the check to mean something
        err = np.abs(ours - ref)
        assert err.max() < tol, (name, err.max(), tol)
        assert 0.1 < np.mean(ours < 0) < 0.9  # the sample has points inside and outside


@pytest.mark.parametrize("name", sorted(CASES))
def test_gradient_is_unit_normal_and_finite(name):
    sdf = CASES[name][0]
    rng = np.random.default_rng(1)
    pts = jnp.asarray(rng.uniform(-0.2, 0.2, (500, 3)), jnp.float32)
    g = jax.jit(jax.vmap(jax.grad(sdf)))(pts)
    assert np.all(np.isfinite(g))
    # |grad| = 1 except on the measure-zero medial axis; random points miss it
    np.testing.assert_allclose(np.linalg.norm(g, axis=1), 1.0, atol=1e-4)  # float32 round-off
    # finite at the centre (on the medial axis), 0 for the sphere by the safe norm
    g0 = jax.grad(sdf)(jnp.zeros(3))
    assert np.all(np.isfinite(g0))


def test_check_grads_float64():
    with jax.enable_x64(True):
        p = jnp.array([0.13, -0.07, 0.05])
        for sdf, _ in CASES.values():
            # smooth at this generic point; FD step 1e-6: truncation ~h^2 / r^2 ~ 1e-9 for
            # radii >= 0.03 (the default 1e-4 step gives ~1e-5), rounding ~1e-16 / h = 1e-10
            check_grads(sdf, (p,), order=1, modes=("rev", "fwd"), atol=1e-6, rtol=1e-6, eps=1e-6)


def test_safe_norm_gradient_at_zero():
    assert float(safe_norm(jnp.zeros(3))) == 0.0
    np.testing.assert_array_equal(jax.grad(safe_norm)(jnp.zeros(3)), np.zeros(3))


def test_euler_matches_scipy_and_frame_transform():
    with jax.enable_x64(True):
        rng = np.random.default_rng(2)
        for _ in range(5):
            rpy = rng.uniform(-np.pi, np.pi, 3)
            # scipy lowercase 'xyz' = extrinsic X then Y then Z: R = Rz @ Ry @ Rx
            np.testing.assert_allclose(
                euler_to_matrix(jnp.asarray(rpy)),
                Rotation.from_euler("xyz", rpy).as_matrix(), atol=1e-12,
            )
        # a posed box against the same mesh posed the same way
        rpy, pos, half = np.array([0.3, -0.5, 1.1]), np.array([0.5, 0.4, 0.6]), np.array(
            [0.1, 0.03, 0.06]
        )
        rot = np.asarray(euler_to_matrix(jnp.asarray(rpy)))
        tf = np.eye(4)
        tf[:3, :3], tf[:3, 3] = rot, pos
        mesh = trimesh.creation.box(extents=2 * half, transform=tf)
        pts = rng.uniform(0.3, 0.7, (500, 3))
        ours = jax.vmap(lambda q: sdf_in_frame(sdf_box, q, pos, rot, half))(jnp.asarray(pts))
        np.testing.assert_allclose(ours, -trimesh.proximity.signed_distance(mesh, pts),
                                   atol=1e-6)  # exact mesh, float64


def test_cylinder_radius_and_half_height_not_swapped():
    r, h = 0.02, 0.3
    assert abs(float(sdf_cylinder(jnp.array([0.05, 0.0, 0.0]), r, h)) - 0.03) < 1e-6
    assert abs(float(sdf_cylinder(jnp.array([0.0, 0.4, 0.0]), r, h)) - 0.1) < 1e-6


def test_csg_combinators():
    rng = np.random.default_rng(3)
    pts = jnp.asarray(rng.uniform(-0.2, 0.2, (200, 3)), jnp.float32)
    d1 = jax.vmap(lambda p: sdf_sphere(p, 0.1))(pts)
    d2 = jax.vmap(lambda p: sdf_box(p, jnp.array([0.05, 0.15, 0.05])))(pts)
    np.testing.assert_array_equal(sdf_union(d1, d2), np.minimum(d1, d2))
    np.testing.assert_array_equal(sdf_intersection(d1, d2), np.maximum(d1, d2))
    np.testing.assert_array_equal(sdf_difference(d1, d2), np.maximum(d1, -d2))
    su = sdf_smooth_union(d1, d2, 0.02)
    assert np.all(su <= np.minimum(d1, d2) + 1e-7)  # smooth min lies below the min
    far = np.abs(d1 - d2) >= 0.02
    np.testing.assert_allclose(su[far], np.minimum(d1, d2)[far], atol=1e-7)  # exact away
    # a rounded box with radius 0 is the box
    p = jnp.array([0.12, 0.01, -0.3])
    half = jnp.array([0.1, 0.05, 0.2])
    assert abs(float(sdf_rounded_box(p, half, 0.0)) - float(sdf_box(p, half))) < 1e-7
