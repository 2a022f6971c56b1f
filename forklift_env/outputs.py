"""Writing result files whole or not at all: JSON, PNG pictures and GIF animations.

Each writer renders into a temporary file in the destination folder and renames it into
place, so an interrupted or failed run never leaves a half-written file and never
truncates a file the user already had. A path that is a symbolic link is written through:
the file it points to is replaced (atomically), the link stays. ``-`` is standard output.

``check_writable`` refuses, before any work, what cannot be written that way: a folder, a
device, a FIFO or socket, a read-only file, a missing or read-only folder, a symbolic link
loop, a path with a NUL byte or an over-long name. Inside ``with output_set():`` the
writes of a command form one set: the files appear together when the block ends normally,
and none of them when it ends by an error, Ctrl-C or SIGTERM.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import stat
import sys
import tempfile
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from forklift_env.limits import show
from forklift_env.scene_file import FILE_KINDS, InputError, check_path, describe_os_error

#: The path that stands for standard output.
STDOUT = "-"


class OutputError(ValueError):
    """An output path that cannot be written (its folder is missing or not writable, it is
    a device or read-only, ...); the message starts with the option."""


def check_writable(path: str | Path | None, option: str) -> Path | None:
    """Check before any work that ``path`` can be written; ``option`` names it in errors.

    Returns ``None`` for no path, ``Path("-")`` for standard output, else the path of the
    regular file that will be written: ``path`` itself, or the file a symbolic link points
    to (followed to the end).
    """
    if path is None:
        return None
    text = str(path)
    if text == STDOUT:
        return Path(STDOUT)
    if not text:
        raise OutputError(f"{option}: empty path")
    try:
        check_path(text, option)
    except InputError as exc:
        raise OutputError(str(exc)) from None
    target = Path(os.path.realpath(text))
    try:
        info: os.stat_result | None = os.stat(text)
    except FileNotFoundError:
        info = None
    except OSError as exc:
        raise OutputError(f"{option}: cannot use {show(text)}: {describe_os_error(exc)}") from None
    if info is not None:
        if not target.exists() or not os.path.samefile(text, target):
            # e.g. /dev/stdout or /proc/self/fd/1: a link to an open file, not to a path
            raise OutputError(
                f"{option}: {show(text)} is not a file path that can be replaced; "
                "use - for standard output"
            )
        for test, kind in FILE_KINDS:
            if test(info.st_mode):
                hint = "; use - for standard output" if kind.endswith("device") else ""
                raise OutputError(f"{option}: {show(text)} is {kind}, not a regular file{hint}")
        if not (info.st_mode & 0o222) or not os.access(target, os.W_OK):
            raise OutputError(f"{option}: {show(text)} is read-only")
    parent = target.parent
    if not parent.is_dir():
        raise OutputError(f"{option}: folder {show(str(parent))} does not exist")
    if not (parent.stat().st_mode & 0o222) or not os.access(parent, os.W_OK | os.X_OK):
        # the mode bits too: a folder marked read-only is refused even to root
        raise OutputError(f"{option}: folder {show(str(parent))} is not writable")
    return target


# --------------------------------------------------------------------------- output sets

#: The renames waiting for the end of the current ``output_set`` (None: write at once).
_pending: list[tuple[Path, Path | None]] | None = None


@contextlib.contextmanager
def output_set() -> Iterator[None]:
    """Write every output of the block together at its end, or none of them.

    Writers render to temporary files as usual; the renames into place (and copies to
    standard output) wait until the block ends normally, with SIGINT and SIGTERM held
    while they run. On any exception, including ``KeyboardInterrupt`` and the
    ``SystemExit`` of a SIGTERM, the temporary files are removed and no output appears.
    """
    global _pending
    if _pending is not None:  # nested: the outer set commits
        yield
        return
    _pending = []
    try:
        yield
    except BaseException:
        pending, _pending = _pending, None
        for tmp, _ in pending:
            tmp.unlink(missing_ok=True)
        raise
    pending, _pending = _pending, None
    _commit(pending)


def _commit(pending: Sequence[tuple[Path, Path | None]]) -> None:
    held = {signal.SIGINT, signal.SIGTERM}
    old = signal.pthread_sigmask(signal.SIG_BLOCK, held)
    try:
        for tmp, target in pending:
            _place(tmp, target)
    finally:
        for tmp, _ in pending:
            tmp.unlink(missing_ok=True)
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _place(tmp: Path, target: Path | None) -> None:
    """Move ``tmp`` onto ``target``, or copy it to standard output (``None``)."""
    if target is None:
        sys.stdout.flush()
        with open(tmp, "rb") as f:
            shutil.copyfileobj(f, sys.stdout.buffer)
        sys.stdout.buffer.flush()
        tmp.unlink()
    else:
        os.replace(tmp, target)


def write_atomic(path: str | Path, write: Callable[[Path], object]) -> Path:
    """Call ``write(tmp_path)`` then move the temporary file onto ``path`` (through a
    symbolic link, onto the file it points to; ``-``: copied to standard output). Within
    ``output_set`` the move waits for the end of the set."""
    stdout = str(path) == STDOUT
    target = None if stdout else Path(os.path.realpath(path))
    folder = Path(tempfile.gettempdir()) if target is None else target.parent
    name = "stdout" if target is None else target.name
    suffix = "" if target is None else target.suffix[:16]
    short = os.fsencode(name)[:150].decode(errors="ignore")  # room for the random part
    fd, tmp_name = tempfile.mkstemp(prefix=f".{short}.", suffix=suffix, dir=folder)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        write(tmp)
        if target is not None:
            os.chmod(tmp, _mode_for(target))
        if _pending is not None:
            _pending.append((tmp, target))
        else:
            _place(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return Path(STDOUT) if target is None else target


def _mode_for(target: Path) -> int:
    """The permission bits of the file ``target`` replaces, or 0o666 less the umask."""
    try:
        return stat.S_IMODE(os.stat(target).st_mode)
    except OSError:
        mask = os.umask(0)
        os.umask(mask)
        return 0o666 & ~mask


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
