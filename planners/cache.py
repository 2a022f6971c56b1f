"""Caches of computed values keyed by a content hash of their inputs, in memory and on disk.

The planner's expensive values are functions of plain inputs: a robot's kernels of its parts,
the resolution, orientations, spreads, bands and margins; a C-space of those and the scene's
solids; a grasp synthesis of the truck, the pallet and its neighbours. ``content_key``
hashes such inputs (numbers exactly, arrays by dtype, shape and bytes, dataclasses by their
fields, so a model value keys by everything it holds), and ``cached(kind, key, compute)``
returns the value stored under that key or computes and stores it:

* **in memory** (always): least recently used values are dropped beyond
  ``MEMORY_LIMIT_BYTES`` (sizes from the values' numpy arrays);
* **on disk** (optional): with ``set_cache_dir(folder)`` or the environment variable
  ``FORKLIFT_ENV_CACHE_DIR``, values are pickled to ``folder/<kind>/<key>.pkl`` (the key
  also hashes the source of the ``planners`` modules, so another version never reads them). A value is
  written to a temporary file in the same folder and renamed into place, so concurrent
  writers (batch workers, several processes) never leave or read a half-written file; a
  file that cannot be read is recomputed. Only point the cache at a folder you trust: its
  files are unpickled.

``cache_stats()`` counts hits and misses per kind (the benchmarks print them).
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
import pickle
import struct
import tempfile
import threading
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

T = TypeVar("T")

#: Bytes of numpy data kept in memory before the least recently used values are dropped.
MEMORY_LIMIT_BYTES = 1_000_000_000
#: Environment variable naming the disk cache folder (unset or empty: memory only).
CACHE_DIR_ENV = "FORKLIFT_ENV_CACHE_DIR"
#: Bumped when the layout of a cached value changes: old files are then never read.
FORMAT_VERSION = 1

_lock = threading.RLock()
_memory: OrderedDict[tuple[str, str], tuple[Any, int]] = OrderedDict()
_memory_bytes = 0
_disk_dir: Path | None = None
_disk_from_env = True
_stats: dict[str, dict[str, int]] = {}


def _feed(h: Any, value: Any) -> None:
    """Feed a canonical, type-tagged encoding of ``value`` to the hash ``h``."""
    if value is None or isinstance(value, bool):
        h.update(b"N" if value is None else (b"T" if value else b"F"))
    elif isinstance(value, int | np.integer):
        h.update(b"i" + str(int(value)).encode() + b";")
    elif isinstance(value, float | np.floating):
        f = float(value)
        h.update(b"n" if math.isnan(f) else b"f" + struct.pack("<d", 0.0 if f == 0.0 else f))
    elif isinstance(value, str):
        b = value.encode()
        h.update(b"s" + str(len(b)).encode() + b":" + b)
    elif isinstance(value, bytes):
        h.update(b"b" + str(len(value)).encode() + b":" + value)
    elif isinstance(value, np.ndarray):
        a = np.ascontiguousarray(value)
        h.update(b"a" + a.dtype.str.encode() + str(a.shape).encode() + b":")
        h.update(a.tobytes())
    elif isinstance(value, list | tuple):
        h.update(b"(" + str(len(value)).encode() + b":")
        if value and all(type(v) is float and v == v for v in value):  # floats, no NaN
            # at once: the same bytes as element by element (-0.0 as 0.0)
            h.update(b"f" + b"f".join(struct.pack("<d", v + 0.0) for v in value))
        elif len(value) >= 8 and all(_by_value(v) for v in value):
            h.update(b"S" + _solids_digest(tuple(value)))  # a scene's solids
        else:
            for v in value:
                _feed(h, v)
        h.update(b")")
    elif isinstance(value, dict):
        h.update(b"{" + str(len(value)).encode() + b":")
        for k in sorted(value, key=repr):
            _feed(h, k)
            _feed(h, value[k])
        h.update(b"}")
    elif dataclasses.is_dataclass(value) and not isinstance(value, type):
        h.update(b"D" + _dataclass_digest(value))
    else:
        raise TypeError(f"cannot key a cache on a {type(value).__name__}")


def _by_value(value: Any) -> bool:
    """True for an instance of a frozen dataclass compared by value."""
    params = getattr(type(value), "__dataclass_params__", None)
    return params is not None and params.frozen and params.eq and not isinstance(value, type)


def _solids_digest(items: tuple[Any, ...]) -> bytes:
    """SHA-256 of a sequence of dataclass instances compared by value, remembered for the
    same instances in the same order (by their identities: the remembered sequence keeps
    them alive, so no other object takes an identity while it is remembered)."""
    key = ("seq", tuple(map(id, items)))
    hit = _digests.get(key)
    if hit is not None:
        return hit[1]
    h = hashlib.sha256()
    for v in items:
        h.update(_dataclass_digest(v))
    digest = h.digest()
    _keep(key, items, digest)
    return digest


def _dataclass_digest(value: Any) -> bytes:
    """SHA-256 of a dataclass instance's type name and fields, remembered for instances
    of frozen dataclasses compared by value whose fields hash (a scene's solids are keyed
    many times per plan; a field holding an array makes the instance unhashable): by the
    instance's identity, and by value for an equal instance made anew."""
    by_value = _by_value(value)
    if by_value:
        hit = _digests.get(id(value))
        if hit is not None and hit[0] is value:
            return hit[1]
        try:
            found = _digests.get(value)
        except TypeError:  # unhashable: fields that are arrays or lists
            by_value = False
        else:
            if found is not None:
                _keep(id(value), value, found[1])
                return found[1]
    h = hashlib.sha256(type(value).__qualname__.encode() + b":")
    for field in dataclasses.fields(value):
        h.update(field.name.encode() + b"=")
        _feed(h, getattr(value, field.name))
    digest = h.digest()
    if by_value:
        _keep(value, value, digest)
        _keep(id(value), value, digest)
    return digest


