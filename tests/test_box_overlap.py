"""The compiled exact box test and the numpy triples give the numpy reference's answer on
every pose."""

from __future__ import annotations

import numpy as np
import pytest

from forklift_env import load_scene
from forklift_env.scene_planning import SceneSpaces, carried_parts
from planners.box_collision import BoxCollisionTest
from planners.geometry import Box, Mesh


@pytest.mark.parametrize("name", ["thesis", "aisles", "random:5"])
def test_compiled_equals_reference(name: str) -> None:
    scene = load_scene(name)
    spaces = SceneSpaces(scene)
    robot = carried_parts(spaces.truck, spaces.pallet, (1.2, 0.0, 0.0), spaces.truck.spread_min_m)
    test = BoxCollisionTest(robot, spaces.others + spaces.pallet_boxes, bounds=scene.bounds)
    rng = np.random.default_rng(1)
    x0, y0, x1, y1 = scene.bounds
    poses = np.column_stack(
        [rng.uniform(x0, x1, 4000), rng.uniform(y0, y1, 4000), rng.uniform(-np.pi, np.pi, 4000)]
    )
    free = test.are_free_compiled(poses)
    np.testing.assert_array_equal(free, test.are_free_reference(poses))
    np.testing.assert_array_equal(free, test.are_free(poses))
    triples = [test.are_free_numpy(poses[k : k + 100]) for k in range(0, poses.shape[0], 100)]
    np.testing.assert_array_equal(free, np.concatenate(triples))
    assert 0.05 < free.mean() < 0.95
    assert test.are_free_compiled(poses[:0]).shape == (0,)
    assert test.are_free_reference(poses[:0]).shape == (0,)


def test_touching_faces_are_free_and_meshes_use_their_hull() -> None:
    robot = [Box((0.0, 0.0, 0.5), (1.0, 1.0, 1.0))]
    wall = Box((1.0 + 0.002, 0.0, 0.5), (1.0, 4.0, 1.0))  # touches the grown robot's face
    tetra = Mesh(
        np.array([[3.0, -0.5, 0.0], [4.0, -0.5, 0.0], [3.5, 0.5, 0.0], [3.5, 0.0, 1.0]]),
        np.array([[0, 1, 2], [0, 1, 3], [1, 2, 3], [0, 2, 3]]),
    )
    test = BoxCollisionTest(robot, [wall, tetra])
    poses = np.array([[0.0, 0.0, 0.0], [1e-6, 0.0, 0.0], [2.5, 0.0, 0.0], [3.5, 1.2, 0.0]])
    np.testing.assert_array_equal(test.are_free_compiled(poses), test.are_free_reference(poses))
    np.testing.assert_array_equal(test.are_free_numpy(poses), test.are_free_reference(poses))
    np.testing.assert_array_equal(test.are_free(poses), [True, False, False, True])


def test_corner_to_corner_contacts_pass_the_bounding_circles() -> None:
    # corners pointing at each other along the diagonal: the bounding circles are tight, so
    # the broad phase must keep every pair whose circles overlap at all
    robot = [Box((0.0, 0.0, 0.5), (1.0, 1.0, 1.0))]  # grown by 2 mm: corner at (0.502, 0.502)
    test = BoxCollisionTest(robot, [Box((1.0, 1.0, 0.5), (1.0, 1.0, 1.0))])
    d = np.array([1e-3, 1e-5, 1e-7, -1e-7, -1e-5, -1e-3])
    poses = np.column_stack([-0.002 + d, -0.002 + d, np.zeros(d.size)])
    want = d > 0  # the corners overlap
    np.testing.assert_array_equal(test.are_free_numpy(poses), ~want)
    np.testing.assert_array_equal(test.are_free_reference(poses), ~want)


def test_kept_tests_remember_their_answers() -> None:
    from planners.box_collision import kept_box_test

    scene = load_scene("thesis")
    spaces = SceneSpaces(scene)
    robot = spaces.truck.parts(spaces.truck.insert_lift_m, spaces.truck.spread_min_m)
    solids = spaces.others + spaces.pallet_boxes
    test = kept_box_test(robot, solids, bounds=scene.bounds)
    again = kept_box_test(list(robot), list(solids), bounds=scene.bounds)
    assert again is test
    assert kept_box_test(robot, solids[1:], bounds=scene.bounds) is not test
    rng = np.random.default_rng(3)
    x0, y0, x1, y1 = scene.bounds
    poses = np.column_stack(
        [rng.uniform(x0, x1, 300), rng.uniform(y0, y1, 300), rng.uniform(-np.pi, np.pi, 300)]
    )
    first = test.are_free(poses[:200])
    both = test.are_free(poses)  # 200 remembered, 100 new
    np.testing.assert_array_equal(both, test.are_free_reference(poses))
    np.testing.assert_array_equal(first, both[:200])


