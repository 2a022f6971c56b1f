"""A message channel between two processes through shared memory.

A pipe hands each message to the kernel and wakes the process that sleeps on it; on a
virtual machine that wake-up, and the cold caches of a process that slept, cost more than
a round of a vector env's block. A ``Channel`` writes each pickled message into a buffer
shared by the two processes (one per direction) and hands it over by a semaphore; the
reader polls the semaphore for up to ``spin_s`` seconds (staying on its core) before it
sleeps on it. Messages larger than the buffer go through the pipe the channel also holds
(the semaphore still says when). The semaphores order the buffer's writes before their
reads. A reader that sleeps wakes every ``CHECK_S`` seconds to ask whether its peer still
lives: a lost peer raises ``EOFError``, as a pipe's would.

    parent_end, child_end = channel_pair(context, capacity_bytes=1 << 20)
    # pass child_end to the child process (as an argument of its Process), then in each:
    channel = parent_end.open(spin_s=0.002, peer_alive=proc.is_alive)
    channel.send(message); reply = channel.recv()
"""

from __future__ import annotations

import os
import pickle
import time
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

#: How often (s) a reader that sleeps on its semaphore checks that its peer lives.
CHECK_S = 0.1
#: The size of a message's length field (bytes, little-endian signed).
_HEADER = 8
#: The length written when the message went through the pipe.
_IN_PIPE = -1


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
        self._out = np.frombuffer(end.out_buffer, dtype=np.uint8)
        self._in = np.frombuffer(end.in_buffer, dtype=np.uint8)
        self._capacity = self._out.size - _HEADER
        self._out_ready = end.out_ready
        self._in_ready = end.in_ready
        #: whether the peer's next message is known to be ready (taken from its semaphore
        #: by a ``poll`` or by a ``recv`` interrupted before it read the message)
        self._taken = False

    def send(self, message: Any) -> None:
        """Hand ``message`` (any picklable value) to the other process."""
        data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
        n = len(data)
        if n <= self._capacity:
            self._out[_HEADER : _HEADER + n] = np.frombuffer(data, dtype=np.uint8)
            self._out[:_HEADER] = np.frombuffer(n.to_bytes(_HEADER, "little"), dtype=np.uint8)
            self._out_ready.release()
        else:  # the reader reads the pipe once told to (a full pipe blocks this write)
            self._out[:_HEADER] = np.frombuffer(
                _IN_PIPE.to_bytes(_HEADER, "little", signed=True), dtype=np.uint8
            )
            self._out_ready.release()
            self.pipe.send_bytes(data)

    def poll(self, timeout_s: float) -> bool:
        """Whether the other process's next message is ready within ``timeout_s`` seconds
        (without reading it)."""
        if not self._taken:
            self._taken = bool(self._in_ready.acquire(True, max(0.0, timeout_s)))
        return self._taken

    def recv(self) -> Any:
        """The other process's next message: polled for up to ``spin_s`` seconds, then
        slept on. Raises ``EOFError`` when the other process is gone."""
        if not self._taken:
            self._taken = self._wait()
        n = int.from_bytes(self._in[:_HEADER].tobytes(), "little", signed=True)
        data = (
            self.pipe.recv_bytes() if n == _IN_PIPE else self._in[_HEADER : _HEADER + n].tobytes()
        )
        self._taken = False
        return pickle.loads(data)

    def _wait(self) -> bool:
        ready = self._in_ready
        if self.spin_s > 0.0:
            deadline = time.perf_counter() + self.spin_s
            while time.perf_counter() < deadline:
                if ready.acquire(False):
                    return True
                os.sched_yield()  # the other process may need this core
        while not ready.acquire(True, CHECK_S):
            if not self._peer_alive():
                if ready.acquire(False):  # its last message, sent before it stopped
                    return True
                raise EOFError("the other process of the channel is gone")
        return True

    def close(self) -> None:
        self.pipe.close()
