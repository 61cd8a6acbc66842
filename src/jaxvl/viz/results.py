"""Pictures of files on disk: task directories, solve results, position archives.

What `jaxvl render` and `jaxvl solve` draw:
- a task directory (holding `task.json`): its key-frame strip (or one key frame);
- a results directory (`jaxvl solve` output, holding `final_state.npz`, optionally
  `summary.json`): the final state next to the goal; a committed result keeps no
  `final_state.npz` (it is not tracked), so its last stage's `solution.npz` (`x_final`,
  `x_goal`) is drawn instead;
- any `.npz` with an array `x`: (n, 3) positions drawn as one picture (next to `x_goal`
  when present), or (T+1, n, 3) a trajectory drawn as an animation. Colours come from
  `colors` ((n, 3), floats in [0, 1] or uint8) when present, else from `object_ids`
  (one palette colour per object), else one colour.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np

from jaxvl.scene.core import PALETTE
from jaxvl.viz.figures import compare_image, keyframe_strip, save_png
from jaxvl.viz.render import render_points, render_scene

_ID_COLORS = ("red", "blue", "green", "yellow", "purple", "orange", "cyan", "pink", "brown")


def npz_colors(arrays: dict, n: int) -> np.ndarray:
    """(n, 3) float colours of a positions archive (see the module docstring)."""
    if "colors" in arrays:
        c = np.asarray(arrays["colors"])
        if c.shape != (n, 3):
            raise ValueError(f"colors of shape {c.shape} do not match {n} particles")
        return c.astype(np.float64) / 255.0 if c.dtype == np.uint8 else c.astype(np.float64)
    if "object_ids" in arrays:
        ids = np.asarray(arrays["object_ids"]).reshape(-1)
        if ids.shape != (n,):
            raise ValueError(f"object_ids of shape {ids.shape} do not match {n} particles")
        table = np.array([PALETTE[_ID_COLORS[i % len(_ID_COLORS)]] for i in range(ids.max() + 1)])
        return table[ids]
    return np.tile(np.asarray(PALETTE["orange"]), (n, 1))


def find_npz(path) -> Path:
    """The positions archive of `path`: the file itself, `final_state.npz` in a
    directory, else its last stage's `stage_*/solution.npz`, else the only `.npz` of the
    directory that holds an `x` array."""
    path = Path(path)
    if path.is_file():
        return path
    if not path.is_dir():
        raise FileNotFoundError(f"{path} does not exist")
    if (path / "final_state.npz").is_file():
        return path / "final_state.npz"
    stages = sorted(path.glob("stage_[0-9]*/solution.npz"))
    if stages:
        return stages[-1]
    found = []
    for p in sorted(path.glob("*.npz")):
        try:
            with np.load(p, allow_pickle=False) as z:
                if "x" in z.files:
                    found.append(p)
        except (OSError, ValueError, EOFError, zipfile.BadZipFile):
            continue  # not a readable archive: not one of the candidates
    if len(found) != 1:
        what = "no" if not found else f"{len(found)}"
        raise FileNotFoundError(
            f"{path}: {what} .npz files with positions 'x' (need final_state.npz, or exactly one; "
            f"a task directory needs task.json)"
        )
    return found[0]


def _trajectory_title(npz: Path) -> str:
    """"<task> stage K (<method>)" for a stage's trajectory.npz in a results directory
    (from the summary.json above it), else the file's stem."""
    import re

    m = re.fullmatch(r"stage_(\d+)", npz.parent.name)
    f = npz.parent.parent / "summary.json"
    if m and f.is_file():
        try:
            s = json.loads(f.read_text())
            return f"{s['task']} stage {int(m.group(1))} ({s['method']})"
        except (OSError, ValueError, TypeError, KeyError):
            pass
    return npz.stem


def _caption(results_dir: Path) -> str | None:
    f = results_dir / "summary.json"
    if not f.is_file():
        return None
    try:
        s = json.loads(f.read_text())
        fin = s.get("final", {})
        iou = fin.get("iou")
        parts = [f"task {s.get('task', '?')}", f"method {s.get('method', '?')}"]
        if iou is not None:
            parts.append(f"final IoU {float(iou):.3f}")
        if "success" in fin:
            parts.append("success" if fin["success"] else "not solved")
        return ", ".join(parts)
    except (OSError, ValueError, TypeError, AttributeError):
        return None


def trajectory_tools(arrays: dict, n_frames: int) -> tuple[list | None, list | None]:
    """The tool to draw in each frame of a stage's trajectory.npz, from its `tool_<j>` and
    `tool_q_<j>` (one pair per sub-stage, in the order of its frames): (names, poses), one
    per frame, or (None, None) when the archive has none (those written before they were
    kept, or a plain positions archive) or they do not add up to its frames."""
    names, poses = [], []
    j = 0
    while f"tool_{j}" in arrays and f"tool_q_{j}" in arrays:
        q = np.asarray(arrays[f"tool_q_{j}"])
        names += [str(arrays[f"tool_{j}"])] * len(q)
        poses += list(q)
        j += 1
    if not names or len(names) != n_frames:
        return None, None
    return names, poses


