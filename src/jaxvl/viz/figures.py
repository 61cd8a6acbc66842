"""Composite pictures: a task's key-frame strip and "result vs goal".

Every panel of one figure is rendered with the same camera (one box framing all the
scenes involved), so positions compare across panels. Figures are (H, W, 3) uint8
images; `save_png` writes one.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxvl.viz.camera import make_camera
from jaxvl.viz.draw import Canvas, blank, paste
from jaxvl.viz.render import (
    auto_radius,
    render_points,
    render_scene,
    scene_bodies,
    scene_bounds,
    scene_labels,
)

_PANEL_BG = (255, 255, 255)


def task_floor(task) -> float:
    """The simulator floor height of a task (its `sim` config's lowest particle height)."""
    try:
        return float(task.sim_config().lower)
    except (AttributeError, TypeError, ValueError):
        return 0.0


def _camera_for(scenes, view, width, height, bounds):
    if isinstance(bounds, str):
        if bounds == "auto":
            bounds = scene_bounds(scenes)
        elif bounds == "workspace":
            bounds = None
        else:
            raise ValueError(f"bounds {bounds!r} is unknown; use 'workspace', 'auto' or a box")
    return make_camera(view, width, height, bounds)


def keyframe_strip(
    task_or_scenes,
    instructions=None,
    *,
    view="iso",
    panel_width: int = 360,
    panel_height: int = 280,
    bounds="auto",
    title: str | None = None,
    max_per_row: int = 4,
    floor_y: float | None = None,
) -> np.ndarray:
    """One panel per key frame, an arrow between consecutive panels with the stage's
    instruction written under it.

    Args:
        task_or_scenes: a `jaxvl.tasks.Task` (its key frames and stage instructions) or
            a list of scenes.
        instructions: one string per transition (len(scenes) - 1); taken from the
            task's stages when None and a task is given.
        view: camera preset.
        panel_width, panel_height: size of each rendered panel in pixels.
        bounds: "auto" (one box around every key frame), "workspace" or a box.
        title: a heading above the strip (the task's name and category by default).
        max_per_row: panels per row before the strip wraps to a new row.
        floor_y: height of the floor (a task's simulator floor, else 0, when None).

    Returns:
        (H, W, 3) uint8 image.
    """
    if hasattr(task_or_scenes, "keyframes"):
        task = task_or_scenes
        scenes = list(task.keyframes)
        if instructions is None:
            instructions = [st.instruction for st in task.stages]
        if title is None:
            title = f"{task.name} ({task.category})" if getattr(task, "category", "") else task.name
        if floor_y is None:
            floor_y = task_floor(task)
    else:
        scenes = list(task_or_scenes)
    if not scenes:
        raise ValueError("keyframe_strip needs at least one key frame")
    instructions = [""] * (len(scenes) - 1) if instructions is None else list(instructions)
    if len(instructions) != len(scenes) - 1:
        raise ValueError(
            f"{len(scenes)} key frames need {len(scenes) - 1} instructions, got {len(instructions)}"
        )
    if max_per_row < 1:
        raise ValueError(f"max_per_row must be >= 1, got {max_per_row}")
    cam = _camera_for(scenes, view, panel_width, panel_height, bounds)
    floor_y = 0.0 if floor_y is None else float(floor_y)
    panels = [
        render_scene(s, camera=cam, title=f"key frame {k}", axes=(k == 0), floor_y=floor_y)
        for k, s in enumerate(scenes)
    ]
    gap = int(panel_width * 0.55)
    text_size = 13
    n_rows = (len(scenes) + max_per_row - 1) // max_per_row
    per_row = min(len(scenes), max_per_row)
    width = per_row * panel_width + (per_row - 1) * gap + 2 * 12
    head = 40 if title else 8
    row_h = panel_height + 16
    height = head + n_rows * row_h + 8
    out = blank(width, height, _PANEL_BG)
    positions = []
    for k, img in enumerate(panels):
        r, c = divmod(k, max_per_row)
        x = 12 + c * (panel_width + gap)
        y = head + r * row_h
        paste(out, img, x, y)
        positions.append((x, y))
    canvas = Canvas(out)
    if title:
        canvas.text((width / 2, 10), title, 18, bold=True, anchor="ma")
    for k, (x, y) in enumerate(positions):
        canvas.rect((x - 1, y - 1, x + panel_width, y + panel_height), outline=(190, 190, 195))
    for k, text in enumerate(instructions):
        x, y = positions[k]
        r, c = divmod(k, max_per_row)
        if c == max_per_row - 1:
            # The next panel starts a new row: the arrow sits at this row's right end.
            ax0, ax1 = x + panel_width + 6, x + panel_width + gap - 6
        else:
            ax0, ax1 = x + panel_width + 10, x + panel_width + gap - 10
        ay = y + panel_height * 0.42
        canvas.arrow((ax0, ay), (ax1, ay), color=(70, 70, 80), width=4, head=14)
        canvas.text(((ax0 + ax1) / 2, ay - 24), f"stage {k}", 12, (90, 90, 100), bold=True,
                    anchor="mm")
        canvas.paragraph(((ax0 + ax1) / 2, ay + 14), text or "(no instruction yet)", gap - 12,
                         text_size, color=(30, 30, 40) if text else (150, 150, 150),
                         max_lines=max(1, (panel_height - int(ay - y) - 20) // 17))
    return canvas.array()


def _points_of(obj):
    """(x, rgb, labels, bodies) of a Scene or an (x, rgb) pair."""
    if hasattr(obj, "objects") and hasattr(obj, "positions"):
        return obj.positions(), obj.colors(), scene_labels(obj), scene_bodies(obj)
    try:
        x, rgb = obj
    except (TypeError, ValueError):
        raise TypeError(
            "expected a Scene or a pair (positions (n, 3), colours (n, 3)), "
            f"got {type(obj).__name__}"
        ) from None
    return np.asarray(x, np.float64).reshape(-1, 3), np.asarray(rgb, np.float64), [], []


def compare_image(
    result,
    goal,
    *,
    view="iso",
    panel_width: int = 420,
    panel_height: int = 320,
    bounds="auto",
    title: str | None = None,
    caption: str | None = None,
    floor_y: float = 0.0,
) -> np.ndarray:
    """Side-by-side pictures of a result and its goal, with the same camera.

    Args:
        result: the state reached: a Scene, or a pair (positions (n, 3), colours (n, 3)
            floats in [0, 1]).
        goal: the target key frame, in the same form.
        view: camera preset.
        panel_width, panel_height: size of each panel.
        bounds: "auto" (a box around both), "workspace" or a box.
        title: heading above the pictures.
        caption: a line under the pictures (e.g. "IoU 0.71, success").
        floor_y: height of the floor (the simulator's `cfg.lower`).

    Returns:
        (H, W, 3) uint8 image.
    """
    xr, cr, lr, br = _points_of(result)
    xg, cg, lg, bg = _points_of(goal)
    if isinstance(bounds, str) and bounds == "auto":
        allp = [p for p in (xr, xg) if len(p)]
        allp += [np.stack([b.pos - b.bounding_radius, b.pos + b.bounding_radius]) for b in br + bg]
        bounds = _box_around(np.concatenate(allp)) if allp else None
    cam = _camera_for([], view, panel_width, panel_height,
                      "workspace" if bounds is None else bounds)
    radius = auto_radius(xg if len(xg) > 1 else xr)
    left = render_points(xr, cr, camera=cam, radius=radius, bodies=br, labels=lr, title="result",
                         floor_y=floor_y)
    right = render_points(xg, cg, camera=cam, radius=radius, bodies=bg, labels=lg, title="goal",
                          axes=False, floor_y=floor_y)
    head = 36 if title else 6
    foot = 30 if caption else 6
    width = 2 * panel_width + 3 * 10
    out = blank(width, head + panel_height + foot, _PANEL_BG)
    paste(out, left, 10, head)
    paste(out, right, 20 + panel_width, head)
    canvas = Canvas(out)
    if title:
        canvas.text((width / 2, 8), title, 18, bold=True, anchor="ma")
    if caption:
        canvas.text((width / 2, head + panel_height + 7), caption, 14, (40, 40, 50), anchor="ma")
    return canvas.array()


def _box_around(points: np.ndarray, pad: float = 0.06, min_size: float = 0.35):
    lo, hi = points.min(0) - pad, points.max(0) + pad
    lo[1] = 0.0
    grow = np.maximum(min_size - (hi - lo), 0.0) / 2
    lo, hi = lo - grow, hi + grow
    lo[1] = 0.0
    return np.clip(lo, -0.1, 1.1), np.clip(hi, -0.1, 1.1)


def save_png(img: np.ndarray, path) -> Path:
    """Write an (H, W, 3) uint8 image as PNG to `path`, a name ending in .png (parent
    folders are created)."""
    import imageio.v3 as iio

    img = np.asarray(img)
    if img.ndim != 3 or img.shape[2] not in (3, 4) or img.dtype != np.uint8:
        raise ValueError(f"expected an (H, W, 3) uint8 image, got {img.shape} {img.dtype}")
    path = Path(path)
    if path.suffix.lower() != ".png":  # PNG bytes under another name mislead every viewer
        raise ValueError(f"image file {path} must end in .png")
    path.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(path, img, extension=".png")
    return path
