"""The shared-memory message channel of the vector env's worker processes."""

from __future__ import annotations

import multiprocessing
import threading
from typing import Any

import numpy as np
import pytest

from forklift_env.channel import ChannelEnd, channel_pair

SPAWN = multiprocessing.get_context("spawn")


def _echo(end: ChannelEnd) -> None:
    """A child process: answer every message with (its length, the message) until None."""
    import os

    parent = os.getppid()
    channel = end.open(0.001, lambda: os.getppid() == parent)
    while (message := channel.recv()) is not None:
        channel.send((len(message), message))
    channel.send("bye")
    channel.close()


def test_messages_round_trip_between_processes_in_memory_and_by_pipe() -> None:
    ends = channel_pair(SPAWN, capacity_bytes=4096)
    proc = SPAWN.Process(target=_echo, args=(ends[1],), daemon=True)
    proc.start()
    ends[1].pipe.close()
    channel = ends[0].open(0.001, proc.is_alive)
    rng = np.random.default_rng(0)
    # small ones through the shared buffer, one far over it (and over a pipe's own
    # buffer, 64 KiB) through the pipe, and small ones again after it
    for size in (1, 100, 4000, 1 << 20, 10, 3000):
        data = rng.integers(0, 256, size, dtype=np.uint8).tobytes()
        channel.send(data)
        assert channel.recv() == (size, data)
    channel.send(None)
    assert channel.recv() == "bye"
    proc.join(timeout=30)
    assert proc.exitcode == 0


def test_poll_recv_pending_and_a_lost_peer() -> None:
    a_end, b_end = channel_pair(SPAWN, capacity_bytes=64)
    a = a_end.open(0.0, lambda: True)
    b = b_end.open(0.0, lambda: True)
    assert not b.poll(0.0) and not a.pending()
    a.send({"x": 1})
    assert a.pending()  # sent, not answered
    assert b.poll(0.0) and b.poll(0.0)  # a poll does not read the message
    assert b.recv() == {"x": 1}
    assert not b.poll(0.0)
    b.send("answer")
    assert a.recv() == "answer" and not a.pending()
    a.send(list(range(100)))  # over the 64-byte buffer: through the pipe
    assert b.recv() == list(range(100))
    # the reader wakes while it sleeps to ask whether its peer lives
    alive = [True]
    lost = b_end.open(0.0, lambda: alive[0])
    lost._read = b._read
    timer = threading.Timer(0.3, lambda: alive.__setitem__(0, False))
    timer.start()
    with pytest.raises(EOFError, match="gone"):
        lost.recv()
    timer.join()
    assert lost.poll(5.0)  # a lost peer: poll answers at once (recv then raises)
    # a message sent before the peer was lost is still read
    a.send("last")
    assert lost.recv() == "last"


def test_an_interrupted_receive_loses_no_message(monkeypatch: pytest.MonkeyPatch) -> None:
    """A Ctrl-C while the message is being unpickled, or after the wake-up was taken:
    the message stays unread and the next recv gets it, once."""
    a_end, b_end = channel_pair(SPAWN, capacity_bytes=1024)
    a = a_end.open(0.0, lambda: True)
    b = b_end.open(0.0, lambda: True)
    a.send("one")
    import forklift_env.channel as channel_module

    real_loads = channel_module.pickle.loads
    calls = [0]

    def interrupted_once(data: bytes) -> object:
        calls[0] += 1
        if calls[0] == 1:
            raise KeyboardInterrupt
        return real_loads(data)

    monkeypatch.setattr(channel_module.pickle, "loads", interrupted_once)
    with pytest.raises(KeyboardInterrupt):
        b.recv()
    assert b.poll(0.0) and b.recv() == "one"
    # a wake-up taken by someone else (an interrupted wait): the message is still seen
    b.send("two")
    assert a._in_ready.acquire(False)
    assert a.recv() == "two" and not a.pending()
    a.send("three")
    assert b.recv() == "three" and not b.poll(0.0)


