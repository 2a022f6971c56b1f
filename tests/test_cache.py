"""Caches keyed by content: keys that change with every input, memory and disk hits, writes
that are atomic under concurrent writers, and a second plan of a scene that reuses them."""

from __future__ import annotations

import functools
import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from forklift_env import load_scene
from forklift_env.scene_planning import plan_scene, plan_to_dict
from planners import cache
from planners.geometry import Box


@pytest.fixture(autouse=True)
def fresh_cache():
    cache.clear_memory()
    cache.set_cache_dir(None)
    yield
    cache.clear_memory()
    cache.set_cache_dir(None)
    cache._disk_from_env = True


def test_keys_change_with_every_input() -> None:
    box = Box((0.0, 0.0, 0.5), (1.0, 2.0, 1.0), 0.1, "a")
    base = cache.content_key(box, [1.0, 2], np.arange(3), {"x": 1})
    assert base == cache.content_key(box, [1.0, 2], np.arange(3), {"x": 1})
    others = [
        cache.content_key(
            Box((0.0, 0.0, 0.5), (1.0, 2.0, 1.0), 0.1 + 1e-15, "a"),
            [1.0, 2],
            np.arange(3),
            {"x": 1},
        ),
        cache.content_key(
            Box((0.0, 0.0, 0.5), (1.0, 2.0, 1.0), 0.1, "b"), [1.0, 2], np.arange(3), {"x": 1}
        ),
        cache.content_key(box, [1.0, 2.0], np.arange(3), {"x": 1}),  # int and float differ
        cache.content_key(box, [1.0, 2], np.arange(3, dtype=np.int32), {"x": 1}),
        cache.content_key(box, [1.0, 2], np.arange(3), {"x": 2}),
        cache.content_key(box, [[1.0], 2], np.arange(3), {"x": 1}),
    ]
    assert len({base, *others}) == 1 + len(others)
    assert cache.content_key(0.0) == cache.content_key(-0.0)
    with pytest.raises(TypeError, match="cannot key"):
        cache.content_key(object())


def test_memory_then_disk_hits(tmp_path: Path) -> None:
    calls: list[int] = []

    def compute() -> np.ndarray:
        calls.append(1)
        return np.arange(5)

    cache.set_cache_dir(tmp_path)
    key = cache.content_key("k")
    a = cache.cached("demo", key, compute)
    b = cache.cached("demo", key, compute)
    assert a is b and len(calls) == 1
    cache.clear_memory()  # a new process: the disk copy is read
    c = cache.cached("demo", key, compute)
    np.testing.assert_array_equal(c, a)
    assert len(calls) == 1 and cache.cache_stats()["demo"]["disk"] == 1
    files = list((tmp_path / "demo").iterdir())
    assert [f.name for f in files] == [f"{key}.pkl"]  # no temporary file left


def test_unreadable_file_is_recomputed(tmp_path: Path) -> None:
    cache.set_cache_dir(tmp_path)
    key = cache.content_key("broken")
    (tmp_path / "demo").mkdir()
    (tmp_path / "demo" / f"{key}.pkl").write_bytes(b"not a pickle")
    assert cache.cached("demo", key, lambda: 41 + 1) == 42
    with open(tmp_path / "demo" / f"{key}.pkl", "rb") as f:
        assert pickle.load(f) == 42


def test_memory_limit_drops_least_recently_used(monkeypatch) -> None:
    monkeypatch.setattr(cache, "MEMORY_LIMIT_BYTES", 2500)
    calls: list[str] = []

    def kilobyte(name: str) -> np.ndarray:
        calls.append(name)
        return np.zeros(1000, dtype=np.uint8)

    for n in "0123":
        cache.cached("big", n, functools.partial(kilobyte, n))
    cache.cached("big", "0", lambda: kilobyte("0 again"))
    cache.cached("big", "3", lambda: kilobyte("3 again"))
    assert calls == ["0", "1", "2", "3", "0 again"]  # the oldest was dropped, the newest kept


WRITER = """
import sys
import numpy as np
from planners import cache
cache.set_cache_dir(sys.argv[1])
value = cache.cached("race", "same", lambda: np.full(2_000_000, 7, dtype=np.int64))
assert int(value.sum()) == 14_000_000
"""


