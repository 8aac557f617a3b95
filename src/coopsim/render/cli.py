"""``coopsim render OUTPUT_DIR``, and the ``--video`` options of ``run`` and ``compare``.

    coopsim render OUTPUT_DIR [--quality preview|final] [--width W] [--height H]
                   [--fps F] [--speed S] [--scale M] [--camera follow|top]
                   [--no-trails] [--no-formation] [--no-trajectory] [--no-edges]
                   [--no-text] [--gl egl|osmesa] [--out FILE] [--still T]

For ``coopsim.cli``: :func:`add_to` and :func:`handlers` (the subcommand), and
:func:`add_video_options` / :func:`prepare_video` / :func:`video_kwargs` (the same
options, prefixed ``--video-``, for ``run`` and ``compare``). Importing this module
imports neither mujoco nor OpenGL.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from coopsim.constants import EXIT_OK
from coopsim.render import gl as glmod
from coopsim.render.camera import CAMERAS
from coopsim.render.options import OVERLAYS, QUALITIES

# (name, type, default, metavar, help); the overlays become --no-NAME switches
_OPTIONS = (
    ("quality", str, "preview", None, "preview: no shadows/reflections/multisampling; final"),
    ("width", int, 640, "W", "frame width in pixels (odd values are rounded down)"),
    ("height", int, 480, "H", "frame height in pixels (odd values are rounded down)"),
    ("fps", float, 30.0, "F", "frames per second"),
    ("speed", float, 1.0, "S", "simulated seconds per video second"),
    ("scale", float, None, "M", "metres per scenario unit shown (default: physics.scale)"),
    ("camera", str, "follow", None, "follow: keeps the group in view; top: fixed top-down"),
)
_CHOICES = {"quality": QUALITIES, "camera": CAMERAS}


def _add(parser: argparse.ArgumentParser, prefix: str) -> None:
    """The rendering options; ``prefix`` '' for render, 'video-' for run/compare."""
    dest = prefix.replace("-", "_")
    for name, typ, default, metavar, text in _OPTIONS:
        parser.add_argument(
            f"--{prefix}{name}",
            dest=f"{dest}{name}",
            type=typ,
            default=default,
            choices=_CHOICES.get(name),
            metavar=metavar,
            help=text,
        )
    for name in OVERLAYS:
        parser.add_argument(
            f"--{prefix}no-{name}",
            dest=f"{dest}no_{name}",
            action="store_true",
            help=f"leave out the {name} overlay",
        )


def add_to(subparsers) -> None:
    """Register ``coopsim render``."""
    p = subparsers.add_parser(
        "render",
        help="render a finished run's video (or one still) without simulating",
        description="Render the run in OUTPUT_DIR (summary.json + trajectory.npz) "
        "into OUTPUT_DIR/video.mp4.",
    )
    p.add_argument("output_dir", type=Path, metavar="OUTPUT_DIR", help="a run's output folder")
    _add(p, "")
    p.add_argument("--gl", choices=glmod.BACKENDS, help="OpenGL backend (default egl)")
    p.add_argument("--out", type=Path, help="output file (default OUTPUT_DIR/video.mp4)")
    p.add_argument(
        "--still",
        type=float,
        metavar="T",
        help="write the frame at time T s as a PNG instead (default OUTPUT_DIR/still_T.png)",
    )


def add_video_options(parser: argparse.ArgumentParser, name: str = "video.mp4") -> None:
    """``--video`` and the rendering options prefixed ``--video-`` (and ``--gl``);
    ``name`` is the file the command writes."""
    parser.add_argument("--video", action="store_true", help=f"also render the run into {name}")
    _add(parser, "video-")
    parser.add_argument("--gl", choices=glmod.BACKENDS, help="OpenGL backend for --video")


def _kwargs(args, dest: str) -> dict:
    out = {name: getattr(args, f"{dest}{name}") for name, *_ in _OPTIONS}
    out["overlays"] = tuple(n for n in OVERLAYS if not getattr(args, f"{dest}no_{n}"))
    out["gl"] = args.gl
    return out


def video_kwargs(args) -> dict:
    """Keyword arguments for render_video / render_side_by_side from ``--video-*``."""
    return _kwargs(args, "video_")


def prepare_video(args) -> None:
    """Choose the OpenGL backend now, before the run imports mujoco (if --video).

    MUJOCO_GL is read when mujoco is first imported (a dynamic run imports it), so
    call this before simulating; RenderError (exit 2) if the backend is unusable.
    """
    if getattr(args, "video", False):
        glmod.configure(args.gl)


def cmd_render(args) -> int:
    from coopsim.render.video import render_video, save_frame

    kw = _kwargs(args, "")
    out_dir = args.output_dir
    if args.still is not None:
        kw.pop("speed")
        path = args.out or out_dir / f"still_{args.still:g}.png"
        save_frame(out_dir, args.still, path, **kw)
    else:
        name = args.out.resolve() if args.out is not None else "video.mp4"
        path = render_video(out_dir, name=name, **kw)
    print(f"  {'still' if args.still is not None else 'video'}: {path}")
    return EXIT_OK


def handlers() -> dict:
    return {"render": cmd_render}
