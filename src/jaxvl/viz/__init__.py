"""Pictures, videos and the browser task annotator.

Pictures are (H, W, 3) uint8 NumPy images rendered by a small perspective point-splat
renderer (`jaxvl.viz.render`) with fixed camera presets (`jaxvl.viz.camera.VIEWS`):
`render_scene`, `keyframe_strip`, `compare_image`, `trajectory_frames` / `save_video`,
and `show` for notebooks. The annotator's editing logic is `AnnotatorSession` (plain
Python); `run_annotator` serves it in the browser with viser (the `gui` extra), which is
imported only when the annotator starts.
"""

from jaxvl.viz.annotator import AnnotatorSession, run_annotator
from jaxvl.viz.camera import VIEWS, WORKSPACE, Camera, make_camera
from jaxvl.viz.figures import compare_image, keyframe_strip, save_png
from jaxvl.viz.notebook import png_bytes, show, to_image
from jaxvl.viz.render import (
    Body,
    Raster,
    rasterize,
    render_points,
    render_scene,
    scene_bounds,
    tool_bodies,
)
from jaxvl.viz.results import render_result, render_task
from jaxvl.viz.video import has_mp4, save_trajectory, save_video, trajectory_frames

__all__ = [
    "VIEWS",
    "WORKSPACE",
    "AnnotatorSession",
    "Body",
    "Camera",
    "Raster",
    "compare_image",
    "has_mp4",
    "keyframe_strip",
    "make_camera",
    "png_bytes",
    "rasterize",
    "render_points",
    "render_result",
    "render_scene",
    "render_task",
    "run_annotator",
    "save_png",
    "save_trajectory",
    "save_video",
    "scene_bounds",
    "show",
    "to_image",
    "tool_bodies",
    "trajectory_frames",
]
