"""The numpy exact box test (``BoxCollisionTest.are_free_numpy``: broad phases, then every
axis of every close (pose, solid, box) triple at once) gives, pose by pose, the answer of a
plain loop over every robot box and every solid: the separating-axis test in Python floats,
with no broad phase at all. Touching boxes (dyadic sizes and poses: exact contacts) are
free, overlaps of any depth are not."""

from __future__ import annotations

import math

import numpy as np
import pytest

from forklift_env import load_scene
from forklift_env.scene_planning import SceneSpaces, carried_parts
from planners.box_collision import BoxCollisionTest
from planners.geometry import Box, FloatArray, Mesh

_Z_EPS = 1e-9


def _free_by_loops(test: BoxCollisionTest, poses: FloatArray) -> list[bool]:
    """The answer of ``test`` for each pose (k, 3), by loops over the robot boxes (grown
    footprints ``test._local``) and the solids (footprints ``test._shapes``): on the floor
    (every ungrown corner within ``bounds``) and no shared height interval with a footprint
    overlap on every axis (box edges 0-1 and 0-3, the polygon's nonzero edge normals;
    projections ``x * ax + y * ay``, touching separated)."""
    cos, sin = np.cos(poses[:, 2]), np.sin(poses[:, 2])  # the test's own cos and sin
    out = []
    for (x, y, _), c, s in zip(poses.tolist(), cos.tolist(), sin.tolist(), strict=True):
        out.append(_pose_free(test, x, y, c, s))
    return out


def _pose_free(test: BoxCollisionTest, x: float, y: float, c: float, s: float) -> bool:
    if test._bounds is not None:
        xmin, ymin, xmax, ymax = test._bounds
        for px, py in test._corners.tolist():
            wx, wy = c * px - s * py + x, s * px + c * py + y
            if wx < xmin or wx > xmax or wy < ymin or wy > ymax:
                return False
    for (z0, z1), local in zip(test._rz.tolist(), test._local.tolist(), strict=True):
        rect = [(c * px - s * py + x, s * px + c * py + y) for px, py in local]
        for poly, s0, s1, _centre, _radius in test._shapes:
            if z0 < s1 - _Z_EPS and z1 > s0 + _Z_EPS and _overlap(rect, poly.tolist()):
                return False
    return True


def _overlap(rect: list[tuple[float, float]], poly: list[list[float]]) -> bool:
    axes = [
        (rect[1][0] - rect[0][0], rect[1][1] - rect[0][1]),
        (rect[3][0] - rect[0][0], rect[3][1] - rect[0][1]),
    ]
    for e, (vx, vy) in enumerate(poly):
        wx, wy = poly[(e + 1) % len(poly)]
        normal = (-(wy - vy), wx - vx)
        if normal != (0.0, 0.0):
            axes.append(normal)
    for ax, ay in axes:
        pr = [px * ax + py * ay for px, py in rect]
        pp = [px * ax + py * ay for px, py in poly]
        if max(pr) <= min(pp) or max(pp) <= min(pr):
            return False
    return True


def _dyadic_scene() -> tuple[list[Box], list[Box | Mesh]]:
    """A robot of axis-aligned boxes and solids with sizes and centres of few binary digits
    (exact sums and products: contacts are exact), some turned, one a mesh."""
    robot = [
        Box((0.0, 0.0, 0.5), (1.0, 0.5, 1.0)),
        Box((0.75, 0.125, 0.125), (0.5, 0.125, 0.25)),
        Box((0.75, -0.125, 0.125), (0.5, 0.125, 0.25)),
        Box((-0.25, 0.0, 1.75), (0.25, 0.25, 1.5)),
    ]
    solids: list[Box | Mesh] = [
        Box((2.0, 0.0, 0.5), (1.0, 1.0, 1.0)),
        Box((0.0, 2.0, 0.0625), (2.0, 0.5, 0.125)),  # low: under the forks' heights
        Box((-2.0, -1.0, 1.5), (0.5, 0.5, 1.0), yaw_rad=0.25 * math.pi),
        Box((1.0, -2.0, 2.25), (1.5, 0.25, 0.5)),  # high: only the mast reaches it
        Box((3.0, 2.0, 0.5), (0.25, 3.0, 1.0), yaw_rad=0.5 * math.pi),
        Mesh(
            np.array([[-3.0, 2.0, 0.0], [-2.0, 2.0, 0.0], [-2.5, 3.0, 0.0], [-2.5, 2.5, 1.0]]),
            np.array([[0, 1, 2], [0, 1, 3], [1, 2, 3], [0, 2, 3]]),
        ),
    ]
    return robot, solids


