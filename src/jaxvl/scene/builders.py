"""Scene builders: soft primitives as particle sets, sampled on a jittered grid.

Every builder returns a new `SceneObject` whose particles fill a solid shape (from
`jaxvl.scene.shapes`) at a given density (particles per unit volume of the unit
cube). Particles sit on a cubic lattice of spacing s = density^(-1/3), centred on the
shape, each moved by a uniform jitter of at most `jitter * s / 2` per axis; MPM
prefers such even spacing to pure random sampling (no clumps, no holes), and the
jitter breaks the lattice's symmetry so that nothing in the simulation aligns with
grid lines. With `jitter <= 0.5` two particles are never closer than s / 2 per axis.

Densities: `DENSITY["cpu"] = 2.5e5` (about 8 particles per cell of a 32^3 grid, so a
0.2 x 0.1 x 0.2 box has about 1000 particles) and `DENSITY["paper"] = 1.25e6`, the
original's 10k particles per 0.2^3. Pass `density=` to choose any other value.

Builders are deterministic: the same arguments and `seed` give the same particles.
Sizes are full extents (not half extents); positions are centres.
"""

from __future__ import annotations

import numpy as np

from jaxvl.scene.core import SceneError, SceneObject
from jaxvl.scene.shapes import Box, Cylinder, MeshShape, Sphere, Tube, axis_matrix, euler_matrix

DENSITY: dict[str, float] = {"cpu": 2.5e5, "paper": 1.25e6}


def resolve_density(density: float | None = None, scale: str = "cpu") -> float:
    """The density to use: `density` if given, else the preset of `scale`."""
    if density is not None:
        d = float(density)
        if not np.isfinite(d) or d <= 0:
            raise SceneError(f"density must be a positive number, got {density!r}")
        return d
    if scale not in DENSITY:
        raise SceneError(f"scale {scale!r} is unknown; expected one of {sorted(DENSITY)}")
    return DENSITY[scale]


def spacing(density: float | None = None, scale: str = "cpu") -> float:
    """Lattice spacing s = density^(-1/3) of the builders at this density."""
    return resolve_density(density, scale) ** (-1.0 / 3.0)