def test_poses_near_the_floor_edge_check_their_corners() -> None:
    # the numpy triples place the corners only of poses whose corners' circle reaches the
    # floor's edge: poses just inside and just outside that circle, corners on the edge
    robot = [Box((0.3, 0.1, 0.5), (1.0, 0.6, 1.0))]
    test = BoxCollisionTest(robot, [], bounds=(0.0, 0.0, 10.0, 10.0))
    radius = float(np.hypot(*robot[0].footprint().T).max())
    d = np.array([-1e-6, -1e-12, 0.0, 1e-12, 1e-6, 0.05])
    rng = np.random.default_rng(4)
    poses = []
    for theta in rng.uniform(-np.pi, np.pi, 40):
        poses += [(radius + v, 5.0, theta) for v in d] + [
            (5.0, 10.0 - radius - v, theta) for v in d
        ]
        c, s = np.cos(theta), np.sin(theta)
        corner = robot[0].footprint() @ np.array([[c, s], [-s, c]])  # rotated by theta
        poses += [(-corner[:, 0].min() + v, 5.0, theta) for v in d]  # a corner on x = 0
    q = np.array(poses)
    want = test.are_free_reference(q)
    np.testing.assert_array_equal(test.are_free_numpy(q), want)
    assert 0.1 < want.mean() < 0.95


def test_kept_tests_are_keyed_by_the_solids_values() -> None:
    from planners.box_collision import kept_box_test

    scene = load_scene("thesis")
    spaces = SceneSpaces(scene)
    truck = spaces.truck
    solids = spaces.others + spaces.pallet_boxes
    test = kept_box_test(truck.parts(truck.insert_lift_m, 0.4), solids, bounds=scene.bounds)
    anew = truck.parts(truck.insert_lift_m, 0.4)  # equal boxes, other objects
    assert kept_box_test(anew, list(solids), bounds=scene.bounds) is test
    assert kept_box_test(anew, solids, bounds=scene.bounds, clearance_m=0.003) is not test
    moved = truck.parts(truck.insert_lift_m, 0.41)
    assert kept_box_test(moved, solids, bounds=scene.bounds) is not test
    tetra = Mesh(
        np.array([[3.0, 0, 0], [4, 0, 0], [3.5, 1, 0], [3.5, 0.5, 1]]), np.array([[0, 1, 2]])
    )
    with_mesh = kept_box_test(anew, [*solids, tetra], bounds=scene.bounds)
    assert kept_box_test(anew, [*solids, tetra], bounds=scene.bounds) is with_mesh
    same_mesh = Mesh(tetra.vertices_m.copy(), tetra.faces.copy())  # a mesh: by identity
    assert kept_box_test(anew, [*solids, same_mesh], bounds=scene.bounds) is not with_mesh


def test_tests_sharing_a_robot_and_solids_answer_as_tests_made_alone() -> None:
    # the robot's tables (by its boxes and clearance) and the solids' shapes (boxes by
    # value) are kept across tests: a test made after others answers as one made alone
    from planners import box_collision as bc

    scene = load_scene("thesis")
    spaces = SceneSpaces(scene)
    truck = spaces.truck
    robot = truck.parts(truck.insert_lift_m, 0.4)
    rng = np.random.default_rng(6)
    x0, y0, x1, y1 = scene.bounds
    poses = np.column_stack(
        [rng.uniform(x0, x1, 500), rng.uniform(y0, y1, 500), rng.uniform(-np.pi, np.pi, 500)]
    )
    kinds = [
        (robot, spaces.others + spaces.pallet_boxes, 0.002),
        (robot, spaces.others, 0.002),
        (robot, spaces.others, 0.01),
        (carried_parts(truck, spaces.pallet, (1.2, 0.0, 0.0), 0.4), spaces.others, 0.002),
    ]
    shared = [BoxCollisionTest(r, s, c, scene.bounds).are_free_numpy(poses) for r, s, c in kinds]
    assert len(bc._robots) >= 3
    for (r, s, c), got in zip(kinds, shared, strict=True):
        bc._robots.clear()
        bc._SHAPES.clear()
        bc._tables.clear()
        test = BoxCollisionTest(r, s, c, scene.bounds)
        np.testing.assert_array_equal(got, test.are_free_numpy(poses))
        np.testing.assert_array_equal(got, test.are_free_reference(poses))
    assert shared[0].mean() < shared[1].mean() < 1.0  # the pallet is in the way
