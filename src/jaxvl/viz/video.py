"""Trajectories to frames, GIF and MP4.

A trajectory is the simulator's `Trajectory` (x: (T+1, n, 3), tool_q: (T+1, pose_dim))
or plain arrays. Every frame is rendered with one camera framing all frames, so the
motion reads without the picture jumping. MP4 needs the `imageio-ffmpeg` package; when
it is missing, `save_video` writes a GIF next to the requested name and says so (a
warning and the returned path).
"""

from __future__ import annotations

import importlib.util
import warnings
from pathlib import Path

import numpy as np

from jaxvl.viz.camera import make_camera
from jaxvl.viz.render import auto_radius, render_points, tool_bodies


def has_mp4() -> bool:
    """Whether MP4 can be written (imageio-ffmpeg is installed)."""
    return importlib.util.find_spec("imageio_ffmpeg") is not None


def _trajectory_bounds(pts: np.ndarray, pad: float = 0.06, min_size: float = 0.35):
    lo = pts.min(0) - pad
    hi = pts.max(0) + pad
    lo[1] = 0.0
    grow = np.maximum(min_size - (hi - lo), 0.0) / 2
    lo, hi = lo - grow, hi + grow
    lo[1] = 0.0
    return np.clip(lo, -0.1, 1.1), np.clip(hi, -0.1, 1.1)


def trajectory_frames(
    x,
    rgb,
    *,
    tool: str | None = None,
    tool_q=None,
    view="iso",
    width: int = 480,
    height: int = 360,
    every: int = 1,
    bounds="auto",
    title: str | None = None,
    floor_y: float = 0.0,
) -> list[np.ndarray]:
    """Render each frame of a trajectory.

    Args:
        x: (T+1, n, 3) particle positions per frame (or a `Trajectory`, whose `x` and
            `tool_q` are used).
        rgb: (n, 3) float colours (e.g. `scene.colors()`).
        tool: tool name to draw, with `tool_q`; or one name per frame (None: no tool in
            that frame), for a trajectory whose stages use different tools.
        tool_q: (T+1, pose_dim) tool poses per frame; with one name per frame, one pose
            per frame (their sizes may differ from tool to tool).
        view: camera preset.
        width, height: frame size in pixels.
        every: keep one frame in `every` (the last frame is always kept).
        bounds: "auto" (one box around all frames and the tool at the first and last),
            "workspace" or a box.
        title: text at the top of each frame; the frame number is appended.
        floor_y: height of the floor (the simulator's `cfg.lower`).

    Returns:
        List of (height, width, 3) uint8 frames.
    """
    if hasattr(x, "x"):
        if tool_q is None and hasattr(x, "tool_q"):
            tool_q = x.tool_q
        x = x.x
    xs = np.asarray(x, np.float64)
    if xs.ndim != 3 or xs.shape[2] != 3 or xs.shape[0] < 1:
        raise ValueError(f"trajectory positions must be (T+1, n, 3), got {xs.shape}")
    if int(every) < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    keep = list(range(0, xs.shape[0], int(every)))
    if keep[-1] != xs.shape[0] - 1:
        keep.append(xs.shape[0] - 1)
    # (name, pose) per frame, or None: no tool drawn
    per_frame = None
    if tool is not None and tool_q is not None:
        if isinstance(tool, str):
            qs = np.asarray(tool_q, np.float64)
            if qs.ndim != 2 or qs.shape[0] != xs.shape[0]:
                raise ValueError(
                    f"tool_q must be (T+1, pose_dim) = ({xs.shape[0]}, ...), got {qs.shape}"
                )
            per_frame = [(tool, q) for q in qs]
        else:
            names, poses = list(tool), list(tool_q)
            if len(names) != xs.shape[0] or len(poses) != xs.shape[0]:
                raise ValueError(f"one tool name and one pose per frame are needed "
                                 f"({xs.shape[0]}); got {len(names)} and {len(poses)}")
            per_frame = [None if n is None else (str(n), np.asarray(q, np.float64).ravel())
                         for n, q in zip(names, poses)]

    def bodies_at(t):
        if per_frame is None or per_frame[t] is None:
            return ()
        return tool_bodies(*per_frame[t])

    if isinstance(bounds, str):
        if bounds == "auto":
            pts = xs.reshape(-1, 3)
            if per_frame is not None:
                ends = [b for t in (0, xs.shape[0] - 1) for b in bodies_at(t)]
                pts = np.concatenate([pts] + [np.stack([b.pos - b.bounding_radius,
                                                        b.pos + b.bounding_radius]) for b in ends])
            bounds = _trajectory_bounds(pts)
        elif bounds == "workspace":
            bounds = None
        else:
            raise ValueError(f"bounds {bounds!r} is unknown; use 'workspace', 'auto' or a box")
    cam = make_camera(view, width, height, bounds)
    radius = auto_radius(xs[0])
    frames = []
    for t in keep:
        bodies = bodies_at(t)
        label = f"{title}  (step {t}/{xs.shape[0] - 1})" if title else f"step {t}/{xs.shape[0] - 1}"
        frames.append(render_points(xs[t], rgb, camera=cam, radius=radius, bodies=bodies,
                                    title=label, floor_y=floor_y))
    return frames


def save_video(frames, path, fps: float = 12.0) -> Path:
    """Write frames as an animation.

    Args:
        frames: list of (H, W, 3) uint8 images of one size.
        path: output file; ".gif" or ".mp4". For ".mp4" without imageio-ffmpeg, a GIF
            is written instead (same name, ".gif"), with a warning.
        fps: frames per second.

    Returns:
        The path actually written.
    """
    import imageio.v3 as iio

    frames = [np.asarray(f) for f in frames]
    if not frames:
        raise ValueError("save_video needs at least one frame")
    shape = frames[0].shape
    if any(f.shape != shape or f.dtype != np.uint8 for f in frames) or len(shape) != 3:
        raise ValueError("all frames must be (H, W, 3) uint8 images of the same size")
    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise ValueError(f"video file {path} must end in .gif or .mp4")
    if suffix == ".mp4" and not has_mp4():
        warnings.warn(
            "MP4 needs the imageio-ffmpeg package (pip install imageio-ffmpeg); "
            f"writing a GIF instead: {path.with_suffix('.gif')}",
            stacklevel=2,
        )
        path, suffix = path.with_suffix(".gif"), ".gif"
    path.parent.mkdir(parents=True, exist_ok=True)
    stack = np.stack(frames)
    if suffix == ".gif":
        iio.imwrite(path, stack, extension=".gif", duration=1000.0 / fps, loop=0)
    else:
        iio.imwrite(path, stack, extension=".mp4", fps=fps, codec="libx264",
                    macro_block_size=1)
    return path


def save_trajectory(x, rgb, path, *, fps: float = 12.0, **kwargs) -> Path:
    """`trajectory_frames` then `save_video`; returns the path written."""
    return save_video(trajectory_frames(x, rgb, **kwargs), path, fps=fps)
