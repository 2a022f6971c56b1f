"""Reading a scene file with bounds: a regular file of limited size, read once, and YAML
parsed by the YAML 1.2 core schema with no aliases, no duplicate keys and a depth limit.

``read_text(path, field)`` opens ``path`` without blocking, refuses anything but a regular
file (a folder, FIFO, device or socket) and reads at most ``MAX_SCENE_FILE_BYTES``.
``parse_yaml(text, field)`` parses it: ``true``/``false``, ``null``, decimal, ``0o`` and
``0x`` integers and decimal floats (``1e3`` too) as YAML 1.2 reads them, everything else a
string (``yes``, ``1:30``, ``012`` and ``2001-12-14`` are not YAML 1.1's bool, 90, 10 and
date). Both raise ``InputError`` (a ``ValueError``) with a one-line message.
"""

from __future__ import annotations

import errno
import os
import re
import stat
from pathlib import Path
from typing import Any

import yaml

from forklift_env.limits import (
    MAX_INTEGER_DIGITS,
    MAX_PATH_BYTES,
    MAX_PATH_COMPONENT_BYTES,
    MAX_SCENE_FILE_BYTES,
    MAX_YAML_DEPTH,
    show,
)


class InputError(ValueError):
    """Input that cannot be read; the message starts with the field or option."""


#: The kinds of file that are not regular files: (test of ``st_mode``, name), for messages.
FILE_KINDS = (
    (stat.S_ISDIR, "a folder"),
    (stat.S_ISFIFO, "a FIFO"),
    (stat.S_ISCHR, "a character device"),
    (stat.S_ISBLK, "a block device"),
    (stat.S_ISSOCK, "a socket"),
)


def check_path(text: str, field: str) -> None:
    """Refuse a path with a NUL byte, longer than ``MAX_PATH_BYTES`` or with a component
    longer than ``MAX_PATH_COMPONENT_BYTES`` (bytes in the file system's encoding)."""
    if "\0" in text:
        raise InputError(f"{field}: the path {show(text)} contains a NUL byte")
    raw = os.fsencode(text)
    if len(raw) > MAX_PATH_BYTES:
        raise InputError(
            f"{field}: the path {show(text)} is {len(raw)} bytes long, more than {MAX_PATH_BYTES}"
        )
    longest = max((len(part) for part in raw.split(b"/")), default=0)
    if longest > MAX_PATH_COMPONENT_BYTES:
        raise InputError(
            f"{field}: the path {show(text)} has a name of {longest} bytes, more than "
            f"{MAX_PATH_COMPONENT_BYTES}"
        )


def describe_os_error(exc: OSError) -> str:
    """A short reason for an ``OSError`` (``ELOOP`` is a symbolic link loop)."""
    if exc.errno == errno.ELOOP:
        return "a symbolic link loop"
    return exc.strerror or type(exc).__name__


