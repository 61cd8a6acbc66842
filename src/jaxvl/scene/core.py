"""Scenes: soft objects as named particle sets, plus the tool.

A `SceneObject` is a set of particles (positions in the unit cube, y up, x left to
right, z front to back) with a name, a colour name from `PALETTE`, a shape word
(rope, sphere, cube, box, cylinder, mat, mesh, ...) and a material preset name from
`jaxvl.sim.MATERIALS`. A `Scene` is an ordered list of objects plus an optional tool
name and pose. Object identity is the object's index in the list; it persists across
the key frames of a task (the same names in the same order).

Materials: an object names a preset of `jaxvl.sim.MATERIALS` and may override any of
its three parameters (`E`, `nu`, `yield_stress`, e.g. yield 2 for dough that a knife
should cut easily); the overrides are constant over the object. `material_arrays()`
gives the per-particle (E, nu, yield_stress) arrays and `materials()` the simulator's
`Materials` pytree.

Scenes are host-side data (NumPy); `positions()` and `object_ids()` give the flat
arrays the simulator and the DSL work on.
"""

from __future__ import annotations

import dataclasses

import numpy as np

PALETTE: dict[str, tuple[float, float, float]] = {
    "red": (0.85, 0.2, 0.2),
    "green": (0.25, 0.7, 0.3),
    "blue": (0.2, 0.4, 0.9),
    "yellow": (0.95, 0.85, 0.25),
    "orange": (0.95, 0.55, 0.15),
    "purple": (0.6, 0.3, 0.8),
    "pink": (0.95, 0.55, 0.75),
    "white": (0.92, 0.92, 0.92),
    "black": (0.15, 0.15, 0.15),
    "grey": (0.55, 0.55, 0.55),
    "brown": (0.55, 0.35, 0.2),
    "cyan": (0.2, 0.8, 0.85),
}


class SceneError(ValueError):
    """An invalid scene or edit: says which object and what is wrong."""


def material_preset(name: str):
    """The simulator preset called `name` (SceneError listing the presets if unknown)."""
    from jaxvl.sim.materials import MATERIALS

    if name not in MATERIALS:
        raise SceneError(f"material {name!r} is unknown; expected one of {sorted(MATERIALS)}")
    return MATERIALS[name]


@dataclasses.dataclass
class SceneObject:
    """One soft object.

    Attributes:
        name: unique name in its scene.
        color: a colour name of `PALETTE`.
        shape: a shape word for descriptions (rope, sphere, box, cube, mat, ...).
        material: a preset name of `jaxvl.sim.MATERIALS`.
        x: (n, 3) float32 particle positions.
        E, nu, yield_stress: optional overrides of the preset's parameters (None = preset).
    """

    name: str
    color: str
    shape: str
    material: str
    x: np.ndarray
    E: float | None = None
    nu: float | None = None
    yield_stress: float | None = None

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise SceneError(f"an object needs a non-empty string name, got {self.name!r}")
        if not isinstance(self.shape, str) or not self.shape:
            raise SceneError(f"object {self.name!r}: shape must be a non-empty string")
        x = np.asarray(self.x, dtype=np.float32)
        if x.size % 3 != 0 or (x.ndim == 2 and x.shape[1] != 3):
            raise SceneError(f"object {self.name!r}: positions of shape {x.shape} are not (n, 3)")
        self.x = x.reshape(-1, 3)
        if not np.all(np.isfinite(self.x)):
            raise SceneError(f"object {self.name!r}: positions contain NaN or inf")
        material_preset(self.material)
        for field in ("E", "nu", "yield_stress"):
            v = getattr(self, field)
            if v is not None:
                v = float(v)
                if not np.isfinite(v) or v < 0 or (field == "nu" and v >= 0.5):
                    raise SceneError(f"object {self.name!r}: {field}={v!r} is out of range")
                setattr(self, field, v)
        if self.color not in PALETTE:
            raise SceneError(
                f"object {self.name!r}: colour {self.color!r} is unknown; "
                f"expected one of {sorted(PALETTE)}"
            )

    @property
    def n(self) -> int:
        return int(self.x.shape[0])

    @property
    def rgb(self) -> tuple[float, float, float]:
        return PALETTE[self.color]

    @property
    def material_params(self) -> tuple[float, float, float]:
        """(E, nu, yield_stress) of this object: the preset with the overrides applied."""
        p = material_preset(self.material)
        return (
            float(p.E if self.E is None else self.E),
            float(p.nu if self.nu is None else self.nu),
            float(p.yield_stress if self.yield_stress is None else self.yield_stress),
        )

    def replace(self, **changes) -> SceneObject:
        return dataclasses.replace(self, **changes)


