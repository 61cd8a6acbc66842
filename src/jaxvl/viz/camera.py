"""Pinhole cameras with fixed view presets, for pictures of the unit-cube workspace.

World frame (docs/contracts.md): y is up, x runs left -> right, z runs front -> back
(front = small z). A person reads pictures in that frame: an object on the "left"
appears on the left, one in "front" appears nearer. So a camera is described by three
unit vectors, `right`, `up` and `forward` (the viewing direction), with
`right = up x forward`: the "front" camera looks along +z from the front and has +x
to its right. (In the right-handed algebra of the world this basis is mirrored; for a
projection that is only a matrix, and it keeps words and pictures in agreement.)

A camera projects a world point p to pixel coordinates (u to the right, v down, from
the top-left corner) and a depth d = (p - eye) . forward > 0:
    u = cx + f * ((p - eye) . right) / d,    v = cy - f * ((p - eye) . up) / d.

Presets (`VIEWS`) fix the direction only; `make_camera` places the eye so that a
bounding box (the workspace by default) fits in the picture, so the same preset and
box give the same camera for every frame of a task.
"""

from __future__ import annotations

import dataclasses

import numpy as np

# The part of the unit cube that pictures frame by default: the whole floor and the
# lower half of the height, where soft objects rest.
WORKSPACE: tuple[tuple[float, float, float], tuple[float, float, float]] = (
    (0.0, 0.0, 0.0),
    (1.0, 0.35, 1.0),
)

# name -> (direction from the target to the eye, approximate up hint).
VIEWS: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "front": ((0.0, 0.35, -1.0), (0.0, 1.0, 0.0)),
    "side": ((1.0, 0.35, 0.0), (0.0, 1.0, 0.0)),
    "top": ((0.0, 1.0, 0.0), (0.0, 0.0, 1.0)),
    "iso": ((0.75, 0.8, -1.0), (0.0, 1.0, 0.0)),
}


def _unit(v, what: str) -> np.ndarray:
    v = np.asarray(v, np.float64).reshape(3)
    n = float(np.linalg.norm(v))
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError(f"{what} must be a finite non-zero 3-vector, got {v.tolist()}")
    return v / n