def _dyadic_poses(rng: np.random.Generator, n: int) -> FloatArray:
    """Poses on a grid of 1/16 m with quarter-turn yaws (many exact contacts), every fourth
    with a random yaw."""
    x = rng.integers(-72, 72, n) / 16.0
    y = rng.integers(-72, 72, n) / 16.0
    yaw = rng.integers(-2, 2, n) * (0.5 * math.pi)
    turned = rng.random(n) < 0.25
    yaw[turned] = rng.uniform(-math.pi, math.pi, int(turned.sum()))
    return np.column_stack([x, y, yaw])


@pytest.mark.parametrize("clearance_m", [0.0, 0.0625, 0.002])
def test_numpy_triples_equal_plain_loops_with_exact_contacts(clearance_m: float) -> None:
    robot, solids = _dyadic_scene()
    test = BoxCollisionTest(robot, solids, clearance_m, bounds=(-4.0, -4.0, 4.5, 4.0))
    poses = _dyadic_poses(np.random.default_rng(3), 3000)
    want = _free_by_loops(test, poses)
    got = np.concatenate([test.are_free_numpy(poses[k : k + 37]) for k in range(0, 3000, 37)])
    np.testing.assert_array_equal(got, want)
    assert 0.2 < got.mean() < 0.9
    if clearance_m == 0.0:
        # the forks' tips (x = 1.0 in the robot frame) touching solid 0's face (x = 1.5),
        # the body's side (y = 0.25) touching solid 1's (y = 1.75): free; 1/16 m closer not
        touching = np.array([[0.5, 0.0, 0.0], [0.0, 1.5, 0.0]])
        np.testing.assert_array_equal(test.are_free_numpy(touching), [True, True])
        closer = touching + [[0.0625, 0.0, 0.0], [0.0, 0.0625, 0.0]]
        np.testing.assert_array_equal(test.are_free_numpy(closer), [False, False])
        np.testing.assert_array_equal(_free_by_loops(test, touching), [True, True])


def test_numpy_triples_equal_plain_loops_in_the_thesis_scene() -> None:
    scene = load_scene("thesis")
    spaces = SceneSpaces(scene)
    truck = spaces.truck
    robots = [
        truck.parts(truck.insert_lift_m, 0.4),
        carried_parts(truck, spaces.pallet, (1.2, 0.0, 0.0), truck.spread_min_m),
    ]
    rng = np.random.default_rng(8)
    x0, y0, x1, y1 = scene.bounds
    grasp = scene.task_pallet.pose
    for robot in robots:
        test = BoxCollisionTest(robot, spaces.others + spaces.pallet_boxes, bounds=scene.bounds)
        far = np.column_stack(
            [rng.uniform(x0, x1, 300), rng.uniform(y0, y1, 300), rng.uniform(-4, 4, 300)]
        )
        close = np.column_stack(  # round the task pallet, where the forks meet its blocks
            [
                grasp[0] + rng.normal(0.0, 1.5, 300),
                grasp[1] + rng.normal(0.0, 1.5, 300),
                rng.uniform(-4, 4, 300),
            ]
        )
        poses = np.vstack([far, close])
        got = np.concatenate([test.are_free_numpy(poses[k : k + 50]) for k in range(0, 600, 50)])
        np.testing.assert_array_equal(got, _free_by_loops(test, poses))
        assert 0.05 < got.mean() < 0.95


def test_corners_meeting_on_the_line_of_centres_pass_the_squared_distances() -> None:
    # square box and square solid, corners pointing at each other along the diagonal: their
    # circles meet where the corners do, so the broad phases may drop no triple whose circles
    # overlap at all, however shallow
    robot, solid = Box((0.0, 0.0, 0.5), (1.0, 1.0, 1.0)), Box((2.0, 2.0, 0.5), (2.0, 2.0, 1.0))
    test = BoxCollisionTest([robot], [solid], clearance_m=0.0)
    depth = np.array([1e-2, 1e-3, 1e-5, 1e-7, 0.0, -1e-7, -1e-5, -1e-3])
    shift = 0.5 + depth / math.sqrt(2.0)
    poses = np.column_stack([shift, shift, np.zeros(depth.size)])
    free = test.are_free_numpy(poses)
    np.testing.assert_array_equal(free, _free_by_loops(test, poses))
    np.testing.assert_array_equal(free[depth > 0], False)
    np.testing.assert_array_equal(free[depth < 0], True)
