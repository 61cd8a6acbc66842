"""Host-side solid shapes: signed distances in NumPy, for building and carving objects.

Each shape is a small frozen dataclass with `sdf(x) -> (n,)` (negative inside, world
units of the unit cube) and `bounds() -> (lo, hi)` (an axis-aligned box that contains
it). They mirror the JAX SDFs of `jaxvl.geom.sdf` (box, sphere, capsule, cylinder, all
with the axis of capsules and cylinders along the body's y before rotation), evaluated
on many points at once on the host; `tests/test_scene.py` checks them against
`jaxvl.geom`. Rotations are XYZ Euler angles `rpy` (roll about x, pitch about y, yaw
about z), R = Rz @ Ry @ Rx, the convention of `jaxvl.geom.euler_to_matrix`.

Shapes in this module are what the scene builders sample and what `carve` removes:
`Sphere`, `Box`, `Cylinder`, `Tube` (a capsule swept along a polyline), `HalfSpace`,
and `MeshShape` (inside test of a watertight trimesh mesh; its `sdf` is a sign only,
-1 inside and +1 outside, which is all sampling and carving need).
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np


def euler_matrix(rpy) -> np.ndarray:
    """XYZ Euler angles (3,) -> (3, 3) rotation R = Rz @ Ry @ Rx (float64)."""
    rx, ry, rz = (float(a) for a in np.asarray(rpy, np.float64).reshape(3))
    cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
    mx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    my = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    mz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return mz @ my @ mx


def axis_matrix(axis) -> np.ndarray:
    """A rotation taking the body y axis onto `axis` ("x", "y", "z" or a 3-vector)."""
    if isinstance(axis, str):
        table = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}
        if axis not in table:
            raise ValueError(f"axis {axis!r} is unknown; expected 'x', 'y', 'z' or a 3-vector")
        axis = table[axis]
    a = np.asarray(axis, np.float64).reshape(3)
    norm = np.linalg.norm(a)
    if not np.isfinite(norm) or norm < 1e-12:
        raise ValueError(f"axis {axis!r} must be a finite non-zero 3-vector")
    a = a / norm
    y = np.array([0.0, 1.0, 0.0])
    c = float(np.dot(y, a))
    if c > 1.0 - 1e-12:
        return np.eye(3)
    if c < -1.0 + 1e-12:
        return np.diag([1.0, -1.0, -1.0])  # half turn about x
    v = np.cross(y, a)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)


def _vec3(v, what: str) -> np.ndarray:
    a = np.asarray(v, np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{what} must be a finite 3-vector, got {v!r}")
    return a


def _positive(v, what: str) -> float:
    f = float(v)
    if not np.isfinite(f) or f <= 0.0:
        raise ValueError(f"{what} must be a positive number, got {v!r}")
    return f


def _points(x) -> np.ndarray:
    return np.asarray(x, np.float64).reshape(-1, 3)


def _rotated_bounds(center: np.ndarray, rot: np.ndarray, half: np.ndarray):
    ext = np.abs(rot) @ half
    return center - ext, center + ext


@dataclasses.dataclass(frozen=True)
class Sphere:
    """A ball of radius `radius` about `center`."""

    center: tuple
    radius: float

    def __post_init__(self):
        object.__setattr__(self, "center", tuple(_vec3(self.center, "sphere center")))
        object.__setattr__(self, "radius", _positive(self.radius, "sphere radius"))

    def sdf(self, x) -> np.ndarray:
        return np.linalg.norm(_points(x) - np.asarray(self.center), axis=1) - self.radius

    def bounds(self):
        c = np.asarray(self.center)
        return c - self.radius, c + self.radius

    @property
    def volume(self) -> float:
        return 4.0 / 3.0 * np.pi * self.radius**3


@dataclasses.dataclass(frozen=True)
class Box:
    """A box of full extents `size` (3,) about `center`, rotated by Euler angles `rpy`."""

    center: tuple
    size: tuple
    rpy: tuple = (0.0, 0.0, 0.0)

    def __post_init__(self):
        object.__setattr__(self, "center", tuple(_vec3(self.center, "box center")))
        size = _vec3(self.size, "box size")
        if np.any(size <= 0):
            raise ValueError(f"box size must be positive on every axis, got {self.size!r}")
        object.__setattr__(self, "size", tuple(size))
        object.__setattr__(self, "rpy", tuple(_vec3(self.rpy, "box rpy")))

    def sdf(self, x) -> np.ndarray:
        rot = euler_matrix(self.rpy)
        p = (_points(x) - np.asarray(self.center)) @ rot  # rows: R^T (x - c)
        q = np.abs(p) - np.asarray(self.size) / 2.0
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
        return outside + np.minimum(q.max(axis=1), 0.0)

    def bounds(self):
        return _rotated_bounds(
            np.asarray(self.center), euler_matrix(self.rpy), np.asarray(self.size) / 2.0
        )

    @property
    def volume(self) -> float:
        return float(np.prod(self.size))


@dataclasses.dataclass(frozen=True)
class Cylinder:
    """A capped cylinder of `radius` and full `height` about `center`, axis along `axis`."""

    center: tuple
    radius: float
    height: float
    axis: object = "y"

    def __post_init__(self):
        object.__setattr__(self, "center", tuple(_vec3(self.center, "cylinder center")))
        object.__setattr__(self, "radius", _positive(self.radius, "cylinder radius"))
        object.__setattr__(self, "height", _positive(self.height, "cylinder height"))
        axis_matrix(self.axis)  # validates
        if not isinstance(self.axis, str):
            object.__setattr__(self, "axis", tuple(_vec3(self.axis, "cylinder axis")))

    def sdf(self, x) -> np.ndarray:
        rot = axis_matrix(self.axis)
        p = (_points(x) - np.asarray(self.center)) @ rot
        radial = np.linalg.norm(p[:, [0, 2]], axis=1) - self.radius
        axial = np.abs(p[:, 1]) - self.height / 2.0
        d = np.stack([radial, axial], axis=1)
        return np.minimum(d.max(axis=1), 0.0) + np.linalg.norm(np.maximum(d, 0.0), axis=1)

    def bounds(self):
        half = np.array([self.radius, self.height / 2.0, self.radius])
        return _rotated_bounds(np.asarray(self.center), axis_matrix(self.axis), half)

    @property
    def volume(self) -> float:
        return np.pi * self.radius**2 * self.height


@dataclasses.dataclass(frozen=True)
class Tube:
    """The points within `radius` of a polyline (k >= 2 points): a rope or a stroke."""

    points: tuple
    radius: float

    def __post_init__(self):
        pts = np.asarray(self.points, np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 2 or not np.all(np.isfinite(pts)):
            raise ValueError(
                f"a tube needs a polyline of at least 2 finite 3D points, got shape {pts.shape}"
            )
        object.__setattr__(self, "points", tuple(map(tuple, pts)))
        object.__setattr__(self, "radius", _positive(self.radius, "tube radius"))

    def sdf(self, x) -> np.ndarray:
        p = _points(x)
        pts = np.asarray(self.points)
        best = np.full(p.shape[0], np.inf)
        for a, b in itertools.pairwise(pts):
            ab = b - a
            denom = float(ab @ ab)
            t = np.zeros(p.shape[0]) if denom == 0.0 else np.clip((p - a) @ ab / denom, 0, 1)
            d = np.linalg.norm(p - a - t[:, None] * ab, axis=1)
            best = np.minimum(best, d)
        return best - self.radius

    def bounds(self):
        pts = np.asarray(self.points)
        return pts.min(axis=0) - self.radius, pts.max(axis=0) + self.radius

    @property
    def length(self) -> float:
        pts = np.asarray(self.points)
        return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())


@dataclasses.dataclass(frozen=True)
class HalfSpace:
    """The side of a plane through `point` that `normal` points away from (sdf < 0 there).

    `sdf(x) = (x - point) . n` with n the unit normal: points behind the plane are inside.
    """

    point: tuple
    normal: tuple

    def __post_init__(self):
        object.__setattr__(self, "point", tuple(_vec3(self.point, "plane point")))
        n = _vec3(self.normal, "plane normal")
        norm = np.linalg.norm(n)
        if norm < 1e-12:
            raise ValueError("plane normal must be non-zero")
        object.__setattr__(self, "normal", tuple(n / norm))

    def sdf(self, x) -> np.ndarray:
        return (_points(x) - np.asarray(self.point)) @ np.asarray(self.normal)

    def bounds(self):
        return np.full(3, -np.inf), np.full(3, np.inf)


@dataclasses.dataclass(frozen=True, eq=False)
class MeshShape:
    """The inside of a watertight `trimesh.Trimesh`; `sdf` is -1 inside, +1 outside."""

    mesh: object

    def __post_init__(self):
        mesh = self.mesh
        if not hasattr(mesh, "contains") or not hasattr(mesh, "is_watertight"):
            raise ValueError(f"expected a trimesh.Trimesh, got {type(mesh).__name__}")
        if len(mesh.faces) == 0:
            raise ValueError("the mesh has no faces")
        if not mesh.is_watertight:
            raise ValueError("the mesh is not watertight, so its inside is undefined")

    def sdf(self, x) -> np.ndarray:
        p = _points(x)
        if p.shape[0] == 0:
            return np.zeros(0)
        return np.where(self.mesh.contains(p), -1.0, 1.0)

    def bounds(self):
        b = np.asarray(self.mesh.bounds, np.float64)
        return b[0], b[1]

    @property
    def volume(self) -> float:
        return float(abs(self.mesh.volume))


SHAPES = (Sphere, Box, Cylinder, Tube, HalfSpace, MeshShape)
