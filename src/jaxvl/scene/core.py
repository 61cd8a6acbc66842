"""Scenes: soft objects as named particle sets, plus the tool.

A `SceneObject` is a set of particles (positions in the unit cube, y up, x left to
right, z front to back) with a name, a colour name from `PALETTE`, a shape word
(rope, sphere, cube, box, cylinder, mat, mesh, ...) and a material preset name from
`jaxvl.sim.MATERIALS`. A `Scene` is an ordered list of objects plus an optional tool
name and pose. Object identity is the object's index in the list; it persists across
the key frames of a task (the same names in the same order).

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


@dataclasses.dataclass
class SceneObject:
    """One soft object. x: (n, 3) float32 particle positions."""

    name: str
    color: str
    shape: str
    material: str
    x: np.ndarray

    def __post_init__(self):
        self.x = np.asarray(self.x, dtype=np.float32).reshape(-1, 3)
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

    def replace(self, **changes) -> "SceneObject":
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
        return np.concatenate(
            [np.full(o.n, i, np.int32) for i, o in enumerate(self.objects)]
        ) if self.objects else np.zeros((0,), np.int32)

    def colors(self) -> np.ndarray:
        """(n, 3) float32 RGB per particle."""
        return np.concatenate(
            [np.tile(np.asarray(o.rgb, np.float32), (o.n, 1)) for o in self.objects]
        ) if self.objects else np.zeros((0, 3), np.float32)

    def material_names(self) -> list[str]:
        return [o.material for o in self.objects]

    def index(self, name: str) -> int:
        for i, o in enumerate(self.objects):
            if o.name == name:
                return i
        raise SceneError(f"no object named {name!r}; the scene has {self.names}")

    def object(self, name: str) -> SceneObject:
        return self.objects[self.index(name)]

    def with_positions(self, x: np.ndarray) -> "Scene":
        """The same objects with new flat positions (n, 3) (e.g. after simulation)."""
        x = np.asarray(x, np.float32)
        if x.shape != (self.n, 3):
            raise SceneError(f"positions of shape {x.shape} do not fit a scene of {self.n} particles")
        out, start = [], 0
        for o in self.objects:
            out.append(o.replace(x=x[start : start + o.n]))
            start += o.n
        return Scene(out, self.tool, self.tool_q)

    def replace(self, **changes) -> "Scene":
        return dataclasses.replace(self, **changes)
