"""2-D drawing on (H, W, 3) uint8 images: text, arrows, panels.

Images are plain NumPy arrays (rows top to bottom, RGB uint8). Text uses the DejaVu
Sans font that matplotlib ships (so pictures look the same on every machine) through
Pillow, which matplotlib depends on; nothing here needs a display.
"""

from __future__ import annotations

import functools
import textwrap

import numpy as np

Color = tuple[int, int, int]


@functools.lru_cache(maxsize=16)
def font(size: int = 14, bold: bool = False):
    """A Pillow TrueType font of `size` pixels (DejaVu Sans from matplotlib)."""
    from matplotlib import font_manager
    from PIL import ImageFont

    props = font_manager.FontProperties(family="DejaVu Sans", weight="bold" if bold else "normal")
    return ImageFont.truetype(font_manager.findfont(props), int(size))


def _check_image(img: np.ndarray) -> np.ndarray:
    img = np.asarray(img)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise ValueError(f"expected an (H, W, 3) uint8 image, got {img.shape} {img.dtype}")
    return img


def to_uint8(rgb: np.ndarray) -> np.ndarray:
    """Float RGB in [0, 1] -> uint8."""
    return (np.clip(np.asarray(rgb, np.float64), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def blank(width: int, height: int, color: Color = (255, 255, 255)) -> np.ndarray:
    """A (height, width, 3) image filled with `color`."""
    img = np.empty((int(height), int(width), 3), np.uint8)
    img[...] = np.asarray(color, np.uint8)
    return img


def text_size(text: str, size: int = 14, bold: bool = False) -> tuple[int, int]:
    """(width, height) in pixels of one line of text."""
    from PIL import Image, ImageDraw

    d = ImageDraw.Draw(Image.new("RGB", (1, 1)))
    box = d.textbbox((0, 0), text, font=font(size, bold))
    return int(box[2] - box[0]), int(box[3] - box[1])


def wrap(text: str, max_width: int, size: int = 14, bold: bool = False) -> list[str]:
    """Break `text` into lines no wider than `max_width` pixels (long words stay whole)."""
    lines: list[str] = []
    for paragraph in str(text).splitlines() or [""]:
        words = paragraph.split()
        if not words:
            lines.append("")
            continue
        line = words[0]
        for w in words[1:]:
            trial = f"{line} {w}"
            if text_size(trial, size, bold)[0] <= max_width:
                line = trial
            else:
                lines.append(line)
                line = w
        lines.append(line)
    return lines


class Canvas:
    """A Pillow drawing surface over a NumPy image; `array()` gives the result back."""

    def __init__(self, img: np.ndarray):
        from PIL import Image, ImageDraw

        self._im = Image.fromarray(_check_image(img).copy())
        self._d = ImageDraw.Draw(self._im)

    def text(
        self,
        xy,
        text: str,
        size: int = 14,
        color: Color = (20, 20, 20),
        bold: bool = False,
        anchor: str = "la",
        outline: Color | None = None,
    ) -> None:
        """Draw one line; `anchor` as in Pillow ("la" left-top, "mm" centre, ...)."""
        kw = {}
        if outline is not None:
            kw = {"stroke_width": max(1, size // 7), "stroke_fill": tuple(outline)}
        self._d.text(tuple(float(c) for c in xy), text, fill=tuple(color),
                     font=font(size, bold), anchor=anchor, **kw)

    def paragraph(self, xy, text: str, max_width: int, size: int = 14,
                  color: Color = (20, 20, 20), align: str = "center", max_lines: int = 12) -> int:
        """Wrapped text whose top-centre (align="center") or top-left is at `xy`.

        Returns the height used, in pixels.
        """
        lines = wrap(text, max_width, size)
        if len(lines) > max_lines:
            lines = lines[:max_lines]
            lines[-1] = textwrap.shorten(lines[-1] + " ...", width=max(8, len(lines[-1])),
                                         placeholder=" ...")
        step = int(size * 1.3)
        x, y = xy
        for i, line in enumerate(lines):
            anchor = "ma" if align == "center" else "la"
            self.text((x, y + i * step), line, size, color, anchor=anchor)
        return step * len(lines)

    def line(self, points, color: Color = (40, 40, 40), width: int = 2) -> None:
        self._d.line([tuple(float(c) for c in p) for p in points], fill=tuple(color),
                     width=int(width))

    def arrow(self, start, end, color: Color = (60, 60, 60), width: int = 3,
              head: float = 12.0) -> None:
        """A straight arrow from `start` to `end` (pixels) with a filled head."""
        s, e = np.asarray(start, np.float64), np.asarray(end, np.float64)
        d = e - s
        n = float(np.linalg.norm(d))
        if n < 1e-6:
            return
        d /= n
        perp = np.array([-d[1], d[0]])
        base = e - d * head
        self._d.line([tuple(s), tuple(base)], fill=tuple(color), width=int(width))
        tri = [tuple(e), tuple(base + perp * head * 0.5), tuple(base - perp * head * 0.5)]
        self._d.polygon(tri, fill=tuple(color))

    def circle(self, center, radius: float, outline: Color = (40, 40, 40),
               fill: Color | None = None, width: int = 2) -> None:
        cx, cy = center
        box = [cx - radius, cy - radius, cx + radius, cy + radius]
        self._d.ellipse(box, outline=tuple(outline), fill=None if fill is None else tuple(fill),
                        width=int(width))

    def rect(self, box, outline: Color = (200, 200, 200), width: int = 1,
             fill: Color | None = None) -> None:
        self._d.rectangle([float(c) for c in box], outline=tuple(outline), width=int(width),
                          fill=None if fill is None else tuple(fill))

    def array(self) -> np.ndarray:
        return np.asarray(self._im, np.uint8).copy()


def paste(dst: np.ndarray, src: np.ndarray, x: int, y: int) -> None:
    """Copy `src` into `dst` with its top-left corner at column x, row y (clipped)."""
    h, w = src.shape[:2]
    H, W = dst.shape[:2]
    x0, y0 = max(x, 0), max(y, 0)
    x1, y1 = min(x + w, W), min(y + h, H)
    if x1 > x0 and y1 > y0:
        dst[y0:y1, x0:x1] = src[y0 - y : y1 - y, x0 - x : x1 - x]