def test_capacity_is_checked() -> None:
    with pytest.raises(ValueError, match="capacity_bytes"):
        channel_pair(SPAWN, capacity_bytes=0)


def test_arrays_beside_a_message_keep_dtype_shape_and_bytes() -> None:
    """Numeric arrays sent beside a message come back with their dtype, shape and bytes,
    through the shared buffer and (too large for it) through the pipe; arrays of objects
    are refused."""
    a_end, b_end = channel_pair(SPAWN, capacity_bytes=4096)
    a = a_end.open(0.0, lambda: True)
    b = b_end.open(0.0, lambda: True)
    rng = np.random.default_rng(1)
    arrays = [
        rng.random((7, 5)).astype(np.float32),
        np.array(3.25),  # no axes
        rng.random(13) < 0.5,
        np.zeros((0, 4)),  # empty
        rng.integers(-9, 9, (3, 2, 2)),
        rng.random((4, 6))[:, ::2],  # not contiguous
    ]
    for scale in (1, 40):  # 40 times over: beyond the buffer, through the pipe
        sent = [np.tile(x, (scale,) + (1,) * (x.ndim - 1)) if x.ndim else x for x in arrays]
        a.send(("step", scale), sent)
        message, got = b.recv_arrays()
        assert message == ("step", scale)
        assert len(got) == len(sent)
        for x, y in zip(sent, got, strict=True):
            assert y.dtype == x.dtype and y.shape == x.shape
            np.testing.assert_array_equal(y, x)
        assert scale == 1 or sum(x.nbytes for x in sent) > 4096
    a.send("plain")
    assert b.recv_arrays() == ("plain", [])
    with pytest.raises(ValueError, match="objects"):
        a.send("x", [np.array([None, (1, 2)], dtype=object)])
    with pytest.raises(ValueError, match="records"):
        a.send("x", [np.zeros(2, dtype=[("a", np.int32), ("b", np.float64)])])


def test_layouts_that_come_again_carry_the_new_bytes() -> None:
    """Both ends keep their views of the buffer per layout of arrays: a layout sent
    again, after others, carries that message's bytes, and a message's pickled part of
    any length leaves the arrays where they are."""
    a_end, b_end = channel_pair(SPAWN, capacity_bytes=1 << 14)
    a = a_end.open(0.0, lambda: True)
    b = b_end.open(0.0, lambda: True)
    rng = np.random.default_rng(3)
    layouts: list[list[tuple[int, ...]]] = [[(5, 3), (4,)], [(2,)], [(5, 3), (4,)]]
    layouts += [[(5, 3), (4,)], [(6,)], [(2,)]]
    for t, shapes in enumerate(layouts):
        sent = [rng.random(shape) for shape in shapes]
        message = "m" * (1 + 97 * t)  # pickled parts of other lengths
        a.send(message, sent)
        got_message, got = b.recv_arrays()
        assert got_message == message
        for x, y in zip(sent, got, strict=True):
            np.testing.assert_array_equal(y, x)


def test_a_take_that_is_interrupted_leaves_the_message_unread() -> None:
    a_end, b_end = channel_pair(SPAWN, capacity_bytes=1024)
    a = a_end.open(0.0, lambda: True)
    b = b_end.open(0.0, lambda: True)
    a.send({"n": 1}, [np.arange(3)])
    taken: list[Any] = []

    def interrupted(message: Any) -> Any:
        taken.append(message)
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        b.recv_arrays(interrupted)
    message, arrays = b.recv_arrays(lambda m: ("taken", m))
    assert taken == [{"n": 1}] and message == ("taken", {"n": 1})
    np.testing.assert_array_equal(arrays[0], np.arange(3))
    assert not b.poll(0.0)  # read once
    # the same through the pipe (a message larger than the buffer): its bytes, already
    # taken from the pipe, are kept until the message counts as read
    a.send("large", [np.arange(1000)])
    with pytest.raises(KeyboardInterrupt):
        b.recv_arrays(interrupted)
    done = threading.Event()
    got: list[Any] = []

    def read() -> None:
        got.append(b.recv_arrays())
        done.set()

    reader = threading.Thread(target=read)
    reader.daemon = True
    reader.start()
    assert done.wait(10.0), "the interrupted message was lost from the pipe"
    assert got[0][0] == "large"
    np.testing.assert_array_equal(got[0][1][0], np.arange(1000))


