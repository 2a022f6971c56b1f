"""A message channel between two processes through shared memory.

A pipe hands each message to the kernel and wakes the process that sleeps on it; on a
virtual machine that wake-up, and the cold caches of a process that slept, cost more than
a round of a vector env's block. A ``Channel`` writes each pickled message into a buffer
shared by the two processes (one per direction), headed by the message's sequence number
and length; the reader polls the sequence number for up to ``spin_s`` seconds (staying on
its core) and then sleeps on a semaphore the writer releases after each message. The
sequence numbers, not the semaphore, say what has been sent and read, so an interrupt
(Ctrl-C) anywhere in ``send``, ``recv`` or ``poll`` loses no message and reads none twice:
``pending`` tells whether an answer is still due, and a wake-up the interrupt took costs
only a ``CHECK_S`` wait. Messages larger than the buffer go through the pipe the channel also
holds (with SIGINT held back while the bytes move, so that none is cut in two). A reader
that sleeps wakes every ``CHECK_S`` seconds to ask whether its peer still lives: a lost
peer raises ``EOFError``, as a pipe's would.

    parent_end, child_end = channel_pair(context, capacity_bytes=1 << 20)
    # pass child_end to the child process (as an argument of its Process), then in each:
    channel = parent_end.open(spin_s=0.002, peer_alive=proc.is_alive)
    channel.send(message); reply = channel.recv()
"""

from __future__ import annotations

import contextlib
import math
import os
import pickle
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

#: How often (s) a reader that sleeps on its semaphore checks that its peer lives.
CHECK_S = 0.1
#: The header of a buffer: the sequence number of the message in it (1, 2, ...) and its
#: length in bytes (``_IN_PIPE``: the message went through the pipe), int64 each.
_HEADER = 16
#: The length written when the message went through the pipe.
_IN_PIPE = -1
#: A message's bytes: a prefix (the offset and the length of its pickled part, int64
#: each), the bytes of each array sent beside it, each from an offset that is a multiple
#: of ``_ALIGN``, then the pickled part (the message and the arrays' layout). The arrays'
#: places depend on their layout alone, so that both ends keep their views of the buffer
#: per layout.
_PREFIX = 16
_ALIGN = 16
#: The most layouts an end keeps the views of (more are made afresh each time).
_LAYOUTS = 64

#: The dtype and shape of each array beside a message, as pickled with it.
Layout = tuple[tuple[str, tuple[int, ...]], ...]