def render_result(path, out=None, *, view: str = "iso"):
    """Render a results directory or positions archive (see the module docstring).

    Args:
        path: a results directory or an `.npz` file.
        out: output file (.png; .gif/.mp4 for trajectories); default
            `<dir>/final_vs_goal.png` (or `<dir>/final_state.png` without a goal,
            `<dir>/trajectory.gif` for a trajectory).
        view: camera preset.

    Returns:
        The path written.
    """
    from jaxvl.solve.io import read_npz
    from jaxvl.viz.video import save_trajectory

    npz = find_npz(path)
    arrays = read_npz(npz)  # UnreadableFileError names a file that is cut short or not an .npz
    if "x" not in arrays and "x_final" in arrays:  # a stage's solution.npz
        arrays["x"] = arrays["x_final"]
    if "x" not in arrays:
        raise ValueError(f"{npz}: no positions (an array 'x' or 'x_final')")
    x = np.asarray(arrays["x"], np.float64)
    if not np.isfinite(x).all():  # a NaN from a diverged rollout has no place on a picture
        bad = np.argwhere(~np.isfinite(x))[0]
        where = (f"frame {bad[0]}, particle {bad[1]}" if x.ndim == 3 else f"particle {bad[0]}")
        n_bad = int((~np.isfinite(x)).sum())
        raise ValueError(f"{npz}: positions 'x' hold NaN or inf ({n_bad} of {x.size} values, "
                         f"the first at {where})")
    # pictures and the caption belong to the results directory, not to a stage's folder
    base = Path(path) if Path(path).is_dir() else npz.parent
    if x.ndim == 3 and x.shape[-1] == 3:
        rgb = npz_colors(arrays, x.shape[1])
        out = Path(out) if out is not None else base / "trajectory.gif"
        floor_y = float(np.clip(x[0, :, 1].min(), 0.0, 0.1)) if x.shape[1] else 0.0
        tool, tool_q = trajectory_tools(arrays, x.shape[0])
        return save_trajectory(x, rgb, out, view=view, title=_trajectory_title(npz),
                               floor_y=floor_y, tool=tool, tool_q=tool_q)
    if x.ndim != 2 or x.shape[1] != 3:
        raise ValueError(f"{npz}: x must be (n, 3) or (T+1, n, 3), got {x.shape}")
    rgb = npz_colors(arrays, x.shape[0])
    caption = _caption(base)
    # An archive does not carry the simulator's config; its floor holds the lowest
    # particle of a settled scene, so the floor is drawn there (never above 0.1, the
    # highest floor of the presets, nor below 0).
    lowest = [float(x[:, 1].min())] if len(x) else []
    if "x_goal" in arrays and np.asarray(arrays["x_goal"]).size:
        lowest.append(float(np.asarray(arrays["x_goal"])[..., 1].min()))
    floor_y = float(np.clip(min(lowest), 0.0, 0.1)) if lowest else 0.0
    if "x_goal" in arrays:
        xg = np.asarray(arrays["x_goal"], np.float64).reshape(-1, 3)
        rg = rgb if xg.shape[0] == x.shape[0] else np.tile(np.asarray(PALETTE["grey"]),
                                                           (xg.shape[0], 1))
        img = compare_image((x, rgb), (xg, rg), view=view, title="final state vs goal",
                            caption=caption, floor_y=floor_y)
        out = Path(out) if out is not None else base / "final_vs_goal.png"
    else:
        img = render_points(x, rgb, view=view, title=caption or npz.stem, floor_y=floor_y)
        out = Path(out) if out is not None else base / "final_state.png"
    return save_png(img, out)


def render_task(path, out=None, *, view: str = "iso", frame: int | None = None) -> Path:
    """Render a task directory: its key-frame strip, or key frame `frame` alone.

    Default output: `<task name>_keyframes.png` (or `_frame<K>.png`) in the current
    directory (a task directory is left untouched).
    """
    from jaxvl.tasks import load_task
    from jaxvl.viz.figures import task_floor

    task = load_task(path)
    if frame is None:
        img = keyframe_strip(task, view=view)
        default = f"{task.name}_keyframes.png"
    else:
        if not 0 <= int(frame) < len(task.keyframes):
            raise ValueError(f"task {task.name!r} has key frames 0..{len(task.keyframes) - 1}, "
                             f"not {frame}")
        img = render_scene(task.keyframes[int(frame)], view=view, bounds="auto",
                           title=f"{task.name}: key frame {frame}", floor_y=task_floor(task))
        default = f"{task.name}_frame{int(frame)}.png"
    return save_png(img, Path(out) if out is not None else Path(default))