def test_messages_given_again_only_where_both_ends_allow_it() -> None:
    """``reuse``: the sender sends the pickled bytes again for the very object it sent
    last; the receiver gives the very object again for the same bytes only where its
    ``reuse`` accepted the message. Without it (the default) every message is pickled
    and unpickled anew, so a changed object carries its new content."""
    a_end, b_end = channel_pair(SPAWN, capacity_bytes=1 << 12)
    a = a_end.open(0.0, lambda: True)
    b = b_end.open(0.0, lambda: True)
    plain = ("fields", ("x",), 2)
    first: list[Any] = []
    for _ in range(2):
        a.send(plain, [np.arange(3)], reuse=True)
        message, arrays = b.recv_arrays(reuse=lambda m: m[0] == "fields")
        assert message == plain
        np.testing.assert_array_equal(arrays[0], np.arange(3))
        first.append(message)
    assert first[1] is first[0]  # accepted: not unpickled again
    a.send(plain, [np.arange(3)])
    again, _ = b.recv_arrays()  # not asked to: unpickled
    assert again == plain and again is not first[0]
    for _ in range(2):  # not accepted: unpickled every time
        a.send(plain, [np.arange(3)], reuse=True)
        message, _ = b.recv_arrays(reuse=lambda m: False)
        assert message == plain and message is not again
        again = message
    # another layout's arrays over the place of the pickled part, then the first again
    a.send(plain, [np.arange(3)], reuse=True)
    assert b.recv_arrays(reuse=lambda m: True)[0] == plain
    a.send("other", [np.full(200, 7)], reuse=True)
    message, arrays = b.recv_arrays(reuse=lambda m: True)
    assert message == "other" and (arrays[0] == 7).all()
    a.send(plain, [np.arange(3)], reuse=True)
    message, arrays = b.recv_arrays(reuse=lambda m: True)
    assert message == plain
    np.testing.assert_array_equal(arrays[0], np.arange(3))
    # a mutable message changed in place and sent again without reuse: its new content
    box = {"n": 1}
    a.send(box)
    assert b.recv_arrays(reuse=lambda m: True)[0] == {"n": 1}
    box["n"] = 2
    a.send(box)
    assert b.recv_arrays(reuse=lambda m: True)[0] == {"n": 2}


def test_a_send_interrupted_over_the_last_pickled_part_leaves_it_rewritten() -> None:
    """A send interrupted (a Ctrl-C) after its arrays were written over the place where the
    buffer held the last message's pickled part: a later message with those same bytes
    is written again, not read as the arrays' bytes."""
    a_end, b_end = channel_pair(SPAWN, capacity_bytes=1 << 12)
    a = a_end.open(0.0, lambda: True)
    b = b_end.open(0.0, lambda: True)
    plain = ("reset", (None, None))
    actions = np.full((4, 4), 0.5, np.float32)
    a.send(plain)
    assert b.recv() == plain
    a.send(("step", None), [actions])
    assert b.recv() == ("step", None)
    a.send(plain)  # its pickled part where the arrays go
    assert b.recv() == plain
    key = next(key for key in a._send_plans if key)
    plan, views = a._send_plans[key]

    class Interrupted:
        """The view of the array: written, then a Ctrl-C."""

        def __setitem__(self, index: Any, value: Any) -> None:
            views[0][index] = value
            raise KeyboardInterrupt

    a._send_plans[key] = (plan, [Interrupted()])  # type: ignore[list-item]
    with pytest.raises(KeyboardInterrupt):
        a.send(("step", None), [actions])
    a._send_plans[key] = (plan, views)
    a.send(plain)
    assert b.recv() == plain
