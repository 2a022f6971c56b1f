"""The cells a sampled motion passes through between its samples (planners.swept)."""

from __future__ import annotations

import math

import numpy as np
from test_search import TRUCK_RECT, rect, rectangle_collision_fn

from planners.search import SearchConfig, hybrid_astar
from planners.swept import CellLattice, crossing_poses, free_along

LATTICE = CellLattice((-1.0, -2.0), 0.1, 256)


def cells_of(poses: np.ndarray, lat: CellLattice) -> set[tuple[int, int, int]]:
    """The (i, j, m) cells of poses (k, 3): floor on positions, nearest orientation."""
    u = np.floor((poses[:, 0] - lat.origin_m[0]) / lat.resolution_m).astype(int)
    v = np.floor((poses[:, 1] - lat.origin_m[1]) / lat.resolution_m).astype(int)
    w = np.mod(np.rint((poses[:, 2] + math.pi) * lat.n_theta / (2 * math.pi)), lat.n_theta)
    return set(zip(u.tolist(), v.tolist(), w.astype(int).tolist(), strict=True))


def visited(a: np.ndarray, b: np.ndarray, lat: CellLattice) -> set[tuple[int, int, int]]:
    """The cells the straight motion a -> b in (x, y, θ) (θ the short way) passes through,
    exactly: the cells whose slabs the motion's parameter interval meets with positive
    length."""
    d = math.atan2(math.sin(b[2] - a[2]), math.cos(b[2] - a[2]))
    per = lat.n_theta / (2 * math.pi)
    ua = np.array(
        [
            (a[0] - lat.origin_m[0]) / lat.resolution_m,
            (a[1] - lat.origin_m[1]) / lat.resolution_m,
            (a[2] + math.pi) * per + 0.5,
        ]
    )
    du = np.array([(b[0] - a[0]) / lat.resolution_m, (b[1] - a[1]) / lat.resolution_m, d * per])
    lo, hi = np.floor(np.minimum(ua, ua + du)), np.floor(np.maximum(ua, ua + du))
    out = set()
    for i in range(int(lo[0]), int(hi[0]) + 1):
        for j in range(int(lo[1]), int(hi[1]) + 1):
            for m in range(int(lo[2]), int(hi[2]) + 1):
                t0, t1 = 0.0, 1.0
                for axis, c in enumerate((i, j, m)):
                    if du[axis] == 0.0:
                        if not c <= ua[axis] < c + 1:
                            t0, t1 = 1.0, 0.0
                        continue
                    ta, tb = (c - ua[axis]) / du[axis], (c + 1 - ua[axis]) / du[axis]
                    t0, t1 = max(t0, min(ta, tb)), min(t1, max(ta, tb))
                if t1 - t0 > 1e-9:
                    out.add((i, j, m % lat.n_theta))
    return out


def test_a_diagonal_step_reports_the_corner_cell_neither_sample_is_in() -> None:
    lat = CellLattice((0.0, 0.0), 0.1, 256)
    path = np.array([[0.08, 0.06, 0.0], [0.13, 0.11, 0.0]])
    extra, arrival = crossing_poses(path, lat)
    # x crosses 0.1 at t = 0.4, y at t = 0.8: the cell between is (1, 0), at t = 0.6
    np.testing.assert_allclose(extra, [[0.11, 0.09, 0.0]])
    assert arrival.tolist() == [1]

    def occupied_corner(q: np.ndarray) -> np.ndarray:
        return ~((q[:, 0] >= 0.1) & (q[:, 0] < 0.2) & (q[:, 1] < 0.1))

    assert occupied_corner(path).all()  # both samples are free ...
    assert free_along(occupied_corner, path[None], lat).tolist() == [[True, False]]
    # ... and without the lattice (an exact test) only the samples are checked
    assert free_along(occupied_corner, path[None], None).all()


def test_samples_and_crossings_cover_exactly_the_cells_a_motion_visits() -> None:
    rng = np.random.default_rng(3)
    for _ in range(300):
        a = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-math.pi, math.pi)])
        step = rng.uniform(0.0, 0.09)
        heading = rng.uniform(-math.pi, math.pi)
        b = a + [step * math.cos(heading), step * math.sin(heading), rng.uniform(-0.03, 0.03)]
        b[2] = math.atan2(math.sin(b[2]), math.cos(b[2]))
        extra, arrival = crossing_poses(np.stack([a, b]), LATTICE)
        assert (arrival == 1).all()
        got = cells_of(np.vstack([a, b, extra]), LATTICE)
        assert got == visited(a, b, LATTICE)