def _places(nbytes: Sequence[int]) -> list[int]:
    """Where each array of ``nbytes`` bytes starts in a message, then where its pickled
    part starts."""
    places = []
    at = _PREFIX
    for count in nbytes:
        at = -(-at // _ALIGN) * _ALIGN
        places.append(at)
        at += count
    places.append(at)
    return places


@dataclass(frozen=True)
class _Plan:
    """The places of the arrays of one layout in a message: the layout (as pickled), each
    array's place and byte count, and where the pickled part starts."""

    layout: Layout
    starts: tuple[int, ...]
    counts: tuple[int, ...]
    meta_at: int

    @classmethod
    def of(cls, layout: Layout) -> _Plan:
        counts = [np.dtype(dtype).itemsize * math.prod(shape) for dtype, shape in layout]
        places = _places(counts)
        return cls(layout, tuple(places[:-1]), tuple(counts), places[-1])

    def views(self, payload: np.ndarray) -> list[np.ndarray]:
        """The arrays in the bytes ``payload`` of a message of this layout."""
        return [
            payload[start : start + count].view(dtype).reshape(shape)
            for (dtype, shape), start, count in zip(
                self.layout, self.starts, self.counts, strict=True
            )
        ]


def _send_plan(arrays: Sequence[np.ndarray]) -> _Plan:
    """The plan of the layout of ``arrays``; arrays of objects or records are refused."""
    for a in arrays:
        if a.dtype.hasobject or a.dtype.names is not None:
            raise ValueError(
                "Channel.send: arrays of objects or records go in the message, not beside it"
            )
    return _Plan.of(tuple((a.dtype.str, a.shape) for a in arrays))


@dataclass(frozen=True)
class ChannelEnd:
    """What one process needs of a channel (picklable while a process is spawned): the
    buffers it writes and reads (shared ``multiprocessing`` arrays of bytes), the
    semaphores that hand a message over in each direction, and its end of the pipe."""

    out_buffer: Any
    in_buffer: Any
    out_ready: Any
    in_ready: Any
    pipe: Connection

    def open(self, spin_s: float, peer_alive: Callable[[], bool]) -> Channel:
        """This end as a ``Channel`` (``peer_alive``: whether the other process lives)."""
        return Channel(self, spin_s, peer_alive)


def channel_pair(context: Any, capacity_bytes: int) -> tuple[ChannelEnd, ChannelEnd]:
    """Two ends of a channel whose messages of up to ``capacity_bytes`` pickled bytes go
    through shared memory (``context``: a ``multiprocessing`` context)."""
    if capacity_bytes < 1:
        raise ValueError(f"capacity_bytes must be >= 1, got {capacity_bytes!r}")
    a_to_b = context.RawArray("b", _HEADER + capacity_bytes)
    b_to_a = context.RawArray("b", _HEADER + capacity_bytes)
    a_ready, b_ready = context.Semaphore(0), context.Semaphore(0)
    a_pipe, b_pipe = context.Pipe()
    return (
        ChannelEnd(a_to_b, b_to_a, a_ready, b_ready, a_pipe),
        ChannelEnd(b_to_a, a_to_b, b_ready, a_ready, b_pipe),
    )


class Channel:
    """One process's end of a channel: ``send`` a message, ``recv`` the other's."""

    def __init__(self, end: ChannelEnd, spin_s: float, peer_alive: Callable[[], bool]) -> None:
        self.spin_s = float(spin_s)
        self.pipe = end.pipe
        self._peer_alive = peer_alive
        out = np.frombuffer(end.out_buffer, dtype=np.uint8)
        into = np.frombuffer(end.in_buffer, dtype=np.uint8)
        self._out, self._in = out[_HEADER:], into[_HEADER:]
        self._out_head = out[:_HEADER].view(np.int64)  # [sequence number, length]
        self._in_head = into[:_HEADER].view(np.int64)
        self._capacity = self._out.size
        self._out_ready = end.out_ready
        self._in_ready = end.in_ready
        #: the messages read so far (the sequence number of the last)
        self._read = 0
        #: (sequence number, bytes) of a message read from the pipe but not yet counted
        #: as read (its reading was interrupted): the next recv takes it from here
        self._stash: tuple[int, bytes] | None = None
        #: per layout of arrays (their dtypes and shapes), its plan and the views of the
        #: out buffer the arrays are written into
        self._send_plans: dict[tuple[Any, ...], tuple[_Plan, list[np.ndarray]]] = {}
        #: per layout, the views of the in buffer its arrays are read from
        self._recv_views: dict[Layout, list[np.ndarray]] = {}
        #: (message, layout, their pickled bytes) of the last message sent with ``reuse``
        self._sent: tuple[Any, Any, bytes] | None = None
        #: (pickled bytes, (message, layout)) of the last message received, if ``reuse``
        #: accepted it
        self._received: tuple[bytes, tuple[Any, Any]] | None = None
        #: (place, bytes) of the pickled part the out buffer holds
        self._written: tuple[int, bytes] | None = None
        self._out_prefix = self._out[:_PREFIX].view(np.int64)
        self._in_prefix = self._in[:_PREFIX].view(np.int64)

    def send(self, message: Any, arrays: Sequence[np.ndarray] = (), reuse: bool = False) -> None:
        """Hand ``message`` (any picklable value) to the other process, with ``arrays``
        (numpy arrays of numbers or bools) beside it: their bytes are copied as they are,
        not pickled (``recv_arrays`` gives them back). ``reuse``: ``message`` cannot have
        changed since it was last sent with ``reuse`` if it is the very same object (the
        bytes pickled then are sent again)."""
        key = tuple((a.dtype, a.shape) for a in arrays)
        known = self._send_plans.get(key)
        if known is None:
            plan = _send_plan(arrays)
            fits = plan.meta_at <= self._capacity
            known = (plan, plan.views(self._out) if fits else [])
            if len(self._send_plans) < _LAYOUTS:
                self._send_plans[key] = known
        plan, views = known
        last = self._sent
        if reuse and last is not None and last[0] is message and last[1] is plan.layout:
            meta = last[2]
        else:
            meta = pickle.dumps((message, plan.layout), protocol=pickle.HIGHEST_PROTOCOL)
            self._sent = (message, plan.layout, meta) if reuse else None
        n = plan.meta_at + len(meta)
        seq = int(self._out_head[0]) + 1
        if n <= self._capacity:
            keep = self._written == (plan.meta_at, meta)  # the same bytes: no array over them
            self._written = None  # until the buffer holds this message whole (an interrupt)
            for view, a in zip(views, arrays, strict=True):
                view[...] = a
            if not keep:
                self._out[plan.meta_at : n] = np.frombuffer(meta, dtype=np.uint8)
            self._written = (plan.meta_at, meta)
            self._out_prefix[0] = plan.meta_at
            self._out_prefix[1] = len(meta)
            self._out_head[1] = n
            _barrier()
            self._out_head[0] = seq  # the message is sent
            self._out_ready.release()
            return
        payload = np.empty(n, dtype=np.uint8)
        for view, a in zip(plan.views(payload), arrays, strict=True):
            view[...] = a
        payload[plan.meta_at : n] = np.frombuffer(meta, dtype=np.uint8)
        payload[:_PREFIX].view(np.int64)[:] = (plan.meta_at, len(meta))
        with _sigint_held():  # the reader reads the pipe once told to (a full pipe blocks)
            self._out_head[1] = _IN_PIPE
            _barrier()
            self._out_head[0] = seq
            self._out_ready.release()
            self.pipe.send_bytes(payload.data)

    def pending(self) -> bool:
        """Whether a message this end sent has not been answered (read) yet: for a channel
        that answers every message with one."""
        return int(self._out_head[0]) > self._read

    def poll(self, timeout_s: float) -> bool:
        """Whether the other process's next message is ready within ``timeout_s`` seconds
        (without reading it), or the other process is gone (``recv`` then raises)."""
        deadline = time.perf_counter() + max(0.0, timeout_s)
        while not self._arrived():
            if not self._peer_alive():
                return True
            left = deadline - time.perf_counter()
            if left <= 0.0:
                return False
            self._in_ready.acquire(True, min(CHECK_S, left))
        return True

    def recv(self) -> Any:
        """The other process's next message (the arrays sent beside it dropped): polled for
        up to ``spin_s`` seconds, then slept on. Raises ``EOFError`` when the other process
        is gone."""
        return self.recv_arrays()[0]

    def recv_arrays(
        self,
        take: Callable[[Any], Any] | None = None,
        reuse: Callable[[Any], bool] | None = None,
    ) -> tuple[Any, list[np.ndarray]]:
        """The other process's next message and the arrays sent beside it, as ``recv``.
        The arrays are views of the shared buffer, valid until the other process sends
        again (in a channel used call and answer: until this end's next ``send``); copy
        what must outlive that. ``take``: applied to the message before it counts as
        read (interrupted, the message stays unread and is taken again by the next
        ``recv``), its answer returned instead of the message. ``reuse``: whether a message
        may be given again (one that neither end changes, nor anything it holds): a message
        whose pickled bytes are those of the last one received, which ``reuse`` accepted,
        is that very object (not unpickled again, nor asked to ``reuse`` again: pass the
        same ``reuse`` every time)."""
        woken = self._arrived() or self._wait()
        if int(self._in_head[1]) == _IN_PIPE:
            stash = self._stash
            if stash is None or stash[0] != self._read + 1:
                with _sigint_held():  # kept until the message counts as read
                    stash = self._stash = (self._read + 1, self.pipe.recv_bytes())
            payload = np.frombuffer(stash[1], dtype=np.uint8)
            meta_at, size = payload[:_PREFIX].view(np.int64).tolist()
            message, layout = pickle.loads(payload[meta_at : meta_at + size].tobytes())
            arrays = _Plan.of(layout).views(payload) if layout else []
        else:
            meta_at, size = self._in_prefix.tolist()
            meta = self._in[meta_at : meta_at + size].tobytes()
            last = self._received
            if reuse is not None and last is not None and last[0] == meta:
                message, layout = last[1]
            else:
                message, layout = pickle.loads(meta)
                kept = reuse is not None and reuse(message)
                self._received = (meta, (message, layout)) if kept else None
            if not layout:
                arrays = []
            elif (known := self._recv_views.get(layout)) is not None:
                arrays = list(known)
            else:
                arrays = _Plan.of(layout).views(self._in)
                if len(self._recv_views) < _LAYOUTS:
                    self._recv_views[layout] = arrays
        if take is not None:
            message = take(message)
        self._read += 1  # read: the next recv waits for the next message
        self._stash = None
        if not woken:  # one wake-up per message, so that a sleeper is woken by its own
            self._in_ready.acquire(False)
        return message, arrays

    def _arrived(self) -> bool:
        if int(self._in_head[0]) > self._read:
            _barrier()
            return True
        return False

    def _wait(self) -> bool:
        """Wait for the next message; whether a wake-up was taken for it."""
        if self.spin_s > 0.0:
            deadline = time.perf_counter() + self.spin_s
            while time.perf_counter() < deadline:
                if self._arrived():
                    return False
                os.sched_yield()  # the other process may need this core
        woken = False
        while not self._arrived():
            woken = bool(self._in_ready.acquire(True, CHECK_S))
            if not woken and not self._peer_alive():
                if self._arrived():  # its last message, sent before it stopped
                    return False
                raise EOFError("the other process of the channel is gone")
        return woken

    def close(self) -> None:
        self.pipe.close()


def _barrier() -> None:
    """A memory barrier (a lock's acquire and release): the writes before it are seen
    before the writes after it, the data before the sequence number that announces it
    (and, for the reader, the sequence number before the data it reads). The lock is its
    own, so that an interrupt between the two calls leaves no lock held."""
    lock = threading.Lock()
    lock.acquire()
    lock.release()


@contextlib.contextmanager
def _sigint_held() -> Iterator[None]:
    """SIGINT held back (in the main thread, where the platform allows it) while a message
    moves through the pipe: a Ctrl-C then arrives after it, not half-way."""
    if (
        not hasattr(signal, "pthread_sigmask")
        or threading.current_thread() is not threading.main_thread()
    ):
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)