@dataclasses.dataclass(frozen=True)
class Camera:
    """A pinhole camera.

    Attributes:
        eye: (3,) position in the world.
        right, up, forward: (3,) unit vectors of the image axes and the view direction.
        focal: focal length in pixels.
        width, height: image size in pixels.
    """

    eye: np.ndarray
    right: np.ndarray
    up: np.ndarray
    forward: np.ndarray
    focal: float
    width: int
    height: int

    @property
    def center(self) -> tuple[float, float]:
        """Pixel coordinates (u, v) of the optical axis."""
        return (self.width - 1) / 2.0, (self.height - 1) / 2.0

    def to_camera(self, points) -> np.ndarray:
        """(n, 3) world points -> (n, 3) camera coordinates (right, up, depth)."""
        p = np.asarray(points, np.float64).reshape(-1, 3) - self.eye[None, :]
        basis = np.stack([self.right, self.up, self.forward], axis=1)
        return p @ basis

    def project(self, points) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Project world points.

        Args:
            points: (n, 3) world positions.

        Returns:
            u, v, depth: three (n,) float64 arrays; u, v in pixels (v grows downwards),
            depth along the view direction (points behind the camera have depth <= 0).
        """
        c = self.to_camera(points)
        depth = c[:, 2]
        safe = np.where(depth > 1e-9, depth, 1e-9)
        cx, cy = self.center
        return cx + self.focal * c[:, 0] / safe, cy - self.focal * c[:, 1] / safe, depth

    def pixel_rays(self) -> np.ndarray:
        """(height, width, 3) world directions through each pixel centre, with a unit
        component along `forward` (so a ray parameter t equals depth)."""
        cx, cy = self.center
        u = (np.arange(self.width) - cx) / self.focal
        v = (cy - np.arange(self.height)) / self.focal
        return (
            u[None, :, None] * self.right[None, None, :]
            + v[:, None, None] * self.up[None, None, :]
            + self.forward[None, None, :]
        )

    def project_direction(self, direction, at) -> np.ndarray:
        """Screen direction (du, dv), unit, of a world direction at world point `at`."""
        at = np.asarray(at, np.float64).reshape(1, 3)
        d = _unit(direction, "direction").reshape(1, 3)
        step = 1e-3 * max(float(np.linalg.norm(at - self.eye[None, :])), 1e-3)
        u0, v0, _ = self.project(at)
        u1, v1, _ = self.project(at + step * d)
        s = np.array([u1[0] - u0[0], v1[0] - v0[0]])
        n = float(np.linalg.norm(s))
        return s / n if n > 1e-12 else np.zeros(2)


def _basis(direction, up_hint) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    forward = -_unit(direction, "view direction")
    up_hint = _unit(up_hint, "up hint")
    right = np.cross(up_hint, forward)
    if np.linalg.norm(right) < 1e-9:
        raise ValueError("the up hint is parallel to the view direction")
    right /= np.linalg.norm(right)
    up = np.cross(forward, right)
    return right, up, forward


def make_camera(
    view: str | tuple = "iso",
    width: int = 640,
    height: int = 480,
    bounds=None,
    fov_deg: float = 35.0,
    margin: float = 1.08,
) -> Camera:
    """A camera of a preset direction framing a box.

    Args:
        view: a name of `VIEWS` ("front", "side", "top", "iso") or a pair
            (direction from target to eye, up hint), each a 3-vector.
        width, height: image size in pixels (at least 16 each).
        bounds: ((lo x, y, z), (hi x, y, z)) box that must be visible; the workspace
            `WORKSPACE` when None.
        fov_deg: field of view of the shorter image side, in degrees.
        margin: >= 1, extra room around the box.

    Returns:
        The camera; its target is the centre of the box.
    """
    if isinstance(view, str):
        if view not in VIEWS:
            raise ValueError(f"view {view!r} is unknown; expected one of {sorted(VIEWS)}")
        direction, up_hint = VIEWS[view]
    else:
        try:
            direction, up_hint = view
        except (TypeError, ValueError):
            raise ValueError(
                "view must be a preset name or a pair (direction, up hint)"
            ) from None
    width, height = int(width), int(height)
    if width < 16 or height < 16:
        raise ValueError(f"image size must be at least 16 x 16 pixels, got {width} x {height}")
    if not 5.0 <= float(fov_deg) <= 120.0:
        raise ValueError(f"fov_deg must lie in [5, 120], got {fov_deg}")
    lo, hi = np.asarray(WORKSPACE if bounds is None else bounds, np.float64).reshape(2, 3)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi >= lo)):
        raise ValueError(f"bounds must be finite (lo, hi) with hi >= lo, got {lo}, {hi}")
    right, up, forward = _basis(direction, up_hint)
    target = (lo + hi) / 2.0
    focal = (min(width, height) / 2.0) / np.tan(np.radians(fov_deg) / 2.0)
    tan_x = (width / 2.0) / focal
    tan_y = (height / 2.0) / focal
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])]) - target[None, :]
    cr, cu, cf = corners @ right, corners @ up, corners @ forward
    # Eye at target - d * forward: a corner sits at depth d + cf and must satisfy
    # |cr| <= tan_x (d + cf) and |cu| <= tan_y (d + cf).
    need = np.maximum(margin * np.abs(cr) / tan_x - cf, margin * np.abs(cu) / tan_y - cf)
    dist = max(float(np.max(need)), float(np.max(np.abs(cf))) + 0.05, 0.1)
    eye = target - dist * forward
    return Camera(eye, right, up, forward, float(focal), width, height)
