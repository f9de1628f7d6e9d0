"""Writing frames to PNG and GIF, and choosing which steps become frames.

GIF frames are quantised against one palette seeded from the first frame and the style's colours (a
per-frame adaptive palette costs more and flickers), and are streamed to Pillow one at a time, so a
long run never holds every frame in memory.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np
from PIL import Image

from networks.errors import UserError

from .style import DEFAULT_STYLE, Style

FORMATS = (".gif", ".png")


def check_output(path: str | Path) -> Path:
    """The output file as a Path; an unsupported extension or unwritable folder is a user error."""
    path = Path(path)
    if path.suffix.lower() not in FORMATS:
        raise UserError(f"unsupported output {path.name!r}: use a .gif (animation) or .png (one frame) file")
    folder = path.parent if str(path.parent) else Path(".")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / f".{path.name}.write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        raise UserError(f"cannot write {path}: {err.strerror or err}") from err
    return path


def frame_steps(num_steps: int, dt: float, fps: float) -> tuple[np.ndarray, float]:
    """(step indices to render, seconds each frame is shown) for playback at real time and `fps`
    frames per second at most (never more frames than steps)."""
    if fps <= 0:
        raise UserError(f"--fps must be positive, got {fps}")
    stride = max(1, int(round(1.0 / (fps * dt))))
    return np.arange(0, num_steps, stride), stride * dt


def _palette_image(first: np.ndarray, style: Style) -> Image.Image:
    """A P-mode image whose palette covers the first frame and every style colour."""
    swatch = np.repeat(np.array(style.palette(), np.uint8)[None], 8, axis=0)  # [8, C, 3]
    swatch = np.repeat(swatch, max(1, first.shape[1] // swatch.shape[1]), axis=1)[:, : first.shape[1]]
    swatch = np.pad(swatch, ((0, 0), (0, first.shape[1] - swatch.shape[1]), (0, 0)), mode="edge")
    seed = Image.fromarray(np.concatenate([first, swatch], axis=0))
    return seed.quantize(colors=255, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)


def write_png(frame: np.ndarray, path: str | Path) -> Path:
    path = Path(path)
    try:
        Image.fromarray(frame).save(path, optimize=False)
    except OSError as err:
        raise UserError(f"cannot write {path}: {err.strerror or err}") from err
    return path


def write_gif(frames: Iterable[np.ndarray], path: str | Path, seconds_per_frame: float,
              style: Style = DEFAULT_STYLE) -> int:
    """Stream [H, W, 3] uint8 frames into a looping GIF; returns the number of frames written."""
    path = Path(path)
    it = iter(frames)
    try:
        first = next(it)
    except StopIteration:
        raise UserError("nothing to render: the run has no frames") from None
    pal = _palette_image(first, style)
    count = [1]

    def rest() -> Iterator[Image.Image]:
        for f in it:
            count[0] += 1
            yield Image.fromarray(f).quantize(palette=pal, dither=Image.Dither.NONE)

    head = Image.fromarray(first).quantize(palette=pal, dither=Image.Dither.NONE)
    try:
        head.save(path, save_all=True, append_images=rest(), duration=int(round(1000 * seconds_per_frame)),
                  loop=0, optimize=False, disposal=1)
    except OSError as err:
        raise UserError(f"cannot write {path}: {err.strerror or err}") from err
    return count[0]


@dataclass
class RenderStats:
    path: Path
    frames: int
    seconds: float  # wall time of the whole render, loading included
    size: tuple[int, int]  # (width, height) pixels