def test_concurrent_writers_leave_one_whole_file(tmp_path: Path) -> None:
    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(root)}
    procs = [
        subprocess.Popen([sys.executable, "-c", WRITER, str(tmp_path)], env=env, cwd=root)
        for _ in range(4)
    ]
    assert [p.wait(timeout=120) for p in procs] == [0, 0, 0, 0]
    assert [f.name for f in (tmp_path / "race").iterdir()] == ["same.pkl"]
    with open(tmp_path / "race" / "same.pkl", "rb") as f:
        assert int(pickle.load(f).sum()) == 14_000_000


def _without_timings(plan_dict: dict) -> str:
    plan_dict = dict(plan_dict)
    plan_dict.pop("timings_s")
    return json.dumps(plan_dict, sort_keys=True)


def test_second_plan_of_a_scene_reuses_spaces_and_grasps(tmp_path: Path) -> None:
    scene = load_scene("thesis")
    first = plan_scene(scene)
    stats = cache.cache_stats()
    assert stats["cspace"]["computed"] >= 2 and stats["grasps"]["computed"] == 1
    second = plan_scene(load_scene("thesis"))
    stats = cache.cache_stats()
    assert stats["grasps"]["memory"] == 1 and stats["cspace"]["memory"] >= 2
    assert stats["cspace"]["computed"] == cache.cache_stats()["cspace"]["computed"]
    assert _without_timings(plan_to_dict(first)) == _without_timings(plan_to_dict(second))
    # on disk: a fresh memory plans the same from the files
    cache.set_cache_dir(tmp_path)
    cache.clear_memory()
    plan_scene(scene)  # computed and written
    cache.clear_memory()
    third = plan_scene(scene)
    assert cache.cache_stats()["grasps"] == {"memory": 0, "disk": 1, "computed": 0}
    assert _without_timings(plan_to_dict(third)) == _without_timings(plan_to_dict(first))


def test_remembered_digests_give_the_same_keys() -> None:
    from planners import cache as c
    from planners.geometry import Box

    boxes = [Box((float(k), 0.0, 0.5), (1.0, 1.0, 1.0), name=f"b{k}") for k in range(12)]
    first = c.content_key("solids", boxes, boxes[0])
    c._digests.clear()
    assert c.content_key("solids", list(boxes), boxes[0]) == first
    assert c.content_key("solids", list(boxes), boxes[0]) == first  # remembered now
    moved = [*boxes[:-1], Box((11.0, 0.0, 0.5), (1.0, 1.0, 2.0), name="b11")]
    assert c.content_key("solids", moved, boxes[0]) != first


def test_digests_remembered_by_identity_are_not_confused() -> None:
    # sequences are remembered by their items' identities (kept alive with them): new
    # boxes at the addresses of dropped ones, or equal boxes made anew, key by value
    from planners import cache as c
    from planners.geometry import Box

    def key(height: float) -> str:
        boxes = [Box((float(k), 0.0, 0.5), (1.0, 1.0, height)) for k in range(10)]
        return c.content_key("solids", boxes)

    c._digests.clear()
    keys = [key(1.0 + 0.5 * (n % 4)) for n in range(40)]
    assert len(set(keys)) == 4
    assert all(keys[n] == keys[n % 4] for n in range(40))
    c._digests.clear()
    assert key(1.0) == keys[0]


def test_sequences_of_floats_key_as_element_by_element() -> None:
    import hashlib

    from planners import cache as c

    def element_wise(values: tuple) -> bytes:
        h = hashlib.sha256()
        h.update(b"(" + str(len(values)).encode() + b":")
        for v in values:
            c._feed(h, v)
        h.update(b")")
        return h.digest()

    def fed(values: tuple | list) -> bytes:
        h = hashlib.sha256()
        c._feed(h, values)
        return h.digest()

    for values in [(1.5, -0.0, 0.0, 1e300), (float("nan"), 2.0), (3.0,), (1.0, 2, 3.0)]:
        assert fed(values) == element_wise(values)
        assert fed(list(values)) == element_wise(values)
    assert fed((0.0, 1.0)) == fed((-0.0, 1.0)) and fed((0.1, 0.2)) != fed((0.2, 0.1))
