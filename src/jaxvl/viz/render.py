"""A small NumPy renderer for particle scenes: perspective splats in a z-buffer.

Each particle is drawn as a shaded sphere impostor: a disc of world radius `radius`
projected with the camera (`jaxvl.viz.camera`), whose pixels carry the depth and normal
of a sphere, so that overlapping particles occlude each other correctly and an object
looks like a solid lit surface. Tool bodies (boxes, capsules, cylinders, spheres, in
the frames that `jaxvl.sim.tool_body_poses` gives) are ray-marched through their exact
signed distance functions into the same z-buffer. Under everything lies a checkered
floor at y = 0 over the unit square (tiles of 0.1), with a soft drop shadow of the
particles, so that height and position read at a glance; a small axis triad in the
corner names the directions.

Lighting is fixed in the camera frame (a key light from the upper left, an ambient
term and a small highlight), so every view is lit the same way. Silhouettes get a dark
outline where the depth jumps, which separates objects of similar colour.

All functions are host-side NumPy and return (H, W, 3) uint8 images; no display, no
JAX (except `tool_bodies`, which asks `jaxvl.sim` where the tool's bodies are).
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from jaxvl.viz.camera import Camera, make_camera
from jaxvl.viz.draw import Canvas, to_uint8

BACKGROUND_TOP = np.array([0.97, 0.975, 0.99])
BACKGROUND_BOTTOM = np.array([0.85, 0.87, 0.91])
FLOOR_LIGHT = np.array([0.80, 0.81, 0.83])
FLOOR_DARK = np.array([0.71, 0.72, 0.75])
FLOOR_OUTSIDE = np.array([0.88, 0.89, 0.91])
TOOL_RGB = np.array([0.58, 0.62, 0.70])

_LIGHT = np.array([-0.35, 0.75, -0.55]) / np.linalg.norm([-0.35, 0.75, -0.55])
_HALF = (_LIGHT + np.array([0.0, 0.0, -1.0])) / np.linalg.norm(_LIGHT + np.array([0, 0, -1.0]))
_AMBIENT, _DIFFUSE, _SPECULAR, _SHININESS = 0.42, 0.58, 0.22, 24.0


@dataclasses.dataclass(frozen=True)
class Body:
    """One rigid body to draw.

    Attributes:
        kind: "box" (size = half extents (3,)), "sphere" (size = (r,)), "capsule"
            (size = (r, h), axis along body y, h = half length of the segment) or
            "cylinder" (size = (r, h), axis along body y, h = half height).
        size: the shape parameters, as in `jaxvl.geom` SDFs.
        pos: (3,) world position of the body centre.
        rot: (3, 3) rotation from body to world frame.
    """

    kind: str
    size: tuple
    pos: np.ndarray
    rot: np.ndarray

    def __post_init__(self):
        need = {"box": 3, "sphere": 1, "capsule": 2, "cylinder": 2}
        if self.kind not in need:
            raise ValueError(f"body kind {self.kind!r} is unknown; expected one of {sorted(need)}")
        size = tuple(float(s) for s in np.ravel(self.size))
        if len(size) < need[self.kind] or any(s <= 0 for s in size[: need[self.kind]]):
            raise ValueError(
                f"a {self.kind} body needs {need[self.kind]} positive size values, got {size}"
            )
        object.__setattr__(self, "size", size)
        object.__setattr__(self, "pos", np.asarray(self.pos, np.float64).reshape(3))
        object.__setattr__(self, "rot", np.asarray(self.rot, np.float64).reshape(3, 3))

    @property
    def bounding_radius(self) -> float:
        s = self.size
        if self.kind == "box":
            return float(np.linalg.norm(s[:3]))
        if self.kind == "sphere":
            return s[0]
        if self.kind == "capsule":
            return s[0] + s[1]
        return float(np.hypot(s[0], s[1]))

    def sdf_local(self, p: np.ndarray) -> np.ndarray:
        """Signed distance of (..., 3) points given in the body frame."""
        s = self.size
        if self.kind == "box":
            q = np.abs(p) - np.asarray(s[:3])
            return np.linalg.norm(np.maximum(q, 0.0), axis=-1) + np.minimum(q.max(-1), 0.0)
        if self.kind == "sphere":
            return np.linalg.norm(p, axis=-1) - s[0]
        if self.kind == "capsule":
            y = np.clip(p[..., 1], -s[1], s[1])
            d = p.copy()
            d[..., 1] = p[..., 1] - y
            return np.linalg.norm(d, axis=-1) - s[0]
        radial = np.hypot(p[..., 0], p[..., 2]) - s[0]
        axial = np.abs(p[..., 1]) - s[1]
        d = np.stack([radial, axial], -1)
        return np.minimum(d.max(-1), 0.0) + np.linalg.norm(np.maximum(d, 0.0), axis=-1)

    def sdf(self, p: np.ndarray) -> np.ndarray:
        """Signed distance of (..., 3) world points."""
        return self.sdf_local((p - self.pos) @ self.rot)


@functools.lru_cache(maxsize=32)
def _jitted_poses(spec):
    import jax

    from jaxvl.sim import tool_body_poses

    return jax.jit(lambda q: tool_body_poses(spec, q))


def tool_bodies(tool: str, tool_q) -> list[Body]:
    """The bodies of a `jaxvl.sim` tool at pose `tool_q`, ready to draw.

    Args:
        tool: a tool name of `jaxvl.sim.TOOLS` ("rolling pin" is accepted too).
        tool_q: (pose_dim,) pose vector.
    """
    import jax.numpy as jnp

    from jaxvl.sim import get_tool

    spec = get_tool(tool)
    q = np.asarray(tool_q, np.float32).reshape(-1)
    if q.shape[0] != spec.pose_dim:
        raise ValueError(
            f"tool {spec.name!r} has a {spec.pose_dim}-vector pose, got {q.shape[0]} values"
        )
    try:
        pos, rot = _jitted_poses(spec)(jnp.asarray(q))
    except TypeError:  # an unhashable spec cannot be a static closure; run eagerly
        from jaxvl.sim import tool_body_poses

        pos, rot = tool_body_poses(spec, jnp.asarray(q))
    pos, rot = np.asarray(pos, np.float64), np.asarray(rot, np.float64)
    return [Body(b.kind, tuple(np.ravel(b.size)), pos[i], rot[i])
            for i, b in enumerate(spec.bodies)]


@dataclasses.dataclass
class Raster:
    """The buffers of one rendering before overlays.

    Attributes:
        image: (H, W, 3) float RGB in [0, 1].
        depth: (H, W) depth of the nearest particle or tool surface (inf where only
            floor or background shows).
        particle: (H, W) int index of the particle seen at each pixel, -1 if none.
        tool: (H, W) bool, where a tool body is seen.
    """

    image: np.ndarray
    depth: np.ndarray
    particle: np.ndarray
    tool: np.ndarray


def auto_radius(x: np.ndarray) -> float:
    """A disc radius that closes the gaps between neighbouring particles of `x`."""
    from scipy.spatial import cKDTree

    x = np.asarray(x, np.float64)
    if x.shape[0] < 2:
        return 0.01
    rng = np.random.default_rng(0)
    sub = x if x.shape[0] <= 2000 else x[rng.choice(x.shape[0], 2000, replace=False)]
    dist, _ = cKDTree(x).query(sub, k=2)
    nn = float(np.median(dist[:, 1]))
    return float(np.clip(0.8 * nn, 0.002, 0.03))


def _shade(base: np.ndarray, n_cam: np.ndarray) -> np.ndarray:
    """Lambert + Blinn highlight; base (m, 3), n_cam (m, 3) unit normals (camera frame)."""
    diffuse = np.clip(n_cam @ _LIGHT, 0.0, 1.0)[:, None]
    spec = np.clip(n_cam @ _HALF, 0.0, 1.0)[:, None] ** _SHININESS
    return base * (_AMBIENT + _DIFFUSE * diffuse) + _SPECULAR * spec


def _floor_and_background(cam: Camera, x: np.ndarray, floor: bool, shadow: bool,
                          floor_y: float) -> np.ndarray:
    H, W = cam.height, cam.width
    rays = cam.pixel_rays()
    t_rows = np.linspace(0.0, 1.0, H)[:, None, None]
    img = np.broadcast_to(
        BACKGROUND_TOP[None, None, :] * (1 - t_rows) + BACKGROUND_BOTTOM[None, None, :] * t_rows,
        (H, W, 3),
    ).copy()
    if not floor or cam.eye[1] <= floor_y:
        return img
    dy = rays[..., 1]
    hit = dy < -1e-9
    t = np.where(hit, (floor_y - cam.eye[1]) / np.where(hit, dy, -1.0), np.inf)
    px = cam.eye[0] + t * rays[..., 0]
    pz = cam.eye[2] + t * rays[..., 2]
    inside = hit & (px >= 0) & (px <= 1) & (pz >= 0) & (pz <= 1)
    checker = ((np.floor(px * 10) + np.floor(pz * 10)) % 2 == 0)[..., None]
    tile = np.where(checker, FLOOR_LIGHT[None, None, :], FLOOR_DARK[None, None, :])
    # Beyond the unit square the floor fades into the background with distance.
    outside_dist = np.hypot(np.clip(px, 0, 1) - px, np.clip(pz, 0, 1) - pz)
    fade = np.clip(1.0 - outside_dist / 0.6, 0.0, 1.0)[..., None]
    outside = FLOOR_OUTSIDE[None, None, :] * fade + img * (1 - fade)
    floor_rgb = np.where(inside[..., None], tile, outside)
    if shadow and x.shape[0]:
        floor_rgb = floor_rgb * _shadow(x, px, pz, floor_y)[..., None]
    return np.where(hit[..., None], floor_rgb, img)


def _shadow(x: np.ndarray, px: np.ndarray, pz: np.ndarray, floor_y: float) -> np.ndarray:
    """Multiplicative darkening of floor points (px, pz) under the particles."""
    from scipy.ndimage import gaussian_filter

    g, lo, hi = 192, -0.25, 1.25
    cell = (hi - lo) / g
    ij = np.floor((x[:, [0, 2]] - lo) / cell).astype(int)
    ok = np.all((ij >= 0) & (ij < g), axis=1)
    # Higher particles cast lighter shadows.
    weight = np.clip(1.0 - (x[ok, 1] - floor_y) / 0.6, 0.15, 1.0)
    occ = np.zeros((g, g))
    np.maximum.at(occ, (ij[ok, 0], ij[ok, 1]), weight)
    occ = gaussian_filter(occ, sigma=2.0)
    occ = np.clip(occ / max(float(occ.max()), 1e-9), 0, 1) * min(1.0, float(occ.max()) * 2.5)
    i = np.clip(((px - lo) / cell).astype(int), 0, g - 1)
    k = np.clip(((pz - lo) / cell).astype(int), 0, g - 1)
    valid = np.isfinite(px) & np.isfinite(pz)
    return np.where(valid, 1.0 - 0.45 * occ[i, k], 1.0)


def _particle_fragments(cam: Camera, x: np.ndarray, rgb: np.ndarray, radius: float):
    u, v, d = cam.project(x)
    W, H = cam.width, cam.height
    near = 1e-3
    ok = (d > near) & (u > -200) & (u < W + 200) & (v > -200) & (v < H + 200)
    rpx = np.clip(cam.focal * radius / np.where(ok, d, 1.0), 0.75, 48.0)
    rint = np.ceil(rpx).astype(int)
    pix_l, dep_l, col_l, id_l = [], [], [], []
    for r in np.unique(rint[ok]):
        idx = np.nonzero(ok & (rint == r))[0]
        oy, ox = np.mgrid[-r : r + 1, -r : r + 1]
        ox, oy = ox.reshape(1, -1), oy.reshape(1, -1)
        cu, cv = np.round(u[idx])[:, None], np.round(v[idx])[:, None]
        pu, pv = cu + ox, cv + oy
        qx = (pu - u[idx, None]) / rpx[idx, None]
        qy = (pv - v[idx, None]) / rpx[idx, None]
        q2 = qx * qx + qy * qy
        keep = (q2 <= 1.0) & (pu >= 0) & (pu < W) & (pv >= 0) & (pv < H)
        if not np.any(keep):
            continue
        rows, cols = np.nonzero(keep)
        qx, qy, q2 = qx[rows, cols], qy[rows, cols], q2[rows, cols]
        nz = np.sqrt(np.clip(1.0 - q2, 0.0, 1.0))
        part = idx[rows]
        n_cam = np.stack([qx, -qy, -nz], axis=1)
        pix_l.append(pv[rows, cols].astype(np.int64) * W + pu[rows, cols].astype(np.int64))
        dep_l.append(d[part] - radius * nz)
        col_l.append(_shade(rgb[part], n_cam))
        id_l.append(part)
    if not pix_l:
        return (np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 3)), np.zeros(0, np.int64))
    return (np.concatenate(pix_l), np.concatenate(dep_l), np.concatenate(col_l),
            np.concatenate(id_l))


def _body_fragments(cam: Camera, body: Body, rgb: np.ndarray):
    empty = (np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 3)))
    R = body.bounding_radius
    u, v, d = cam.project(body.pos[None, :])
    u, v, d = float(u[0]), float(v[0]), float(d[0])
    if d + R <= 1e-3:
        return empty
    W, H = cam.width, cam.height
    if d - R > 1e-3:
        rpx = cam.focal * R / (d - R) + 2.0
        u0, u1 = int(max(np.floor(u - rpx), 0)), int(min(np.ceil(u + rpx) + 1, W))
        v0, v1 = int(max(np.floor(v - rpx), 0)), int(min(np.ceil(v + rpx) + 1, H))
    else:
        u0, u1, v0, v1 = 0, W, 0, H
    if u1 <= u0 or v1 <= v0:
        return empty
    cu, cv = cam.center
    gu, gv = np.meshgrid(np.arange(u0, u1), np.arange(v0, v1))
    dirs = ((gu - cu) / cam.focal)[..., None] * cam.right + ((cv - gv) / cam.focal)[
        ..., None
    ] * cam.up + cam.forward
    dirs = dirs.reshape(-1, 3)
    dnorm = np.linalg.norm(dirs, axis=1)
    t = np.full(dirs.shape[0], max(d - R, 1e-3))
    t_max = d + R
    active = np.ones(dirs.shape[0], bool)
    hit = np.zeros(dirs.shape[0], bool)
    for _ in range(48):
        if not np.any(active):
            break
        ia = np.nonzero(active)[0]
        p = cam.eye[None, :] + t[ia, None] * dirs[ia]
        s = body.sdf(p)
        newly = s < 1e-4
        hit[ia[newly]] = True
        t[ia] += np.maximum(s, 0.0) / dnorm[ia]
        gone = newly | (t[ia] > t_max)
        active[ia[gone]] = False
    ih = np.nonzero(hit)[0]
    if ih.size == 0:
        return empty
    p = cam.eye[None, :] + t[ih, None] * dirs[ih]
    eps = 1e-4
    grad = np.stack(
        [body.sdf(p + eps * e[None, :]) - body.sdf(p - eps * e[None, :]) for e in np.eye(3)],
        axis=1,
    )
    n = grad / np.maximum(np.linalg.norm(grad, axis=1, keepdims=True), 1e-12)
    n_cam = np.stack([n @ cam.right, n @ cam.up, n @ cam.forward], axis=1)
    col = _shade(np.broadcast_to(rgb, (ih.size, 3)), n_cam)
    pix = (gv.reshape(-1)[ih].astype(np.int64) * W + gu.reshape(-1)[ih].astype(np.int64))
    return pix, t[ih], col


def rasterize(
    cam: Camera,
    x,
    rgb,
    *,
    radius: float | None = None,
    bodies=(),
    floor: bool = True,
    shadow: bool = True,
    outline: bool = True,
    floor_y: float = 0.0,
) -> Raster:
    """Draw particles and tool bodies into image, depth and index buffers.

    Args:
        cam: the camera.
        x: (n, 3) particle positions.
        rgb: (n, 3) float colours in [0, 1], or one (3,) colour for all.
        radius: world radius of each particle's disc; `auto_radius(x)` when None.
        bodies: `Body` items (e.g. from `tool_bodies`) drawn as shaded solids.
        floor: draw the checkered floor (else only the background gradient).
        shadow: darken the floor under the particles.
        outline: darken silhouette pixels (depth jumps).
        floor_y: height of the floor plane (the simulator's floor is `cfg.lower`).

    Returns:
        A `Raster`.
    """
    x = np.asarray(x, np.float64).reshape(-1, 3)
    if not np.all(np.isfinite(x)):
        bad = int(np.sum(~np.all(np.isfinite(x), axis=1)))
        raise ValueError(f"{bad} particle positions are not finite; cannot render them")
    rgb = np.asarray(rgb, np.float64)
    if rgb.shape == (3,):
        rgb = np.broadcast_to(rgb, x.shape)
    if rgb.shape != x.shape:
        raise ValueError(f"colours of shape {rgb.shape} do not match positions {x.shape}")
    if radius is None:
        radius = auto_radius(x)
    if not radius > 0:
        raise ValueError(f"radius must be > 0, got {radius}")
    H, W = cam.height, cam.width
    img = _floor_and_background(cam, x, floor, shadow, float(floor_y)).reshape(-1, 3)
    pix, dep, col, pid = _particle_fragments(cam, x, rgb, float(radius))
    parts = [(pix, dep, col, pid)]
    for b in bodies:
        bp, bd, bc = _body_fragments(cam, b, TOOL_RGB)
        parts.append((bp, bd, bc, np.full(bp.shape[0], -2, np.int64)))
    pix = np.concatenate([p[0] for p in parts])
    dep = np.concatenate([p[1] for p in parts])
    col = np.concatenate([p[2] for p in parts])
    pid = np.concatenate([p[3] for p in parts])
    depth = np.full(H * W, np.inf)
    index = np.full(H * W, -1, np.int64)
    if pix.size:
        order = np.lexsort((dep, pix))
        ps = pix[order]
        first = np.ones(ps.size, bool)
        first[1:] = ps[1:] != ps[:-1]
        sel = order[first]
        depth[pix[sel]] = dep[sel]
        img[pix[sel]] = col[sel]
        index[pix[sel]] = pid[sel]
    depth = depth.reshape(H, W)
    img = img.reshape(H, W, 3)
    index = index.reshape(H, W)
    if outline and pix.size:
        fg = np.isfinite(depth)
        pad = np.pad(depth, 1, constant_values=np.inf)
        tau = 0.015
        edge = np.zeros_like(fg)
        for dy, dx in ((0, 1), (2, 1), (1, 0), (1, 2)):
            edge |= pad[dy : dy + H, dx : dx + W] > depth + tau
        edge &= fg
        img = np.where(edge[..., None], img * 0.55, img)
    tool = index == -2
    return Raster(np.clip(img, 0, 1), depth, np.where(tool, -1, index), tool)


def draw_axes(canvas: Canvas, cam: Camera, origin_px=(44, None), length: float = 30.0) -> None:
    """A small x/y/z triad (red, green, blue) in the lower-left corner of the picture."""
    ox = origin_px[0]
    oy = cam.height - 44 if origin_px[1] is None else origin_px[1]
    colors = {"x": (200, 40, 40), "y": (30, 150, 50), "z": (40, 80, 210)}
    canvas.circle((ox, oy), 3, outline=(60, 60, 60), fill=(60, 60, 60), width=1)
    for k, name in enumerate("xyz"):
        axis = np.eye(3)[k]
        s = np.array([axis @ cam.right, -(axis @ cam.up)])
        n = float(np.linalg.norm(s))
        if n < 0.2:
            # The axis points (almost) straight into the picture: a ring marks it.
            where = "into picture" if axis @ cam.forward > 0 else "towards you"
            canvas.circle((ox, oy), 9, outline=colors[name], width=2)
            canvas.text((ox + 12, oy + 4), f"{name} ({where})", 11, colors[name],
                        anchor="la", outline=(255, 255, 255))
            continue
        end = (ox + s[0] * length, oy + s[1] * length)
        canvas.arrow((ox, oy), end, color=colors[name], width=2, head=7)
        lab = (ox + s[0] * (length + 10) / max(n, 1e-6) * min(n, 1.0),
               oy + s[1] * (length + 10) / max(n, 1e-6) * min(n, 1.0))
        canvas.text(lab, name, 12, colors[name], bold=True, anchor="mm",
                    outline=(255, 255, 255))


def render_points(
    x,
    rgb,
    *,
    view="iso",
    width: int = 640,
    height: int = 480,
    bounds=None,
    camera: Camera | None = None,
    radius: float | None = None,
    bodies=(),
    title: str | None = None,
    labels=(),
    floor: bool = True,
    axes: bool = True,
    floor_y: float = 0.0,
) -> np.ndarray:
    """Render flat particle positions and colours to an image.

    Args:
        x: (n, 3) positions in the unit cube.
        rgb: (n, 3) float colours in [0, 1] (or one (3,) colour).
        view: camera preset name of `jaxvl.viz.camera.VIEWS` (ignored if `camera`).
        width, height: image size in pixels.
        bounds: box to frame, ((lo), (hi)); the workspace when None.
        camera: a ready `Camera` (overrides view, size and bounds).
        radius: particle disc radius (auto from the spacing when None).
        bodies: tool `Body` items to draw.
        title: text at the top of the picture.
        labels: (text, world point (3,)) pairs written at the projected points.
        floor: draw the floor and shadow.
        axes: draw the axis triad.
        floor_y: height of the floor plane.

    Returns:
        (height, width, 3) uint8 image.
    """
    cam = camera if camera is not None else make_camera(view, width, height, bounds)
    raster = rasterize(cam, x, rgb, radius=radius, bodies=bodies, floor=floor, shadow=floor,
                       floor_y=floor_y)
    canvas = Canvas(to_uint8(raster.image))
    for text, point in labels:
        u, v, d = cam.project(np.asarray(point, np.float64).reshape(1, 3))
        if d[0] > 0 and 0 <= u[0] < cam.width and 0 <= v[0] < cam.height:
            canvas.text((u[0], v[0]), str(text), 13, (25, 25, 25), anchor="mb",
                        outline=(255, 255, 255))
    if axes:
        draw_axes(canvas, cam)
    if title:
        canvas.text((cam.width / 2, 8), title, 16, (20, 20, 20), bold=True, anchor="ma",
                    outline=(255, 255, 255))
    return canvas.array()


def scene_bodies(scene) -> list[Body]:
    """The tool bodies of a scene (empty when it has no tool or no tool pose)."""
    if getattr(scene, "tool", None) is None or getattr(scene, "tool_q", None) is None:
        return []
    return tool_bodies(scene.tool, scene.tool_q)


def scene_labels(scene) -> list[tuple[str, np.ndarray]]:
    """(name, point just above the object's top centre) for each object of a scene."""
    out = []
    for o in scene.objects:
        if o.n == 0:
            continue
        c = o.x.mean(axis=0).astype(np.float64)
        c[1] = float(o.x[:, 1].max()) + 0.02
        out.append((o.name, c))
    return out


def scene_bounds(scenes, pad: float = 0.06, min_size: float = 0.35):
    """A box around the particles (and tool bodies) of several scenes, for one camera.

    The box is padded by `pad`, at least `min_size` wide on each axis, includes the
    floor (y = 0) and stays inside a slightly enlarged unit cube.
    """
    pts = [s.positions() for s in scenes if s.n]
    for s in scenes:
        for b in scene_bodies(s):
            r = b.bounding_radius
            pts.append(np.stack([b.pos - r, b.pos + r]))
    if not pts:
        return None
    allp = np.concatenate(pts, axis=0).astype(np.float64)
    lo, hi = allp.min(0) - pad, allp.max(0) + pad
    lo[1] = 0.0
    grow = np.maximum(min_size - (hi - lo), 0.0) / 2
    lo, hi = lo - grow, hi + grow
    lo[1] = 0.0
    return np.clip(lo, -0.1, 1.1), np.clip(hi, -0.1, 1.1)


def render_scene(
    scene,
    *,
    view="iso",
    width: int = 640,
    height: int = 480,
    bounds="workspace",
    camera: Camera | None = None,
    title: str | None = None,
    labels: bool = True,
    tool: bool = True,
    radius: float | None = None,
    axes: bool = True,
    floor_y: float = 0.0,
) -> np.ndarray:
    """Render a `jaxvl.scene.Scene` to an image.

    Args:
        scene: the scene; particles take their object's colour.
        view: camera preset ("front", "side", "top", "iso").
        width, height: image size in pixels.
        bounds: "workspace" (the fixed default box), "auto" (fit this scene) or a
            ((lo), (hi)) box.
        camera: a ready camera (overrides view, size and bounds).
        title: text at the top.
        labels: write object names above the objects.
        tool: draw the scene's tool, if it has one with a pose.
        radius: particle disc radius (auto when None).
        axes: draw the axis triad.
        floor_y: height of the floor plane (a task's floor is `task.sim_config().lower`).

    Returns:
        (height, width, 3) uint8 image.
    """
    if isinstance(bounds, str):
        if bounds == "workspace":
            bounds = None
        elif bounds == "auto":
            bounds = scene_bounds([scene])
        else:
            raise ValueError(f"bounds {bounds!r} is unknown; use 'workspace', 'auto' or a box")
    return render_points(
        scene.positions(),
        scene.colors(),
        view=view,
        width=width,
        height=height,
        bounds=bounds,
        camera=camera,
        radius=radius,
        bodies=scene_bodies(scene) if tool else (),
        title=title,
        labels=scene_labels(scene) if labels else (),
        axes=axes,
        floor_y=floor_y,
    )