def open_regular(
    path: str | Path, field: str, max_bytes: int, noun: str = "file"
) -> tuple[int, int]:
    """Open ``path`` for reading without blocking on a FIFO; (file descriptor, size) of a
    regular file of at most ``max_bytes``. Refuses every other kind of file by name;
    messages start with ``field`` and call the file ``noun``."""
    text = str(path)
    check_path(text, field)
    try:
        fd = os.open(text, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise InputError(f"{field}: {noun} {show(text)} does not exist") from None
    except OSError as exc:
        raise InputError(f"{field}: cannot open {show(text)}: {describe_os_error(exc)}") from None
    try:
        info = os.fstat(fd)
        for test, kind in FILE_KINDS:
            if test(info.st_mode):
                raise InputError(f"{field}: {noun} {show(text)} is {kind}, not a regular file")
        if not stat.S_ISREG(info.st_mode):
            raise InputError(f"{field}: {noun} {show(text)} is not a regular file")
        if info.st_size > max_bytes:
            raise InputError(
                f"{field}: {noun} {show(text)} is {info.st_size} bytes, more than the "
                f"{max_bytes} accepted"
            )
    except BaseException:
        os.close(fd)
        raise
    return fd, info.st_size


def read_bytes(path: str | Path, field: str, max_bytes: int, noun: str = "file") -> bytes:
    """The whole content of the regular file ``path`` (at most ``max_bytes``), read once."""
    fd, _ = open_regular(path, field, max_bytes, noun)
    try:
        os.set_blocking(fd, True)
        chunks = []
        total = 0
        while True:
            chunk = os.read(fd, min(1 << 20, max_bytes + 1 - total))
            if not chunk:
                break
            chunks.append(chunk)
            total += len(chunk)
            if total > max_bytes:  # the file grew while it was read
                raise InputError(f"{field}: {show(str(path))} is more than {max_bytes} bytes")
    except OSError as exc:
        raise InputError(
            f"{field}: cannot read {show(str(path))}: {describe_os_error(exc)}"
        ) from None
    finally:
        os.close(fd)
    return b"".join(chunks)


def read_text(
    path: str | Path, field: str, max_bytes: int = MAX_SCENE_FILE_BYTES, noun: str = "file"
) -> str:
    """The UTF-8 text of the regular file ``path`` (see ``read_bytes``)."""
    data = read_bytes(path, field, max_bytes, noun)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(
            f"{field}: {show(str(path))} is not UTF-8 text (byte {exc.start})"
        ) from None


# --------------------------------------------------------------------------- YAML


#: Longest text of a floating-point number.
MAX_FLOAT_CHARS = 64
_INT_RE = re.compile(r"^(?:[-+]?[0-9]+|0o[0-7]+|0x[0-9a-fA-F]+)$")
_FLOAT_RE = re.compile(
    r"^(?:[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?"
    r"|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$"
)


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader with the YAML 1.2 core schema, no aliases or merge keys, no
    duplicate keys and at most ``MAX_YAML_DEPTH`` levels of collections."""

    yaml_implicit_resolvers: dict[Any, Any] = {}
    _depth = 0

    def compose_node(self, parent: Any, index: Any) -> Any:
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            raise _error(event.start_mark, "aliases (*name) are not accepted")
        if self.check_event(yaml.MappingStartEvent, yaml.SequenceStartEvent):
            self._depth += 1
            if self._depth > MAX_YAML_DEPTH:
                raise _error(
                    self.peek_event().start_mark,
                    f"nested more than {MAX_YAML_DEPTH} levels deep",
                )
            try:
                return super().compose_node(parent, index)
            finally:
                self._depth -= 1
        return super().compose_node(parent, index)

    def construct_mapping(self, node: Any, deep: bool = False) -> Any:
        if not isinstance(node, yaml.MappingNode):
            return super().construct_mapping(node, deep=deep)
        seen: set[Any] = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                raise _error(key_node.start_mark, "merge keys (<<) are not accepted")
            key = self.construct_object(key_node, deep=True)
            try:
                duplicate = key in seen
            except TypeError:
                raise _error(key_node.start_mark, "a mapping key must be a plain value") from None
            if duplicate:
                raise _error(key_node.start_mark, f"duplicate key {show(key)}")
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def _error(mark: Any, problem: str) -> yaml.MarkedYAMLError:
    return yaml.MarkedYAMLError(problem=problem, problem_mark=mark)


def _construct_int(loader: _Loader, node: Any) -> int:
    text = str(loader.construct_scalar(node))
    if not _INT_RE.match(text):
        raise _error(node.start_mark, f"{show(text)} is not a YAML 1.2 integer")
    digits = text.lstrip("+-")
    if len(digits) > MAX_INTEGER_DIGITS:
        raise _error(node.start_mark, f"an integer of more than {MAX_INTEGER_DIGITS} digits")
    if digits.startswith("0o"):
        return int(digits[2:], 8)
    if digits.startswith("0x"):
        return int(digits[2:], 16)
    return int(text, 10)


def _construct_float(loader: _Loader, node: Any) -> float:
    text = str(loader.construct_scalar(node))
    if not (_FLOAT_RE.match(text) or _INT_RE.match(text)):
        raise _error(node.start_mark, f"{show(text)} is not a YAML 1.2 number")
    if len(text) > MAX_FLOAT_CHARS:
        raise _error(node.start_mark, f"a number of more than {MAX_FLOAT_CHARS} characters")
    low = text.lower()
    if low.endswith(".inf"):
        return float("-inf") if low.startswith("-") else float("inf")
    if low == ".nan":
        return float("nan")
    if low.startswith(("0o", "0x")):
        return float(_construct_int(loader, node))
    return float(low)


def _construct_bool(loader: _Loader, node: Any) -> bool:
    text = str(loader.construct_scalar(node))
    if text.lower() not in ("true", "false"):
        raise _error(node.start_mark, f"{show(text)} is not true or false")
    return text.lower() == "true"


def _refuse_tag(loader: _Loader, node: Any) -> Any:
    raise _error(node.start_mark, f"the tag {show(node.tag)} is not accepted")


for _tag, _regexp, _first in (
    ("bool", re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"), "tTfF"),
    ("null", re.compile(r"^(?:~|null|Null|NULL|)$"), "~nN"),
    ("int", _INT_RE, "-+0123456789"),
    ("float", _FLOAT_RE, "-+0123456789."),
):
    _Loader.add_implicit_resolver(f"tag:yaml.org,2002:{_tag}", _regexp, list(_first))
_Loader.add_implicit_resolver("tag:yaml.org,2002:null", re.compile(r"^$"), [""])
_Loader.add_constructor("tag:yaml.org,2002:int", _construct_int)
_Loader.add_constructor("tag:yaml.org,2002:float", _construct_float)
_Loader.add_constructor("tag:yaml.org,2002:bool", _construct_bool)
for _tag in ("timestamp", "binary", "omap", "pairs", "set", "value", "merge"):
    _Loader.add_constructor(f"tag:yaml.org,2002:{_tag}", _refuse_tag)


def parse_yaml(text: str, field: str, name: str = "") -> Any:
    """Parse scene YAML (see the module docstring); ``InputError`` with line and column,
    starting with ``field`` and naming the file ``name``."""
    try:
        return yaml.load(text, Loader=_Loader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise InputError(
            f"{field}: malformed YAML{' in ' + name if name else ''}{where}: "
            f"{show_problem(problem)}"
        ) from None
    except RecursionError:
        raise InputError(f"{field}: YAML nested too deeply") from None


def show_problem(problem: str) -> str:
    """A YAML problem description cut to one short line."""
    line = " ".join(str(problem).split())
    return line if len(line) <= 120 else line[:117] + "..."