def sample_shape(shape, density: float, seed: int = 0, jitter: float = 0.5) -> np.ndarray:
    """Jittered-grid particles inside `shape` (anything with `sdf` and `bounds`).

    Args:
        shape: a shape of `jaxvl.scene.shapes` (finite bounds).
        density: particles per unit volume.
        seed: seed of the jitter.
        jitter: jitter amplitude as a fraction of the spacing, in [0, 1).

    Returns:
        (n, 3) float32 positions, possibly empty.
    """
    if not 0.0 <= jitter < 1.0:
        raise SceneError(f"jitter must lie in [0, 1), got {jitter!r}")
    lo, hi = (np.asarray(b, np.float64) for b in shape.bounds())
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise SceneError(f"cannot sample an unbounded shape ({type(shape).__name__})")
    s = float(density) ** (-1.0 / 3.0)
    counts = np.maximum(np.ceil((hi - lo) / s).astype(int) + 1, 1)
    if np.prod(counts.astype(np.float64)) > 5e7:
        raise SceneError(
            f"sampling {type(shape).__name__} at density {density:g} needs "
            f"{int(np.prod(counts))} lattice points; lower the density"
        )
    centre = (lo + hi) / 2.0
    axes = [centre[k] + (np.arange(counts[k]) - (counts[k] - 1) / 2.0) * s for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    rng = np.random.default_rng(seed)
    grid = grid + rng.uniform(-0.5, 0.5, size=grid.shape) * (jitter * s)
    inside = np.zeros(grid.shape[0], bool)
    chunk = 200_000  # bounds the memory of mesh inside tests
    for start in range(0, grid.shape[0], chunk):
        inside[start : start + chunk] = shape.sdf(grid[start : start + chunk]) < 0.0
    return grid[inside].astype(np.float32)


def _make(name, shape_word, shape, color, material, density, scale, seed, jitter) -> SceneObject:
    if not isinstance(name, str) or not name:
        raise SceneError(f"an object needs a non-empty string name, got {name!r}")
    x = sample_shape(shape, resolve_density(density, scale), seed, jitter)
    if x.shape[0] == 0:
        raise SceneError(
            f"object {name!r}: the {shape_word} is too small to hold a particle at this density"
        )
    return SceneObject(name=name, color=color, shape=shape_word, material=material, x=x)


def sphere(
    name: str,
    center,
    radius: float,
    *,
    color: str = "red",
    material: str = "dough",
    density: float | None = None,
    scale: str = "cpu",
    seed: int = 0,
    jitter: float = 0.5,
) -> SceneObject:
    """A solid ball. center: (3,); radius in the unit cube."""
    try:
        shape = Sphere(center, radius)
    except ValueError as e:
        raise SceneError(f"object {name!r}: {e}") from None
    return _make(name, "sphere", shape, color, material, density, scale, seed, jitter)


def box(
    name: str,
    center,
    size,
    *,
    rpy=(0.0, 0.0, 0.0),
    color: str = "white",
    material: str = "dough",
    density: float | None = None,
    scale: str = "cpu",
    seed: int = 0,
    jitter: float = 0.5,
    shape: str = "box",
) -> SceneObject:
    """A solid box of full extents `size` (3,) about `center`, rotated by `rpy`."""
    try:
        solid = Box(center, size, rpy)
    except ValueError as e:
        raise SceneError(f"object {name!r}: {e}") from None
    return _make(name, shape, solid, color, material, density, scale, seed, jitter)


def cube(name: str, center, side: float, **kwargs) -> SceneObject:
    """A solid cube of edge `side`; keyword arguments as for `box`."""
    kwargs.setdefault("shape", "cube")
    return box(name, center, (side, side, side), **kwargs)


def mat(
    name: str,
    center,
    width: float,
    depth: float,
    thickness: float = 0.04,
    **kwargs,
) -> SceneObject:
    """A thin flat box: `width` along x, `depth` along z, `thickness` along y."""
    kwargs.setdefault("shape", "mat")
    return box(name, center, (width, thickness, depth), **kwargs)


def cylinder(
    name: str,
    center,
    radius: float,
    height: float,
    *,
    axis="y",
    color: str = "blue",
    material: str = "dough",
    density: float | None = None,
    scale: str = "cpu",
    seed: int = 0,
    jitter: float = 0.5,
) -> SceneObject:
    """A solid capped cylinder; `axis` is "x", "y", "z" or a 3-vector."""
    try:
        shape = Cylinder(center, radius, height, axis)
    except ValueError as e:
        raise SceneError(f"object {name!r}: {e}") from None
    return _make(name, "cylinder", shape, color, material, density, scale, seed, jitter)


def rope(
    name: str,
    points=None,
    *,
    center=None,
    length: float | None = None,
    axis="x",
    radius: float = 0.025,
    color: str = "blue",
    material: str = "dough",
    density: float | None = None,
    scale: str = "cpu",
    seed: int = 0,
    jitter: float = 0.5,
) -> SceneObject:
    """A rope: the tube of `radius` around a polyline.

    Give either `points` (k >= 2, (k, 3)) or `center`, `length` and `axis` for a
    straight rope.
    """
    if points is None:
        if center is None or length is None:
            raise SceneError(f"rope {name!r}: give either points or center and length")
        c = np.asarray(center, np.float64).reshape(3)
        direction = axis_matrix(axis)[:, 1]
        if not float(length) > 0:  # a negative one would silently give a rope of |length|
            raise SceneError(f"rope {name!r}: length must be > 0, got {length}")
        half = float(length) / 2.0
        points = np.stack([c - half * direction, c + half * direction])
    elif center is not None or length is not None:
        raise SceneError(f"rope {name!r}: give either points or center and length, not both")
    try:
        shape = Tube(points, radius)
    except ValueError as e:
        raise SceneError(f"object {name!r}: {e}") from None
    return _make(name, "rope", shape, color, material, density, scale, seed, jitter)


def from_mesh(
    name: str,
    mesh,
    *,
    center=None,
    size: float | None = None,
    rpy=(0.0, 0.0, 0.0),
    color: str = "green",
    material: str = "dough",
    shape: str = "mesh",
    density: float | None = None,
    scale: str = "cpu",
    seed: int = 0,
    jitter: float = 0.5,
) -> SceneObject:
    """Fill a watertight mesh (a `trimesh.Trimesh` or a path trimesh can load).

    The mesh is rotated by `rpy`, scaled so that its largest bounding-box extent is
    `size` (if given) and moved so that its bounding-box centre is `center` (if given).
    """
    import trimesh

    if isinstance(mesh, (str, bytes)) or hasattr(mesh, "__fspath__"):
        try:
            mesh = trimesh.load(mesh, force="mesh")
        except Exception as e:  # noqa: BLE001 - trimesh raises many kinds for bad files
            raise SceneError(f"object {name!r}: cannot load mesh {mesh!r}: {e}") from None
    if not isinstance(mesh, trimesh.Trimesh):
        raise SceneError(f"object {name!r}: expected a trimesh.Trimesh, got {type(mesh).__name__}")
    m = mesh.copy()
    transform = np.eye(4)
    transform[:3, :3] = euler_matrix(rpy)
    m.apply_transform(transform)
    if size is not None:
        extent = float(np.max(m.extents))
        if extent <= 0:
            raise SceneError(f"object {name!r}: the mesh is degenerate (zero extent)")
        m.apply_scale(float(size) / extent)
    if center is not None:
        m.apply_translation(np.asarray(center, np.float64).reshape(3) - m.bounds.mean(axis=0))
    try:
        solid = MeshShape(m)
    except ValueError as e:
        raise SceneError(f"object {name!r}: {e}") from None
    return _make(name, shape, solid, color, material, density, scale, seed, jitter)
