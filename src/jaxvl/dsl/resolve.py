"""Object descriptions -> object indices of a scene.

A description is a string such as ``"blue rope"``, ``"left white mat"``, ``"top left
mat"``, ``"ropes"``, ``"all"`` or an object's exact name. It is resolved against the
scene the stage starts from:

1. ``"all"`` (also ``"everything"``, ``"all objects"``) is every object.
2. An exact object name (case-insensitive; spaces and underscores are the same) is that
   object.
3. Otherwise the description is split into words. Filler words (``the``, ``a``, ``of``,
   ``object``, ...) are skipped. Position words (``left right front back top bottom``,
   also ``upper lower leftmost ...``) are kept apart. Every other word must match each
   selected object by its colour (a `jaxvl.scene.PALETTE` name; ``gray`` = ``grey``),
   its shape word (with synonyms: cube/box/block, sphere/ball, mat/sheet) or a word of
   its name. A plural word (``ropes``) or ``all``/``both`` makes the description plural.
4. Position words then pick among the candidates by their centroids (x left to right,
   y up, z front to back): each word but the last keeps the candidates on its side of
   the midpoint of the candidates' range; the last keeps the single extreme one (for a
   plural description, the side of the midpoint). A singular description that still
   matches several objects is ambiguous.

Failures are `DSLError`s of kind ``unknown_object`` or ``ambiguous_object`` whose
message lists the objects that exist (name, colour, shape).
"""

from __future__ import annotations

import re

import numpy as np

from jaxvl.dsl.errors import DSLError
from jaxvl.scene import PALETTE, Scene

ALL_WORDS = frozenset({"all", "everything", "every", "both", "each"})
FILLER_WORDS = frozenset(
    {"the", "a", "an", "of", "one", "object", "objects", "thing", "things", "shape",
     "shapes", "piece", "pieces", "part", "and", "on", "side", "in", "at"}
)
PLURAL_FILLERS = frozenset({"objects", "things", "shapes", "pieces"})
# word -> (axis, sign): sign +1 picks the largest coordinate.
POSITION_WORDS = {
    "left": (0, -1), "right": (0, 1),
    "bottom": (1, -1), "lower": (1, -1), "low": (1, -1),
    "top": (1, 1), "upper": (1, 1), "up": (1, 1), "high": (1, 1),
    "front": (2, -1), "back": (2, 1), "rear": (2, 1),
}
SHAPE_SYNONYMS = (
    frozenset({"box", "cube", "block", "cuboid"}),
    frozenset({"sphere", "ball"}),
    frozenset({"mat", "sheet", "pad"}),
    frozenset({"rope", "string", "cord"}),
    frozenset({"cylinder", "pillar", "column"}),
)
COLOUR_SYNONYMS = {"gray": "grey"}

# Centroids closer than this (unit-cube lengths) along an axis count as tied: a position
# word cannot tell such objects apart.
_TIE = 1e-4


def object_list(scene: Scene) -> str:
    """The objects of a scene in words, for error messages."""
    if not scene.objects:
        return "the scene has no objects"
    items = [f"{o.name!r} ({o.color} {o.shape})" for o in scene.objects]
    return "objects in the scene: " + ", ".join(items)


def _words(text: str) -> list[str]:
    return [w for w in re.split(r"[\s_\-,.']+", text.lower()) if w]


def _shape_words(shape: str) -> set[str]:
    out = {shape.lower()}
    for group in SHAPE_SYNONYMS:
        if shape.lower() in group:
            out |= group
    return out


def _object_words(obj) -> set[str]:
    colour = obj.color.lower()
    words = {colour} | _shape_words(obj.shape) | set(_words(obj.name))
    for k, v in COLOUR_SYNONYMS.items():
        if v == colour:
            words.add(k)
    return words


def _singulars(word: str) -> list[str]:
    """The singulars an English plural may have, most likely first: "boxes" -> box,
    "ropes" -> rope (not "rop"), "spheres" -> sphere, "cubes" -> cube."""
    out = []
    if word.endswith("s") and len(word) > 2:
        out.append(word[:-1])
    if word.endswith("es") and len(word) > 3:
        out.append(word[:-2])
    return out