def test_long_motions_are_split_and_every_cell_is_still_covered() -> None:
    rng = np.random.default_rng(5)
    for _ in range(100):
        path = np.cumsum(rng.uniform(-0.35, 0.35, size=(6, 3)), axis=0)
        path[:, 2] = np.arctan2(np.sin(path[:, 2]), np.cos(path[:, 2]))
        extra, arrival = crossing_poses(path, LATTICE)
        for j in range(1, path.shape[0]):
            mine = extra[arrival == j]
            got = cells_of(np.vstack([path[j - 1], path[j], mine]), LATTICE)
            assert got == visited(path[j - 1], path[j], LATTICE)


def test_motions_across_the_yaw_seam_take_the_short_way() -> None:
    lat = CellLattice((0.0, 0.0), 0.1, 16)  # orientation cells 22.5 degrees wide
    a = np.array([0.05, 0.05, math.pi - 0.05])
    b = np.array([0.05, 0.05, -math.pi + 0.05])
    extra, _ = crossing_poses(np.stack([a, b]), lat)
    # both ends are in the cell of θ = ±π: the short way crosses nothing
    assert extra.shape == (0, 3)
    assert visited(a, b, lat) == cells_of(np.stack([a, b]), lat)


def test_several_paths_keep_their_own_arrival_indices() -> None:
    lat = CellLattice((0.0, 0.0), 0.1, 256)
    one = np.array([[0.08, 0.06, 0.0], [0.13, 0.11, 0.0], [0.14, 0.12, 0.0]])
    paths = np.stack([one + [0.0, 0.005, 0.0], one])
    extra, arrival = crossing_poses(paths, lat)
    assert sorted(arrival.tolist()) == [1, 4]  # path 0 sample 1, path 1 sample 1 (3 + 1)
    assert extra.shape == (2, 3)


def test_crossings_come_in_path_order() -> None:
    rng = np.random.default_rng(11)
    for spacing in (0.05, 0.3):  # one boundary per axis at most, and motions to split
        path = np.cumsum(rng.uniform(-spacing, spacing, size=(40, 3)), axis=0)
        path[:, 2] = np.arctan2(np.sin(path[:, 2]), np.cos(path[:, 2]))
        extra, arrival = crossing_poses(path, LATTICE)
        assert arrival.size > 0
        assert (np.diff(arrival) >= 0).all()
        # along each motion the poses come in the order the motion passes them
        for j in np.unique(arrival):
            mine = extra[arrival == j]
            dist = np.hypot(*(mine[:, :2] - path[j - 1, :2]).T)
            assert (np.diff(dist) >= -1e-12).all()


class LatticeTest:
    """A C-space-like test on ``cells``: a pose is free when the truck at its cell's centre
    pose clears the obstacles (not sound; what matters here is the per-cell answer)."""

    def __init__(self, cells: CellLattice, free_fn) -> None:
        self.cells = cells
        self.free_fn = free_fn

    def __call__(self, poses: np.ndarray) -> np.ndarray:
        q = np.asarray(poses, dtype=float).reshape(-1, 3)
        res, n_theta = self.cells.resolution_m, self.cells.n_theta
        u = np.floor((q[:, 0] - self.cells.origin_m[0]) / res)
        v = np.floor((q[:, 1] - self.cells.origin_m[1]) / res)
        w = np.mod(np.rint((q[:, 2] + math.pi) * n_theta / (2 * math.pi)), n_theta)
        centres = np.column_stack(
            [
                self.cells.origin_m[0] + (u + 0.5) * res,
                self.cells.origin_m[1] + (v + 0.5) * res,
                -math.pi + w * 2 * math.pi / n_theta,
            ]
        )
        return np.asarray(self.free_fn(centres), dtype=bool)


def densified(poses: np.ndarray, step_m: float = 0.002) -> np.ndarray:
    """The straight motions between consecutive poses (k, 3) at ``step_m`` or finer."""
    out = [poses[:1]]
    for a, b in zip(poses[:-1], poses[1:], strict=True):
        n = max(1, math.ceil(max(math.hypot(*(b[:2] - a[:2])), 0.02 * abs(b[2] - a[2])) / step_m))
        out.append(dense_motion(a, b, n)[1:])
    return np.vstack(out)


def dense_motion(a: np.ndarray, b: np.ndarray, n: int) -> np.ndarray:
    t = np.linspace(0.0, 1.0, n + 1)[:, None]
    d = math.atan2(math.sin(b[2] - a[2]), math.cos(b[2] - a[2]))
    yaw = a[2] + t[:, 0] * d
    return np.column_stack([a[:2] + t * (b[:2] - a[:2]), np.arctan2(np.sin(yaw), np.cos(yaw))])


