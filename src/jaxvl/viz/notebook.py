"""Notebook helpers: show scenes, tasks and images inline.

`show(...)` renders what it is given, displays it when running under IPython, and
always returns the (H, W, 3) uint8 image, so it also works in plain scripts.
"""

from __future__ import annotations

import io

import numpy as np

from jaxvl.viz.figures import keyframe_strip
from jaxvl.viz.render import render_scene


def png_bytes(img: np.ndarray) -> bytes:
    """PNG encoding of an (H, W, 3) uint8 image."""
    import imageio.v3 as iio

    img = np.asarray(img)
    if img.ndim != 3 or img.dtype != np.uint8:
        raise ValueError(f"expected an (H, W, 3) uint8 image, got {img.shape} {img.dtype}")
    buf = io.BytesIO()
    iio.imwrite(buf, img, extension=".png")
    return buf.getvalue()


def to_image(obj, **kwargs) -> np.ndarray:
    """An image of a Scene, a Task (key-frame strip) or an image array."""
    if isinstance(obj, np.ndarray):
        if obj.ndim == 3 and obj.shape[2] == 3:
            return obj if obj.dtype == np.uint8 else (np.clip(obj, 0, 1) * 255).astype(np.uint8)
        raise ValueError(f"an array to show must be (H, W, 3), got {obj.shape}")
    if hasattr(obj, "keyframes") and hasattr(obj, "stages"):
        return keyframe_strip(obj, **kwargs)
    if hasattr(obj, "objects") and hasattr(obj, "positions"):
        return render_scene(obj, **kwargs)
    raise TypeError(f"cannot show a {type(obj).__name__}; give a Scene, a Task or an image")


def show(obj, **kwargs) -> np.ndarray:
    """Render and (under IPython) display a Scene, Task or image; returns the image."""
    img = to_image(obj, **kwargs)
    try:
        from IPython import get_ipython
        from IPython.display import Image, display
    except ImportError:
        return img
    if get_ipython() is not None:
        display(Image(data=png_bytes(img)))
    return img