def resolve(desc: str, scene: Scene, line: int = 0, column: int = 0) -> tuple[int, ...]:
    """Indices (into `scene.objects`) of the objects a description names.

    Args:
        desc: the description.
        scene: the scene to resolve against.
        line, column: position of the description, for errors.

    Returns:
        A non-empty tuple of object indices in scene order.

    Raises:
        DSLError: ``unknown_object`` when nothing matches, ``ambiguous_object`` when a
            singular description matches several objects.
    """
    objs = scene.objects
    if not objs:
        raise DSLError("unknown_object", f"{desc!r} names no object: the scene is empty",
                       line, column)
    key = " ".join(_words(desc))
    if not key:
        raise DSLError("unknown_object", f"the description {desc!r} is empty; "
                       f"{object_list(scene)}", line, column)
    # An object's own name, exactly as written, names it before anything else does: of
    # "Dough" and "dough", "dough" is the second; "red cube" is the object so named even
    # where `red_cube` spells the same words; an object named "all" is that object.
    exact = [i for i, o in enumerate(objs) if o.name == desc]
    if len(exact) == 1:
        return (exact[0],)
    if key in ("all", "everything", "all objects", "all the objects", "all things"):
        return tuple(range(len(objs)))
    for i, o in enumerate(objs):
        if " ".join(_words(o.name)) == key and key:
            return (i,)

    plural = False
    positions: list[str] = []
    cands = list(range(len(objs)))
    obj_words = [_object_words(o) for o in objs]
    for word in _words(desc):
        if word in ALL_WORDS:
            plural = True
            continue
        if word in FILLER_WORDS:
            plural = plural or word in PLURAL_FILLERS
            continue
        base = word[:-4] if word.endswith("most") and word[:-4] in POSITION_WORDS else word
        if base in POSITION_WORDS:
            positions.append(base)
            continue
        match = [i for i in range(len(objs)) if word in obj_words[i]]
        if not match:
            for single in _singulars(word):
                match = [i for i in range(len(objs)) if single in obj_words[i]]
                if match:
                    plural = True
                    break
        if not match and COLOUR_SYNONYMS.get(word, word) in PALETTE:
            raise DSLError("unknown_object", f"no object matches {desc!r}: no object is "
                           f"{word}; {object_list(scene)}", line, column)
        if not match:
            raise DSLError(
                "unknown_object",
                f"no object matches {desc!r}: the word {word!r} is not a name, colour, shape "
                f"or position word of any object; {object_list(scene)}",
                line,
                column,
            )
        cands = [i for i in cands if i in match]
        if not cands:
            raise DSLError(
                "unknown_object",
                f"no object matches all of {desc!r}; {object_list(scene)}",
                line,
                column,
            )
    centroids = np.stack([np.asarray(o.x, np.float64).mean(0) if o.n else np.zeros(3)
                          for o in objs])
    for k, word in enumerate(positions):
        if len(cands) <= 1:
            break
        axis, sign = POSITION_WORDS[word]
        coord = sign * centroids[cands, axis]
        last = k == len(positions) - 1
        if last and not plural:
            best = coord.max()
            cands = [c for c, v in zip(cands, coord) if v >= best - _TIE]
        else:
            mid = 0.5 * (coord.max() + coord.min())
            if coord.max() - coord.min() > _TIE:
                cands = [c for c, v in zip(cands, coord) if v > mid]
    if len(cands) > 1 and not plural:
        names = ", ".join(f"{objs[i].name!r} ({objs[i].color} {objs[i].shape})" for i in cands)
        raise DSLError(
            "ambiguous_object",
            f"{desc!r} matches {len(cands)} objects: {names}; add a colour, shape or position "
            f"word, or use a plural or 'all' to mean all of them; {object_list(scene)}",
            line,
            column,
        )
    return tuple(sorted(cands))

