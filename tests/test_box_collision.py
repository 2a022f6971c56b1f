"""The exact box test agrees with shapely's polygon geometry on random boxes."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from shapely.geometry import Polygon

from planners.box_collision import BoxCollisionTest, convex_hull
from planners.geometry import Box, Mesh, boxes_placed


def _overlap_by_shapely(
    robot: list[Box], pose: Sequence[float], obstacle: Box, grow_m: float
) -> bool:
    for b in boxes_placed(robot, pose):
        grown = Box(
            b.center_m, (b.size_m[0] + 2 * grow_m, b.size_m[1] + 2 * grow_m, b.size_m[2]), b.yaw_rad
        )
        if min(b.z_max_m, obstacle.z_max_m) - max(b.z_min_m, obstacle.z_min_m) <= 1e-9:
            continue
        if Polygon(grown.footprint()).intersection(Polygon(obstacle.footprint())).area > 1e-12:
            return True
    return False


def test_agrees_with_shapely_on_random_boxes() -> None:
    rng = np.random.default_rng(3)
    robot = [
        Box((0.0, 0.0, 0.5), (2.0, 1.0, 1.0)),
        Box((1.5, 0.3, 0.05), (1.0, 0.1, 0.04)),  # a thin low fork
    ]
    obstacles = [
        Box(
            (rng.uniform(-3, 3), rng.uniform(-3, 3), h / 2),
            (rng.uniform(0.1, 1.5), rng.uniform(0.1, 1.5), h),
            rng.uniform(-math.pi, math.pi),
        )
        for h in rng.uniform(0.02, 2.0, 6)
    ]
    poses = np.column_stack(
        [rng.uniform(-3, 3, 400), rng.uniform(-3, 3, 400), rng.uniform(-math.pi, math.pi, 400)]
    )
    test = BoxCollisionTest(robot, obstacles, clearance_m=0.01)
    free = test.are_free(poses)
    expected = np.array(
        [not any(_overlap_by_shapely(robot, q, o, 0.01) for o in obstacles) for q in poses.tolist()]
    )
    assert 50 < free.sum() < 350  # both outcomes occur
    np.testing.assert_array_equal(free, expected)


def test_floor_bounds_and_height_intervals() -> None:
    robot = [Box((0.0, 0.0, 0.05), (1.0, 0.2, 0.1))]
    above = [Box((0.0, 0.0, 0.5), (2.0, 2.0, 0.2))]  # a shelf over the robot's height
    test = BoxCollisionTest(robot, above, bounds=(-5.0, -5.0, 5.0, 5.0))
    assert test.are_free(np.array([[0.0, 0.0, 0.3]])).tolist() == [True]
    assert test.are_free(np.array([[4.6, 0.0, 0.0], [4.4, 0.0, 0.0]])).tolist() == [False, True]


def test_mesh_obstacles_are_their_convex_footprint() -> None:
    square = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0.5, 0.5, 1.0]], dtype=float)
    faces = np.array([[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4], [0, 2, 1], [0, 3, 2]])
    test = BoxCollisionTest([Box((0.0, 0.0, 0.5), (0.2, 0.2, 1.0))], [Mesh(square, faces)])
    assert test.are_free(np.array([[0.5, 0.5, 0.0], [1.5, 0.5, 0.0]])).tolist() == [False, True]
    hull = convex_hull(np.array([[0, 0], [2, 0], [1, 1], [1, 0.2], [0, 2], [2, 2]], dtype=float))
    assert len(hull) == 4


def test_footprint_is_computed_once_and_handed_out_as_a_copy() -> None:
    import pickle

    box = Box((1.5, -0.25, 0.4), (1.2, 0.8, 0.8), 0.7, "deck")
    c, s = math.cos(0.7), math.sin(0.7)
    local = np.array([[-0.6, -0.4], [0.6, -0.4], [0.6, 0.4], [-0.6, 0.4]])
    want = local @ np.array([[c, s], [-s, c]]) + np.array([1.5, -0.25])
    first = box.footprint()
    np.testing.assert_array_equal(first, want)
    first[:] = 0.0  # the caller's array: the box keeps its corners
    np.testing.assert_array_equal(box.footprint(), want)
    twin = Box((1.5, -0.25, 0.4), (1.2, 0.8, 0.8), 0.7, "deck")
    assert box == twin and hash(box) == hash(twin)  # the kept corners are not a field
    again = pickle.loads(pickle.dumps(box))
    assert again == box
    np.testing.assert_array_equal(again.footprint(), want)


def test_box_hash_is_that_of_its_fields_and_is_not_pickled() -> None:
    import os
    import pickle
    import subprocess
    import sys

    box = Box((1.5, -0.25, 0.4), (1.2, 0.8, 0.8), 0.7, "deck", ("+x",), 2.0)
    fields = (box.center_m, box.size_m, box.yaw_rad, box.name, box.grasp_faces, box.grasp_weight)
    assert hash(box) == hash(fields) and hash(box) == hash(fields)  # computed, then kept
    assert "_hash" not in pickle.loads(pickle.dumps(box)).__dict__
    # a box pickled here keys a dictionary in a process with other string hashes
    script = (
        "import pickle, sys; from planners.geometry import Box; "
        "b = pickle.loads(sys.stdin.buffer.read()); "
        "print({Box(b.center_m, b.size_m, b.yaw_rad, b.name, b.grasp_faces, b.grasp_weight): 1}"
        ".get(b, 0))"
    )
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    out = subprocess.run(
        [sys.executable, "-c", script], input=pickle.dumps(box), capture_output=True, env=env
    )
    assert out.stdout.decode().strip() == "1", out.stderr.decode()