def _keep(key: Any, value: Any, digest: bytes) -> None:
    """Remember ``digest`` of ``value`` under ``key`` (all forgotten at ``_DIGESTS_MAX``)."""
    if len(_digests) >= _DIGESTS_MAX:
        _digests.clear()
    _digests[key] = (value, digest)


#: Digests of hashable dataclass instances (equal instances have equal digests), by value
#: and by identity, and of sequences of them by their identities; each with the value (a
#: strong reference: an identity is not reused while remembered).
_digests: dict[Any, tuple[Any, bytes]] = {}
_DIGESTS_MAX = 100_000


def _code_fingerprint() -> bytes:
    """SHA-256 of the source of every ``planners`` module: a value computed by other code
    (another version of the package) is never read back from disk."""
    h = hashlib.sha256()
    for path in sorted(Path(__file__).resolve().parent.glob("*.py")):
        h.update(path.name.encode() + b":" + path.read_bytes())
    return h.digest()


_CODE = _code_fingerprint()


def content_key(*parts: Any) -> str:
    """A hex SHA-256 of the inputs (numbers, strings, arrays, sequences, dicts, dataclasses)
    and of the planners' source code."""
    h = hashlib.sha256(b"forklift-env cache %d;" % FORMAT_VERSION + _CODE)
    _feed(h, parts)
    return h.hexdigest()


def _nbytes(value: Any, depth: int = 0) -> int:
    """The bytes of the numpy arrays a value holds (fields, sequences, dicts; 4 levels)."""
    if isinstance(value, np.ndarray):
        return int(value.nbytes)
    if depth > 4:
        return 0
    if isinstance(value, list | tuple):
        return sum(_nbytes(v, depth + 1) for v in value)
    if isinstance(value, dict):
        return sum(_nbytes(v, depth + 1) for v in value.values())
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return sum(_nbytes(getattr(value, f.name), depth + 1) for f in dataclasses.fields(value))
    return 0


def set_cache_dir(folder: str | os.PathLike[str] | None) -> None:
    """Keep values on disk in ``folder`` (created when needed); None: memory only (and the
    environment variable is no longer read)."""
    global _disk_dir, _disk_from_env
    with _lock:
        _disk_dir = None if folder is None else Path(folder)
        _disk_from_env = False


def cache_dir() -> Path | None:
    """The disk cache folder in use, or None."""
    if _disk_from_env:
        env = os.environ.get(CACHE_DIR_ENV, "")
        return Path(env) if env else None
    return _disk_dir


