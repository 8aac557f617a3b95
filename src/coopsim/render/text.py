"""The text line drawn onto each frame (mujoco.Renderer has no text overlay).

Each character is rasterised once by Pillow (a dependency of matplotlib; its default
FreeType font) into a glyph atlas; a frame's line is then composed from the glyphs with
a few numpy blends on a darkened strip at the top of the image: about 0.1 ms a frame,
where drawing the line with Pillow each frame costs ten times that.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from coopsim.render.data import FrameState, SavedRun


class _Atlas:
    """Alpha masks (h, w) in [0, 1] and advances (px) of one font size's glyphs."""

    def __init__(self, size: int):
        from PIL import ImageFont

        try:
            self.font = ImageFont.load_default(size=size)
        except TypeError:  # Pillow < 10.1: a fixed bitmap font
            self.font = ImageFont.load_default()
        ascent, descent = self.font.getmetrics()
        self.height = ascent + descent
        self._glyphs: dict[str, tuple[np.ndarray, float]] = {}

    def glyph(self, ch: str) -> tuple[np.ndarray, float]:
        g = self._glyphs.get(ch)
        if g is None:
            from PIL import Image, ImageDraw

            adv = float(self.font.getlength(ch))
            img = Image.new("L", (max(1, int(np.ceil(adv)) + 2), self.height), 0)
            ImageDraw.Draw(img).text((0, 0), ch, font=self.font, fill=255)
            g = self._glyphs[ch] = (np.asarray(img, dtype=np.float32) / 255.0, adv)
        return g


@lru_cache(maxsize=8)
def _atlas(size: int) -> _Atlas:
    return _Atlas(size)


def font_size(height: int) -> int:
    return int(np.clip(round(height / 32), 8, 28))


def graph_label(run: SavedRun, fs: FrameState) -> str:
    if fs.graph < 0:
        n = int(np.sum(fs.edges[0] >= run.node_offset))  # agent-to-agent links only
        return f"proximity graph ({n} links)"
    if run.n_graphs > 1:
        return f"graph G{fs.graph + 1} of {run.n_graphs}"
    return "fixed graph"


def status_line(run: SavedRun, fs: FrameState, label: str | None = None) -> str:
    """'t =  12.30 s | graph G2 of 2 | delay 0.1 s | loss 5% | formation error 1.23'
    (the channel as :func:`coopsim.render.data.channel_label` words it), and while faults
    are active '| FAULT: robot 3 leaves the network' (docs/FAULTS.md)."""
    parts = [label] if label else []
    parts.append(f"t = {fs.t:6.2f} s")
    parts.append(graph_label(run, fs))
    parts.append(run.channel)
    if fs.formation_error is not None:
        parts.append(f"formation error {fs.formation_error:.3g}")
    if fs.faults:  # docs/FAULTS.md
        parts.append("FAULT: " + "; ".join(fs.faults))
    if run.status not in ("completed", "?") and fs.t >= run.t_end - 1e-9:
        parts.append(run.status)
    return " | ".join(parts)


def label_size(height: int) -> int:
    """Font size of the robots' labels: a little larger than the status line's."""
    return int(np.clip(round(height / 26), 10, 32))


def _blend(frame: np.ndarray, atlas: _Atlas, text: str, x: float, y: int, rgb) -> None:
    """Glyphs of ``text`` from (x, y) (top left, px) in colour ``rgb`` (0..255 per
    channel), clipped to the frame."""
    colour = np.asarray(rgb, dtype=np.float32)
    height, width = frame.shape[:2]
    for ch in text:
        mask, adv = atlas.glyph(ch)
        x0 = round(x)
        x += adv
        if ch == " " or x0 >= width:
            continue
        lo_x, lo_y = max(0, -x0), max(0, -y)
        w = min(mask.shape[1], width - x0)
        rows = min(mask.shape[0], height - y)
        if w <= lo_x or rows <= lo_y:
            continue
        a = mask[lo_y:rows, lo_x:w, None]
        region = frame[y + lo_y : y + rows, x0 + lo_x : x0 + w]
        region[:] = region + (colour - region) * a


def draw_label(frame: np.ndarray, text: str, x: float, y: float, rgb) -> np.ndarray:
    """Draw ``text`` centred horizontally on x with its box's bottom at y (pixels), in
    colour ``rgb`` (floats in [0, 1]) on a darkened box, in place; a label off the frame
    (or at NaN) is clipped or not drawn."""
    if not (np.isfinite(x) and np.isfinite(y)):
        return frame
    atlas = _atlas(label_size(frame.shape[0]))
    w = sum(atlas.glyph(ch)[1] for ch in text)
    h, pad = atlas.height, max(1, atlas.height // 8)
    x0, y0 = round(x - w / 2), round(y - pad - h)
    top, left = max(0, y0 - pad), max(0, x0 - pad)
    bottom, right = min(frame.shape[0], y0 + h + pad), min(frame.shape[1], round(x0 + w) + pad)
    if bottom <= top or right <= left:
        return frame
    frame[top:bottom, left:right] //= 3  # darken for contrast
    _blend(frame, atlas, text, x0, y0, np.clip(np.asarray(rgb) * 255.0, 0, 255))
    return frame


def draw_line(frame: np.ndarray, text: str) -> np.ndarray:
    """Draw ``text`` in white on a darkened strip at the top of ``frame``, in place."""
    atlas = _atlas(font_size(frame.shape[0]))
    h = min(frame.shape[0], atlas.height + 2)
    strip = frame[:h]
    strip //= 2  # darken for contrast
    x = float(max(2, atlas.height // 4))
    width = frame.shape[1]
    for ch in text:
        mask, adv = atlas.glyph(ch)
        x0 = round(x)
        x += adv
        if ch == " ":
            continue
        w = min(mask.shape[1], width - x0)
        if w <= 0:
            break
        a = mask[: h - 1, :w, None]
        region = strip[1 : 1 + a.shape[0], x0 : x0 + w]
        region[:] = region + (255.0 - region) * a
    return frame
