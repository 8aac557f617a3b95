"""Rendering options: the profiles, overlays and sizes, checked once."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from coopsim.errors import ConfigError
from coopsim.render.camera import CAMERAS

OVERLAYS = ("trails", "formation", "trajectory", "edges", "text", "labels")
QUALITIES = ("preview", "final")
MAX_SIZE = 4096  # pixels, width or height


@dataclass(frozen=True)
class Options:
    """Validated rendering options (width and height even, for yuv420p)."""

    quality: str = "preview"
    width: int = 640
    height: int = 480
    fps: float = 30.0
    camera: str = "follow"
    overlays: frozenset = frozenset(OVERLAYS)
    speed: float = 1.0
    scale: float | None = None  # metres per scenario unit shown; None: physics.scale


def options(
    quality="preview",
    width=640,
    height=480,
    fps=30,
    camera="follow",
    overlays=OVERLAYS,
    speed=1.0,
    scale=None,
) -> Options:
    """Check the view options; ConfigError naming the bad one. Odd sizes are rounded down.

    quality   "preview" (no shadows, reflections or multisampling; fast x264 preset)
              or "final" (shadows, reflections, 4x multisampling, crf 18)
    width, height  pixels
    fps       frames per second; ``speed`` simulated seconds per video second
    camera    "follow" (keeps the group in view) or "top" (fixed, top-down)
    overlays  any of "trails", "formation", "trajectory", "edges", "text", "labels"
    scale     metres per scenario unit to show the run at (default: the scenario's
              physics.scale, the size dynamic runs simulate; a larger one spreads
              robots that overlap at the physical size, for kinematic runs)
    """
    if quality not in QUALITIES:
        raise ConfigError("quality", f"must be one of {', '.join(QUALITIES)}", value=quality)
    if camera not in CAMERAS:
        raise ConfigError("camera", f"must be one of {', '.join(CAMERAS)}", value=camera)
    if isinstance(overlays, str):
        overlays = (overlays,)
    unknown = sorted(set(overlays) - set(OVERLAYS))
    if unknown:
        raise ConfigError(
            "overlays", f"unknown overlay {unknown[0]!r}", hint=f"known: {', '.join(OVERLAYS)}"
        )
    sizes = []
    for field, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or not 16 <= v <= MAX_SIZE:
            raise ConfigError(field, f"must be a whole number of pixels, 16..{MAX_SIZE}", value=v)
        sizes.append(int(v) - int(v) % 2)  # H.264 with yuv420p needs even sizes
    checks = [("fps", fps, 240), ("speed", speed, 1000)]
    if scale is not None:
        checks.append(("scale", scale, 1000))
    for field, v, hi in checks:
        if isinstance(v, bool) or not isinstance(v, int | float) or not 0 < v <= hi:
            raise ConfigError(field, f"must be a number in (0, {hi}]", value=v)
    return Options(
        quality, sizes[0], sizes[1], float(fps), camera, frozenset(overlays), float(speed),
        None if scale is None else float(scale),
    )  # fmt: skip