def clear_memory() -> None:
    """Drop every value kept in memory (and the statistics)."""
    global _memory_bytes
    with _lock:
        _memory.clear()
        _memory_bytes = 0
        _stats.clear()


def cache_stats() -> dict[str, dict[str, int]]:
    """Per kind: ``memory`` hits, ``disk`` hits and ``computed`` values since the last clear."""
    with _lock:
        return {k: dict(v) for k, v in _stats.items()}


def _count(kind: str, what: str) -> None:
    s = _stats.setdefault(kind, {"memory": 0, "disk": 0, "computed": 0})
    s[what] += 1


def _remember(kind: str, key: str, value: Any) -> None:
    global _memory_bytes
    size = _nbytes(value)
    with _lock:
        old = _memory.pop((kind, key), None)
        if old is not None:
            _memory_bytes -= old[1]
        _memory[(kind, key)] = (value, size)
        _memory_bytes += size
        while _memory_bytes > MEMORY_LIMIT_BYTES and len(_memory) > 1:
            _, (_, dropped) = _memory.popitem(last=False)
            _memory_bytes -= dropped


def _disk_path(folder: Path, kind: str, key: str) -> Path:
    return folder / kind / f"{key}.pkl"


def _read_disk(path: Path) -> tuple[bool, Any]:
    try:
        with open(path, "rb") as f:
            return True, pickle.load(f)
    except FileNotFoundError:
        return False, None
    except Exception:  # a truncated or foreign file: recompute (and overwrite it)
        return False, None


def _write_disk(path: Path, value: Any) -> None:
    """Pickle to a temporary file beside ``path``, then rename it into place (atomic)."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem[:16]}.", suffix=".tmp", dir=path.parent)
    except OSError:
        return  # an unwritable cache folder only costs the recomputation next time
    try:
        with os.fdopen(fd, "wb") as f:
            pickle.dump(value, f, protocol=pickle.HIGHEST_PROTOCOL)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def cached(kind: str, key: str, compute: Callable[[], T], *, disk: bool = True) -> T:
    """The value stored under (kind, key), else ``compute()`` stored and returned.

    kind : a short folder-safe name of what is stored (e.g. ``"kernels"``); key : a
    ``content_key`` of every input ``compute`` depends on; disk : also use the disk cache
    (when one is set). Values must not be mutated by the caller (they are shared).
    """
    with _lock:
        hit = _memory.get((kind, key))
        if hit is not None:
            _memory.move_to_end((kind, key))
            _count(kind, "memory")
            return hit[0]
    folder = cache_dir() if disk else None
    if folder is not None:
        found, value = _read_disk(_disk_path(folder, kind, key))
        if found:
            _remember(kind, key, value)
            with _lock:
                _count(kind, "disk")
            return value
    value = compute()
    _remember(kind, key, value)
    with _lock:
        _count(kind, "computed")
    if folder is not None:
        _write_disk(_disk_path(folder, kind, key), value)
    return value


# --------------------------------------------------------------------------- keyed values


def robot_parts_key(parts: Any, spreads_m: Any) -> list[Any]:
    """The robot's solids at every spread (a callable ``spread_m -> parts`` is evaluated),
    the part of a key that says which robot was drawn."""
    spreads = [float(s) for s in spreads_m]
    if callable(parts):
        return [list(parts(s)) for s in spreads]
    return [list(parts)]


def cached_robot_kernels(parts: Any, resolution_m: float, *args: Any, **kwargs: Any) -> Any:
    """``planners.robot_kernels.robot_kernels`` with the same arguments, cached per robot
    (its solids at every spread), resolution, orientations, spreads, bands, margins, V_A
    and k (kind ``"kernels"``, on disk too when a cache folder is set)."""
    from planners.robot_kernels import robot_kernels

    spreads = args[1] if len(args) > 1 else kwargs.get("spreads_m", (0.0,))
    key = content_key(
        "robot_kernels",
        robot_parts_key(parts, spreads),
        float(resolution_m),
        [np.asarray(a) if isinstance(a, np.ndarray) else a for a in args],
        {k: v for k, v in kwargs.items() if k != "max_bytes"},
    )
    return cached("kernels", key, lambda: robot_kernels(parts, resolution_m, *args, **kwargs))