def test_searched_paths_never_cross_an_occupied_cell_between_samples() -> None:
    # a wall with a gap and three pillars: paths pass close to the corners of occupied
    # cells, where a motion between two free samples can cut through one (found on these
    # queries when only the samples are checked)
    obstacles = [
        rect(-4.9, 0.0, 0.0, 7.0, 0.3),
        rect(4.9, 0.0, 0.0, 7.0, 0.3),
        rect(-2.0, -2.5, 0.7, 0.4, 0.4),
        rect(2.0, 2.5, 0.3, 0.4, 0.4),
        rect(0.0, -3.5, 0.2, 0.4, 0.4),
    ]
    test = LatticeTest(
        CellLattice((-8.0, -5.0), 0.1, 128), rectangle_collision_fn(TRUCK_RECT, obstacles)
    )
    cfg = SearchConfig(refinements=(), max_expansions=4000)
    queries = [
        ((-0.170, -2.221, 2.727), (-1.706, 3.143, -1.119)),
        ((-1.024, -2.531, 1.327), (5.185, 2.230, 1.439)),
        ((5.129, -2.064, -3.049), (4.364, 3.962, 2.873)),
    ]
    for start, goal in queries:
        r = hybrid_astar(start, [goal], 1.71, (-8.0, -5.0, 8.0, 5.0), test, cfg)
        assert r.found, r.reason
        assert test(densified(r.poses)).all()


def test_first_collision_is_the_first_false_flag_of_the_whole_path() -> None:
    # the planner's curve check asks the first samples first: the same index as the flags
    # of the whole path (samples and crossed cells), with the scene's refined C-space
    # tests (exact near the sites) and an exact box test, on curves colliding early, late
    # and not at all
    from forklift_env import load_scene
    from forklift_env.scene_planning import SceneSpaces
    from planners.manipulation import FIRST_SAMPLES, first_collision
    from planners.swept import lattice_of

    scene = load_scene("thesis")
    spaces = SceneSpaces(scene, n_theta=64)
    truck = spaces.truck
    spread = truck.spread_min_m
    pallet = scene.task_pallet.pose
    tests = [
        spaces.transit(spread),
        spaces.transfer((1.6, 0.0, 0.0), spread),
        spaces.insertion(spread),
    ]
    rng = np.random.default_rng(4)
    seen: set[str] = set()
    for trial in range(90):
        fn = tests[trial % 3]
        n = int(rng.choice([1, 2, FIRST_SAMPLES, FIRST_SAMPLES + 1, 150, 400]))
        x0 = np.array(pallet[:2]) + rng.uniform(-6.0, 6.0, 2)
        yaw = rng.uniform(-math.pi, math.pi) + np.cumsum(rng.uniform(-0.02, 0.02, n))
        step = np.column_stack([np.cos(yaw), np.sin(yaw)]) * 0.05
        poses = np.column_stack([x0 + np.cumsum(step, axis=0) - step[0], yaw])
        free = free_along(fn, poses[None], lattice_of(fn))[0]
        want = None if free.all() else int(np.argmin(free))
        assert first_collision(fn, poses) == want
        seen.add("free" if want is None else ("early" if want < FIRST_SAMPLES else "late"))
    assert seen == {"free", "early", "late"}

    # a C-space of scattered occupied cells: diagonal motions often cut an occupied
    # corner before any sample lands in one
    class Cells:
        cells = CellLattice((0.0, 0.0), 0.1, 16)

        def __init__(self, density: float) -> None:
            self.occupied = rng.random((400, 400, 16)) < density

        def __call__(self, q: np.ndarray) -> np.ndarray:
            i = np.floor(q[:, 0] / 0.1).astype(int)
            j = np.floor(q[:, 1] / 0.1).astype(int)
            m = np.mod(np.rint((q[:, 2] + math.pi) * 16 / (2 * math.pi)), 16).astype(int)
            return ~self.occupied[i, j, m]

    grids = [Cells(0.004), Cells(0.03)]
    kinds = set()
    for trial in range(1500):
        grid = grids[trial % 2]
        n = int(rng.choice([2, FIRST_SAMPLES, FIRST_SAMPLES + 1, 120]))
        heading = float(rng.uniform(-math.pi, math.pi))
        step = np.array([math.cos(heading), math.sin(heading)]) * rng.uniform(0.03, 0.15)
        xy = rng.uniform(19.0, 21.0, 2) + np.arange(n)[:, None] * step
        poses = np.column_stack([xy, np.full(n, heading)])
        free = free_along(grid, poses[None], grid.cells)[0]
        want = None if free.all() else int(np.argmin(free))
        assert first_collision(grid, poses) == want
        if want is not None:
            kinds.add("crossing" if grid(poses[want : want + 1])[0] else "sample")
            kinds.add("early" if want < FIRST_SAMPLES else "late")
            kinds.add("last" if want == n - 1 else "inside")
            if not (~free[:want]).any() and (~free[want + 1 :]).sum() > 2:
                kinds.add("more")
    assert kinds == {"crossing", "sample", "early", "late", "last", "inside", "more"}
