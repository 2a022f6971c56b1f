"""Writing result files whole or not at all: JSON, PNG pictures and GIF animations.

Each writer renders into a temporary file in the destination folder and renames it into
place, so an interrupted or failed run never leaves a half-written file and never
truncates a file the user already had.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray


class OutputError(ValueError):
    """An output path that cannot be written (its folder is missing or not writable)."""


def check_writable(path: str | Path | None, option: str) -> Path | None:
    """Check before any work that ``path`` can be created; ``option`` names it in errors."""
    if path is None:
        return None
    p = Path(path)
    parent = p.parent if str(p.parent) else Path(".")
    if p.is_dir():
        raise OutputError(f"{option}: {str(p)!r} is a directory, expected a file path")
    if not parent.is_dir():
        raise OutputError(f"{option}: folder {str(parent)!r} does not exist")
    if not os.access(parent, os.W_OK):
        raise OutputError(f"{option}: folder {str(parent)!r} is not writable")
    return p


def write_atomic(path: str | Path, write: Callable[[Path], object]) -> Path:
    """Call ``write(tmp_path)`` then move the temporary file onto ``path``."""
    target = Path(path)
    fd, tmp_name = tempfile.mkstemp(
        prefix=f".{target.name}.", suffix=target.suffix, dir=target.parent
    )
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        write(tmp)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return target


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_json(path: str | Path, data: Any) -> Path:
    """Write ``data`` as indented JSON (NaN is refused: JSON has no such value)."""
    text = json.dumps(data, indent=2, allow_nan=False, default=_jsonable) + "\n"
    return write_atomic(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


def write_png(path: str | Path, image: NDArray[np.uint8]) -> Path:
    """Write an (h, w, 3) or (h, w, 4) uint8 image as PNG."""
    from PIL import Image

    return write_atomic(path, lambda tmp: Image.fromarray(np.asarray(image)).save(tmp, "PNG"))


def write_figure(path: str | Path, figure: Any, dpi: int = 120) -> Path:
    """Save a matplotlib figure as PNG."""
    return write_atomic(path, lambda tmp: figure.savefig(tmp, format="png", dpi=dpi))


def write_gif(path: str | Path, frames: Sequence[NDArray[np.uint8]], fps: float) -> Path:
    """Write (h, w, 3) uint8 frames as a looping GIF at ``fps`` frames per second, every
    frame in one global palette (``gif_palette``), without dithering."""
    from PIL import Image

    if not frames:
        raise ValueError("frames is empty: nothing to write as a GIF")
    palette = gif_palette(frames)
    images = [
        Image.fromarray(np.asarray(f)).quantize(palette=palette, dither=Image.Dither.NONE)
        for f in frames
    ]
    duration_ms = int(round(1000.0 / fps))

    def save(tmp: Path) -> None:
        images[0].save(
            tmp,
            "GIF",
            save_all=True,
            append_images=images[1:],
            duration=duration_ms,
            loop=0,
            optimize=False,
        )

    return write_atomic(path, save)


#: Frames sampled (evenly) to choose the GIF's global palette.
GIF_PALETTE_SAMPLES = 12


def gif_palette(frames: Sequence[NDArray[np.uint8]]) -> Any:
    """A 256-colour PIL palette image for all ``frames``: median cut over a strip of up
    to ``GIF_PALETTE_SAMPLES`` evenly spaced frames."""
    from PIL import Image

    picks = np.unique(np.linspace(0, len(frames) - 1, GIF_PALETTE_SAMPLES).round().astype(int))
    strip = np.concatenate([np.asarray(frames[int(k)]) for k in picks], axis=0)
    return Image.fromarray(strip).quantize(256, method=Image.Quantize.MEDIANCUT)


def _jsonable(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"cannot write {type(value).__name__} as JSON")
