"""Frames -> animation: ``cei-sumo animate DIR --out merge.gif [--fps N] [--width PX]``.

``DIR`` holds the PNG frames of ``run --record`` / ``replay --record`` (``frame_<step>.png``,
taken in step order). A ``.gif`` is written with Pillow: each frame scaled to ``width`` pixels
(keeping its aspect), reduced to an adaptive palette of ``colours`` colours, shown ``1/fps`` s,
looping. A ``.mp4`` needs the optional ``imageio-ffmpeg`` writer (``pip install imageio
imageio-ffmpeg``, the ``[video]`` extra), which ships its own ffmpeg binary.
"""

from __future__ import annotations

import os
from pathlib import Path

FRAME_GLOB = "frame_*.png"


class AnimateError(ValueError):
    """Bad input to :func:`animate`; one line naming the option or file."""


def frame_files(frames_dir: str | Path) -> list[Path]:
    """The frames of a recording, in step order."""
    d = Path(frames_dir)
    if not d.is_dir():
        raise AnimateError(f"{frames_dir}: no such folder of frames")
    files = sorted(d.glob(FRAME_GLOB))
    if not files:
        raise AnimateError(f"{frames_dir}: no frames ({FRAME_GLOB})")
    return files


def animate(frames_dir: str | Path, out: str | Path, fps: float = 10.0, width: int | None = 640,
            colours: int = 64) -> int:
    """Write the animation ``out`` (``.gif`` or ``.mp4``) of a folder of frames; returns the frame count."""
    if not fps > 0:
        raise AnimateError(f"--fps: expected a number > 0, got {fps!r}")
    if width is not None and width < 16:
        raise AnimateError(f"--width: expected at least 16 pixels, got {width!r}")
    out = Path(out)
    kind = out.suffix.lower()
    if kind not in (".gif", ".mp4"):
        raise AnimateError(f"--out: expected a .gif or .mp4 file name, got {str(out)!r}")
    files = frame_files(frames_dir)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.stem}.{os.getpid()}.tmp{kind}")
    try:
        if kind == ".gif":
            _gif(files, tmp, fps, width, colours)
        else:
            _mp4(files, tmp, fps, width)
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return len(files)


def _frames(files, width):
    from PIL import Image

    for f in files:
        with Image.open(f) as im:
            im = im.convert("RGB")
            if width is not None and im.width != width:
                h = max(2, round(im.height * width / im.width / 2) * 2)  # even height: mp4 needs it
                im = im.resize((width, h), Image.LANCZOS)
            yield im


def _gif(files, out: Path, fps: float, width, colours: int) -> None:
    from PIL import Image

    frames = [im.quantize(colors=colours, method=Image.Quantize.MEDIANCUT) for im in _frames(files, width)]
    frames[0].save(out, format="GIF", save_all=True, append_images=frames[1:], duration=round(1000 / fps),
                   loop=0, optimize=True, disposal=1)


def _mp4(files, out: Path, fps: float, width) -> None:
    try:
        import imageio.v2 as imageio
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        raise AnimateError("--out: a .mp4 needs imageio and imageio-ffmpeg (pip install imageio imageio-ffmpeg); "
                           "or write a .gif") from None
    import numpy as np

    with imageio.get_writer(out, format="FFMPEG", fps=fps, codec="libx264", macro_block_size=2) as w:
        for im in _frames(files, width):
            w.append_data(np.asarray(im))
