"""Edit operators: the annotation GUI's edits as pure functions.

Every operator returns a new object or scene and never mutates its input. Most take
either a `SceneObject` (and return one) or a `Scene` plus `name=` the object to edit
(and return a new `Scene` with that object replaced in place, so object indices, the
identities that persist across key frames, do not change). Geometric edits (`move`,
`rotate`, `scale`) applied to a scene without `name` transform every object together.

Operators: `move`, `rotate`, `scale`, `carve`, `draw`, `merge`, `split`, `rename`,
`recolor`, `set_material`. Bad input (an unknown object, an edit that would leave an
object without particles, a split that does not split) raises `SceneError` naming the
object and the problem.

Conventions as in `jaxvl.scene.core`: unit cube, y up, x left -> right, z front -> back;
rotations are XYZ Euler angles in radians (R = Rz @ Ry @ Rx).
"""

from __future__ import annotations

import numpy as np

from jaxvl.scene.builders import resolve_density, sample_shape
from jaxvl.scene.core import PALETTE, Scene, SceneError, SceneObject
from jaxvl.scene.shapes import HalfSpace, Tube, euler_matrix


def _on_target(target, name, fn, what: str):
    """Apply fn(SceneObject) -> SceneObject to an object, or to one/all objects of a scene."""
    if isinstance(target, SceneObject):
        if name is not None and name != target.name:
            raise SceneError(f"{what}: name={name!r} given but the object is {target.name!r}")
        return fn(target)
    if isinstance(target, Scene):
        if name is None:
            return target.replace(objects=[fn(o) for o in target.objects])
        i = target.index(name)
        objs = list(target.objects)
        objs[i] = fn(objs[i])
        return Scene(objs, target.tool, target.tool_q)
    raise SceneError(f"{what}: expected a SceneObject or a Scene, got {type(target).__name__}")


def _require_name(target, name, what: str):
    if isinstance(target, Scene) and name is None:
        raise SceneError(f"{what}: give name= the object of the scene to edit")