@dataclasses.dataclass
class Scene:
    """An ordered list of objects plus the tool (name and pose vector), if any."""

    objects: list[SceneObject]
    tool: str | None = None
    tool_q: np.ndarray | None = None

    def __post_init__(self):
        names = [o.name for o in self.objects]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise SceneError(f"object names must be unique; repeated: {dup}")
        if self.tool_q is not None:
            self.tool_q = np.asarray(self.tool_q, dtype=np.float32)

    @property
    def names(self) -> list[str]:
        return [o.name for o in self.objects]

    @property
    def n(self) -> int:
        return sum(o.n for o in self.objects)

    def positions(self) -> np.ndarray:
        """(n, 3) float32 positions of all particles, object after object."""
        if not self.objects:
            return np.zeros((0, 3), np.float32)
        return np.concatenate([o.x for o in self.objects], axis=0)

    def object_ids(self) -> np.ndarray:
        """(n,) int32: the index of each particle's object."""
        return (
            np.concatenate([np.full(o.n, i, np.int32) for i, o in enumerate(self.objects)])
            if self.objects
            else np.zeros((0,), np.int32)
        )

    def colors(self) -> np.ndarray:
        """(n, 3) float32 RGB per particle."""
        return (
            np.concatenate([np.tile(np.asarray(o.rgb, np.float32), (o.n, 1)) for o in self.objects])
            if self.objects
            else np.zeros((0, 3), np.float32)
        )

    def material_names(self) -> list[str]:
        return [o.material for o in self.objects]

    def material_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(E, nu, yield_stress): three (n,) float32 arrays, object after object."""
        cols = [[], [], []]
        for o in self.objects:
            for k, v in enumerate(o.material_params):
                cols[k].append(np.full(o.n, v, np.float32))
        return tuple(np.concatenate(c) if c else np.zeros((0,), np.float32) for c in cols)

    def materials(self):
        """The simulator's per-particle `jaxvl.sim.Materials` of this scene."""
        import jax.numpy as jnp

        from jaxvl.sim.materials import Materials

        E, nu, ys = self.material_arrays()
        return Materials(E=jnp.asarray(E), nu=jnp.asarray(nu), yield_stress=jnp.asarray(ys))

    def index(self, name: str) -> int:
        for i, o in enumerate(self.objects):
            if o.name == name:
                return i
        raise SceneError(f"no object named {name!r}; the scene has {self.names}")

    def object(self, name: str) -> SceneObject:
        return self.objects[self.index(name)]

    def with_positions(self, x: np.ndarray) -> Scene:
        """The same objects with new flat positions (n, 3) (e.g. after simulation)."""
        x = np.asarray(x, np.float32)
        if x.shape != (self.n, 3):
            raise SceneError(
                f"positions of shape {x.shape} do not fit a scene of {self.n} particles"
            )
        out, start = [], 0
        for o in self.objects:
            out.append(o.replace(x=x[start : start + o.n]))
            start += o.n
        return Scene(out, self.tool, self.tool_q)

    def replace(self, **changes) -> Scene:
        return dataclasses.replace(self, **changes)
