"""Scenes: objects as particle sets, builders, edit operators, checks, descriptions.

See `jaxvl.scene.core` for the data model, `builders` for the primitives (jittered-grid
sampling at a configurable density), `edits` for the GUI's edit operators, `validate`
for the validity checks and `describe` for the prompt text of a scene.
"""

from jaxvl.scene.builders import (
    DENSITY,
    box,
    cube,
    cylinder,
    from_mesh,
    mat,
    resolve_density,
    rope,
    sample_shape,
    spacing,
    sphere,
)
from jaxvl.scene.core import PALETTE, Scene, SceneError, SceneObject, material_preset
from jaxvl.scene.describe import describe, relations
from jaxvl.scene.edits import (
    carve,
    draw,
    merge,
    move,
    recolor,
    rename,
    rotate,
    scale,
    set_material,
    split,
)
from jaxvl.scene.shapes import Box, Cylinder, HalfSpace, MeshShape, Sphere, Tube
from jaxvl.scene.validate import (
    check_domain,
    check_overlap,
    check_rest,
    domain_bounds,
    object_spacing,
    rest_displacement,
    validate,
)

__all__ = [
    "DENSITY",
    "PALETTE",
    "Box",
    "Cylinder",
    "HalfSpace",
    "MeshShape",
    "Scene",
    "SceneError",
    "SceneObject",
    "Sphere",
    "Tube",
    "box",
    "carve",
    "check_domain",
    "check_overlap",
    "check_rest",
    "cube",
    "cylinder",
    "describe",
    "domain_bounds",
    "draw",
    "from_mesh",
    "mat",
    "material_preset",
    "merge",
    "move",
    "object_spacing",
    "recolor",
    "relations",
    "rename",
    "resolve_density",
    "rest_displacement",
    "rope",
    "rotate",
    "sample_shape",
    "scale",
    "set_material",
    "spacing",
    "sphere",
    "split",
    "validate",
]