def _vec3(v, what: str) -> np.ndarray:
    a = np.asarray(v, np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise SceneError(f"{what} must be a finite 3-vector, got {v!r}")
    return a


def _centre(target, name) -> np.ndarray:
    if isinstance(target, SceneObject):
        x = target.x
    elif name is None:
        x = target.positions()
    else:
        x = target.object(name).x
    if x.shape[0] == 0:
        raise SceneError("cannot take the centroid of an empty object")
    return x.astype(np.float64).mean(axis=0)


def move(target, delta, *, name: str | None = None):
    """Translate by `delta` (3,)."""
    d = _vec3(delta, "move delta")
    return _on_target(target, name, lambda o: o.replace(x=o.x + d), "move")


def rotate(target, rpy, *, about=None, name: str | None = None):
    """Rotate by Euler angles `rpy` about the point `about` (default: the centroid).

    The centroid is that of the edited object, or of the whole scene when `name` is
    None and a scene is given (the scene turns as one body).
    """
    rot = euler_matrix(_vec3(rpy, "rotate rpy"))
    c = _centre(target, name) if about is None else _vec3(about, "rotate about")
    return _on_target(
        target, name, lambda o: o.replace(x=(o.x.astype(np.float64) - c) @ rot.T + c), "rotate"
    )


def scale(target, factor, *, about=None, name: str | None = None):
    """Scale by `factor` (a number or (3,) per axis) about `about` (default: centroid).

    Scaling moves particles apart or together; it does not add or remove any, so large
    factors change the particle density (rebuild the object to keep it).
    """
    f = np.asarray(factor, np.float64)
    f = np.full(3, float(f)) if f.ndim == 0 else _vec3(f, "scale factor")
    if np.any(f <= 0) or not np.all(np.isfinite(f)):
        raise SceneError(f"scale factor must be positive, got {factor!r}")
    c = _centre(target, name) if about is None else _vec3(about, "scale about")
    return _on_target(
        target, name, lambda o: o.replace(x=(o.x.astype(np.float64) - c) * f + c), "scale"
    )


def carve(target, shape, *, name: str | None = None):
    """Remove the particles inside `shape` (anything with `sdf`, see `jaxvl.scene.shapes`).

    Raises SceneError if the carve removes every particle of the object, or none.
    """
    _require_name(target, name, "carve")
    if not hasattr(shape, "sdf"):
        raise SceneError(f"carve: expected a shape with an sdf, got {type(shape).__name__}")

    def fn(o: SceneObject) -> SceneObject:
        keep = np.asarray(shape.sdf(o.x)) >= 0.0
        if not keep.any():
            raise SceneError(f"carve: the shape covers all of object {o.name!r}")
        if keep.all():
            raise SceneError(f"carve: the shape misses object {o.name!r}; nothing removed")
        return o.replace(x=o.x[keep])

    return _on_target(target, name, fn, "carve")


def draw(
    target,
    polyline,
    radius: float,
    *,
    name: str | None = None,
    color: str | None = None,
    material: str = "dough",
    shape: str = "rope",
    density: float | None = None,
    scale: str = "cpu",
    seed: int = 0,
):
    """Draw a stroke: the tube of `radius` along `polyline` ((k, 3), k >= 2), filled.

    On a `SceneObject` the stroke is added to it (new particles closer than half a
    lattice spacing to an existing one are dropped, so strokes over the object do not
    double its density). On a `Scene`, `name` is either an existing object (the stroke
    is added to it) or a new name (a new object with `color`, `material`, `shape`).
    """
    dens = resolve_density(density, scale)
    try:
        stroke = sample_shape(Tube(polyline, radius), dens, seed)
    except ValueError as e:
        raise SceneError(f"draw: {e}") from None
    if stroke.shape[0] == 0:
        raise SceneError("draw: the stroke is too thin to hold a particle at this density")

    def add(o: SceneObject) -> SceneObject:
        from scipy.spatial import cKDTree

        d, _ = cKDTree(o.x).query(stroke, k=1) if o.n else (np.full(len(stroke), np.inf), None)
        new = stroke[d > 0.5 * dens ** (-1.0 / 3.0)]
        if new.shape[0] == 0:
            raise SceneError(f"draw: the stroke lies inside object {o.name!r}; nothing added")
        return o.replace(x=np.concatenate([o.x, new]))

    if isinstance(target, SceneObject):
        return add(target)
    if not isinstance(target, Scene):
        raise SceneError(f"draw: expected a SceneObject or a Scene, got {type(target).__name__}")
    if name is None:
        raise SceneError("draw: give name= an existing object or a new object's name")
    if name in target.names:
        return _on_target(target, name, add, "draw")
    if color is None:
        raise SceneError(f"draw: a new object {name!r} needs color= one of {sorted(PALETTE)}")
    obj = SceneObject(name=name, color=color, shape=shape, material=material, x=stroke)
    return Scene(list(target.objects) + [obj], target.tool, target.tool_q)


def merge(a, b, c=None, *, name: str | None = None):
    """Merge two objects into one.

    `merge(obj_a, obj_b, name=...)` returns a SceneObject with the particles of both
    and the colour, shape and material of `obj_a`. `merge(scene, "a", "b", name=...)`
    returns a scene where "a" (renamed to `name` if given) holds both and "b" is gone.
    """
    if isinstance(a, Scene):
        scene, na, nb = a, b, c
        if na == nb:
            raise SceneError(f"merge: cannot merge object {na!r} with itself")
        oa, ob = scene.object(na), scene.object(nb)
        merged = merge(oa, ob, name=name or oa.name)
        objs = []
        for o in scene.objects:
            if o.name == na:
                objs.append(merged)
            elif o.name != nb:
                objs.append(o)
        return Scene(objs, scene.tool, scene.tool_q)
    if c is not None:
        raise SceneError("merge: give two objects, or a scene and two names")
    if not isinstance(a, SceneObject) or not isinstance(b, SceneObject):
        raise SceneError("merge: expected two SceneObjects, or a scene and two names")
    return a.replace(name=name or a.name, x=np.concatenate([a.x, b.x]))


def _split_labels(o: SceneObject, plane, components: bool, radius: float | None):
    if (plane is None) == (not components):
        raise SceneError("split: give either plane=(point, normal) or components=True")
    if plane is not None:
        if isinstance(plane, HalfSpace):
            hs = plane
        else:
            try:
                point, normal = plane
                hs = HalfSpace(point, normal)
            except (TypeError, ValueError) as e:
                raise SceneError(f"split: plane must be (point, normal): {e}") from None
        return (hs.sdf(o.x) >= 0.0).astype(int)
    from scipy.sparse.csgraph import connected_components as cc
    from scipy.spatial import cKDTree

    r = radius
    if r is None:
        # 1.5 times the median nearest-neighbour distance links a lattice's neighbours
        # (jittered spacing varies by at most a factor 2) but not two pieces cut apart.
        d, _ = cKDTree(o.x).query(o.x, k=2)
        r = 1.5 * float(np.median(d[:, 1]))
    graph = cKDTree(o.x).sparse_distance_matrix(cKDTree(o.x), r, output_type="coo_matrix")
    n_comp, labels = cc(graph, directed=False)
    if n_comp < 2:
        raise SceneError(f"split: object {o.name!r} is one connected piece (radius {r:.4f})")
    # the largest component keeps the name; every other particle goes to the second object
    sizes = np.bincount(labels)
    return (labels != int(np.argmax(sizes))).astype(int)


def split(
    target,
    *,
    name: str | None = None,
    plane=None,
    components: bool = False,
    radius: float | None = None,
    names: tuple[str, str] | None = None,
    color: str | None = None,
):
    """Split one object into two, by a plane or by connected components.

    Args:
        target: a SceneObject (returns a pair of objects) or a Scene with `name`
            (returns a scene where the object is replaced by its two parts, the second
            inserted right after the first).
        plane: (point, normal) or a `HalfSpace`: particles on the side the normal
            points to go to the second part.
        components: split by connected components instead: the largest keeps the first
            name, all the others form the second part.
        radius: neighbour distance for `components` (default: 1.5 x the median nearest
            neighbour distance).
        names: names of the two parts (default: (name, name + "_2")).
        color: colour of the second part (default: the same colour).
    """
    if isinstance(target, Scene):
        _require_name(target, name, "split")
        a, b = split(
            target.object(name),
            plane=plane,
            components=components,
            radius=radius,
            names=names,
            color=color,
        )
        objs = []
        for o in target.objects:
            objs.extend([a, b] if o.name == name else [o])
        return Scene(objs, target.tool, target.tool_q)
    if not isinstance(target, SceneObject):
        raise SceneError(f"split: expected a SceneObject or a Scene, got {type(target).__name__}")
    o = target
    labels = _split_labels(o, plane, components, radius)
    if labels.all() or not labels.any():
        raise SceneError(f"split: the plane does not cut object {o.name!r}; one part is empty")
    na, nb = names if names is not None else (o.name, o.name + "_2")
    if na == nb:
        raise SceneError(f"split: the two parts need different names, got {na!r} twice")
    a = o.replace(name=na, x=o.x[labels == 0])
    b = o.replace(name=nb, x=o.x[labels == 1], color=color or o.color)
    return a, b


def rename(target, new_name: str, *, name: str | None = None):
    """Give an object a new name (unique in its scene)."""
    _require_name(target, name, "rename")
    if not isinstance(new_name, str) or not new_name:
        raise SceneError(f"rename: new name must be a non-empty string, got {new_name!r}")
    if isinstance(target, Scene) and new_name != name and new_name in target.names:
        raise SceneError(f"rename: the scene already has an object named {new_name!r}")
    return _on_target(target, name, lambda o: o.replace(name=new_name), "rename")


def recolor(target, color: str, *, name: str | None = None):
    """Give an object a new colour from `PALETTE`."""
    _require_name(target, name, "recolor")
    if color not in PALETTE:
        raise SceneError(f"recolor: colour {color!r} is unknown; expected one of {sorted(PALETTE)}")
    return _on_target(target, name, lambda o: o.replace(color=color), "recolor")


def set_material(
    target,
    material: str,
    *,
    name: str | None = None,
    E: float | None = None,
    nu: float | None = None,
    yield_stress: float | None = None,
):
    """Give an object a material preset, with optional overrides of its parameters."""
    _require_name(target, name, "set_material")
    return _on_target(
        target,
        name,
        lambda o: o.replace(material=material, E=E, nu=nu, yield_stress=yield_stress),
        "set_material",
    )
