"""A plain-text description of a scene, for prompts and for people.

`describe(scene)` lists every object (name, colour, shape, material, size as its
bounding box, centre) and then the relations between each pair: left / right
(x), below / above (y), in front of / behind (z; front = small z). The wording is
fixed and the numbers are rounded to two decimals, so the same scene always gives the
same text (prompt caches key on it).

A relation along an axis holds when the two centroids differ along it by more than a
quarter of the mean of the two objects' extents on that axis (and by at least
`MIN_GAP`): side by side objects are "left of" each other, a cube lying on a mat is
"above" it, two balls at the same height are neither above nor below.
"""

from __future__ import annotations

import numpy as np

from jaxvl.scene.core import Scene, SceneError

MIN_GAP = 0.01  # centroid differences below this (a third of a 32^3 cell) are "level"

_AXIS_WORDS = (
    ("to the left of", "to the right of"),
    ("below", "above"),
    ("in front of", "behind"),
)


def _fmt(v: float) -> str:
    s = f"{v:.2f}"
    return "0.00" if s == "-0.00" else s


def relations(scene: Scene, a: str, b: str) -> list[str]:
    """Words that say where object `a` is relative to object `b` (possibly empty)."""
    xa, xb = scene.object(a).x, scene.object(b).x
    if xa.shape[0] == 0 or xb.shape[0] == 0:
        raise SceneError(f"cannot relate empty objects ({a!r}, {b!r})")
    ca, cb = xa.mean(axis=0), xb.mean(axis=0)
    ea, eb = np.ptp(xa, axis=0), np.ptp(xb, axis=0)
    words = []
    for k, (neg, pos) in enumerate(_AXIS_WORDS):
        gap = max(0.25 * 0.5 * float(ea[k] + eb[k]), MIN_GAP)
        d = float(ca[k] - cb[k])
        if d < -gap:
            words.append(neg)
        elif d > gap:
            words.append(pos)
    return words


def _join(words: list[str]) -> str:
    if len(words) == 1:
        return words[0]
    return ", ".join(words[:-1]) + " and " + words[-1]


def describe(scene: Scene) -> str:
    """Deterministic prompt text: objects with colour, shape, size, centre; pair relations."""
    if not isinstance(scene, Scene):
        raise SceneError(f"describe: expected a Scene, got {type(scene).__name__}")
    lines = [
        (
            "Coordinates: unit cube, x from left to right, y up, z from front to back "
            "(front = small z)."
        ),
        f"Objects ({len(scene.objects)}):",
    ]
    for i, o in enumerate(scene.objects):
        if o.n == 0:
            lines.append(f"{i + 1}. '{o.name}': a {o.color} {o.shape} with no particles.")
            continue
        lo, hi = o.x.min(axis=0), o.x.max(axis=0)
        size = hi - lo
        c = o.x.mean(axis=0)
        lines.append(
            f"{i + 1}. '{o.name}': a {o.color} {o.shape} of {o.material}, "
            f"{_fmt(size[0])} wide x {_fmt(size[1])} tall x {_fmt(size[2])} deep, "
            f"centred at ({_fmt(c[0])}, {_fmt(c[1])}, {_fmt(c[2])}), {o.n} particles."
        )
    pairs = []
    names = scene.names
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            if scene.objects[i].n == 0 or scene.objects[j].n == 0:
                continue
            words = relations(scene, names[i], names[j])
            if words:
                pairs.append(f"- '{names[i]}' is {_join(words)} '{names[j]}'.")
            else:
                pairs.append(f"- '{names[i]}' and '{names[j]}' are at about the same place.")
    if pairs:
        lines.append("Relations:")
        lines.extend(pairs)
    if scene.tool is not None:
        lines.append(f"Tool: {scene.tool}.")
    return "\n".join(lines)
