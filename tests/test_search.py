"""Hybrid A* fallback search: found paths are free, exact at both ends and drivable; the
failures are the right ones, within the caps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planners import reeds_shepp
from planners.search import (
    REASON_EXHAUSTED,
    REASON_EXPANSIONS,
    REASON_FOUND,
    REASON_GOAL,
    REASON_NODES,
    REASON_START,
    FreeGrid,
    SearchConfig,
    SearchResult,
    holonomic_distance,
    hybrid_astar,
)

RADIUS_M = 1.71
#: Truck footprint in its own frame (x0, x1, y0, y1), m: counterweight to fork tips.
TRUCK_RECT = (-2.0, 1.7, -0.55, 0.55)


def rect(cx: float, cy: float, yaw: float, lx: float, ly: float) -> np.ndarray:
    """(4, 2) corners of a rectangle centred at (cx, cy), m."""
    c, s = math.cos(yaw), math.sin(yaw)
    local = np.array([[-lx, -ly], [lx, -ly], [lx, ly], [-lx, ly]]) * 0.5
    return local @ np.array([[c, -s], [s, c]]).T + np.array([cx, cy])


def rectangle_collision_fn(robot: tuple[float, float, float, float], obstacles: list[np.ndarray]):
    """Exact free test (separating axes) of a rectangular robot against rectangles."""
    x0, x1, y0, y1 = robot
    local = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    obs = np.stack(obstacles)
    e = obs[:, 1] - obs[:, 0]
    f = obs[:, 3] - obs[:, 0]
    obs_axes = np.stack(
        [
            e / np.linalg.norm(e, axis=1, keepdims=True),
            f / np.linalg.norm(f, axis=1, keepdims=True),
        ],
        1,
    )

    def free(poses: np.ndarray) -> np.ndarray:
        poses = np.asarray(poses, dtype=float).reshape(-1, 3)
        c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
        rot = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)
        corners = np.einsum("kij,mj->kmi", rot, local) + poses[:, None, :2]
        robot_axes = np.stack([np.stack([c, s], -1), np.stack([-s, c], -1)], 1)
        separated = np.zeros((poses.shape[0], obs.shape[0]), dtype=bool)
        for a in range(2):
            ax = robot_axes[:, a]
            pr = np.einsum("kmi,ki->km", corners, ax)
            po = np.einsum("nmi,ki->knm", obs, ax)
            separated |= (pr.max(1)[:, None] < po.min(2)) | (po.max(2) < pr.min(1)[:, None])
            bx = obs_axes[:, a]
            pr2 = np.einsum("kmi,ni->knm", corners, bx)
            po2 = np.einsum("nmi,ni->nm", obs, bx)
            separated |= (pr2.max(2) < po2.min(1)[None]) | (po2.max(1)[None] < pr2.min(2))
        return np.asarray(separated.all(axis=1), dtype=bool)

    return free


BOUNDS = (-10.0, -6.0, 10.0, 6.0)
#: A long wall across the floor with an opening at its right end only.
WALL = [rect(-3.0, 0.0, 0.0, 14.0, 0.3)]
START = (-6.0, -3.0, 0.0)
GOAL = (-6.0, 3.0, math.pi)


def check_drivable(poses: np.ndarray, directions: np.ndarray, step: float) -> None:
    """Consecutive samples at most ``step`` apart and curvature at most 1 / RADIUS_M."""
    d = np.hypot(*np.diff(poses[:, :2], axis=0).T)
    assert d.max() <= step + 1e-9
    dyaw = np.abs(np.angle(np.exp(1j * np.diff(poses[:, 2]))))
    moving = d > 1e-9
    # a chord d of a circle of radius r turns the heading by 2 asin(d / 2r)
    max_turn = 2.0 * np.arcsin(np.minimum(1.0, d[moving] / (2.0 * RADIUS_M)))
    assert np.all(dyaw[moving] <= max_turn * (1 + 1e-6) + 1e-9)
    assert set(np.unique(directions)) <= {-1, 1}
    # motion agrees with the stated direction: displacement along the heading has its sign
    heading = np.stack([np.cos(poses[:-1, 2]), np.sin(poses[:-1, 2])], 1)
    along = np.einsum("ki,ki->k", np.diff(poses[:, :2], axis=0), heading)
    assert np.all(along[moving] * directions[:-1][moving] > 0)


def test_no_single_curve_is_free_but_the_search_finds_a_path() -> None:
    fn = rectangle_collision_fn(TRUCK_RECT, WALL)
    curves = reeds_shepp.candidates(START, GOAL, RADIUS_M)
    assert curves and not any(fn(p.sample(0.05)).all() for p in curves)
    result = hybrid_astar(START, [GOAL], RADIUS_M, BOUNDS, fn)
    assert result.found and result.reason == REASON_FOUND
    assert np.allclose(result.poses[0], START) and np.allclose(result.poses[-1], GOAL)
    assert fn(result.poses).all()
    check_drivable(result.poses, result.directions, SearchConfig().sample_step_m)
    # it has to drive round the wall's right end (x > 4)
    assert result.poses[:, 0].max() > 4.0
    arc = np.hypot(*np.diff(result.poses[:, :2], axis=0).T).sum()
    assert arc <= result.length_m + 1e-6 and arc > 0.95 * result.length_m


def test_forward_only_search_never_reverses() -> None:
    fn = rectangle_collision_fn(TRUCK_RECT, WALL)
    result = hybrid_astar(START, [GOAL], RADIUS_M, BOUNDS, fn, SearchConfig(reverse=False))
    assert result.found
    assert np.all(result.directions == 1)
    assert fn(result.poses).all()
    assert result.analytic_word is not None and "+" not in result.analytic_word


def test_search_is_deterministic() -> None:
    fn = rectangle_collision_fn(TRUCK_RECT, WALL)
    a = hybrid_astar(START, [GOAL], RADIUS_M, BOUNDS, fn)
    b = hybrid_astar(START, [GOAL], RADIUS_M, BOUNDS, fn)
    assert np.array_equal(a.poses, b.poses) and np.array_equal(a.directions, b.directions)
    assert a.nodes_expanded == b.nodes_expanded


def test_free_floor_is_solved_by_the_first_analytic_expansion() -> None:
    fn = rectangle_collision_fn(TRUCK_RECT, [rect(9.5, 5.5, 0.0, 0.2, 0.2)])
    goal = (4.0, 2.0, 0.5)
    result = hybrid_astar((-4.0, -2.0, 0.0), [goal], RADIUS_M, BOUNDS, fn)
    assert result.found and result.nodes_expanded == 1
    assert math.isclose(
        result.length_m, reeds_shepp.shortest_length((-4.0, -2.0, 0.0), goal, RADIUS_M)
    )


def test_reaches_the_cheaper_of_several_goals() -> None:
    fn = rectangle_collision_fn(TRUCK_RECT, WALL)
    far = (-6.0, 3.0, math.pi)
    near = (-6.0, -3.0 + 0.0, math.pi)  # same side of the wall, turned round
    result = hybrid_astar(START, [far, near], RADIUS_M, BOUNDS, fn)
    assert result.found and result.goal_index == 1
    assert np.allclose(result.poses[-1], near)


def test_start_and_goal_in_collision_are_reported() -> None:
    fn = rectangle_collision_fn(TRUCK_RECT, WALL)
    on_wall = (-3.0, 0.0, 0.0)
    assert hybrid_astar(on_wall, [GOAL], RADIUS_M, BOUNDS, fn).reason == REASON_START
    r = hybrid_astar(START, [on_wall], RADIUS_M, BOUNDS, fn)
    assert r.reason == REASON_GOAL and not r.found and r.poses.shape == (0, 3)
    outside = (12.0, 0.0, 0.0)
    assert hybrid_astar(outside, [GOAL], RADIUS_M, BOUNDS, fn).reason == REASON_START


def test_a_goal_nobody_can_reach_fails_cleanly() -> None:
    # the goal is boxed in by four walls: its pose is free, but no path leads there
    box = [
        rect(5.0, 3.5, 0.0, 6.0, 0.2),
        rect(5.0, -1.0, 0.0, 6.0, 0.2),
        rect(2.0, 1.25, 0.0, 0.2, 4.7),
        rect(8.0, 1.25, 0.0, 0.2, 4.7),
    ]
    fn = rectangle_collision_fn(TRUCK_RECT, box)
    goal = (5.0, 1.25, 0.0)
    assert fn(np.array([goal]))[0]
    result = hybrid_astar((-6.0, 0.0, 0.0), [goal], RADIUS_M, BOUNDS, fn)
    assert not result.found
    assert result.reason == REASON_EXHAUSTED
    assert result.poses.shape == (0, 3) and math.isinf(result.length_m)


def test_work_budgets_decide_where_a_search_stops() -> None:
    fn = rectangle_collision_fn(TRUCK_RECT, WALL)
    grid = FreeGrid.from_collision_fn(fn, BOUNDS, 0.2, 16)

    def search(**limits: float) -> SearchResult:
        cfg = SearchConfig(analytic_every=1000, **limits)  # type: ignore[arg-type]
        return hybrid_astar(START, [GOAL], RADIUS_M, BOUNDS, fn, cfg, free_grid=grid)

    runs = [search(max_expansions=7) for _ in range(2)]
    # a work budget: exactly that many expansions, the same nodes every time
    assert all(r.reason == REASON_EXPANSIONS and r.nodes_expanded == 7 for r in runs)
    assert runs[0].nodes_stored == runs[1].nodes_stored
    r = search(max_nodes=50)
    # one batch of expansions past the cap at most (six primitives each)
    assert r.reason == REASON_NODES and r.nodes_stored <= 50 + 6 * SearchConfig().expand_batch


def test_no_clock_decides_a_search(monkeypatch: pytest.MonkeyPatch) -> None:
    # a machine so slow that every clock read is an hour later: the same search, the same
    # nodes, the same path (only the reported time differs)
    import planners.search as search_module

    fn = rectangle_collision_fn(TRUCK_RECT, WALL)
    grid = FreeGrid.from_collision_fn(fn, BOUNDS, 0.2, 16)
    cfg = SearchConfig(analytic_every=1000)
    quick = hybrid_astar(START, [GOAL], RADIUS_M, BOUNDS, fn, cfg, free_grid=grid)
    hours = iter(range(0, 10**9, 3600))
    monkeypatch.setattr(search_module.time, "perf_counter", lambda: float(next(hours)))
    slow = hybrid_astar(START, [GOAL], RADIUS_M, BOUNDS, fn, cfg, free_grid=grid)
    assert quick.found and slow.found and slow.reason == quick.reason
    assert (slow.nodes_expanded, slow.nodes_stored) == (quick.nodes_expanded, quick.nodes_stored)
    assert np.array_equal(slow.poses, quick.poses) and slow.length_m == quick.length_m


def test_holonomic_distance_goes_round_obstacles() -> None:
    free = np.ones((5, 7), dtype=bool)
    free[0:4, 3] = False  # a wall in column 3 open only at the top row (i = 4)
    grid = FreeGrid(free, (0.0, 0.0), 1.0)
    dist = holonomic_distance(FreeGrid(free, (0.0, 0.0), 1.0), np.array([[0.5, 0.5]]))
    assert dist[0, 0] == 0.0
    assert math.isclose(dist[0, 1], 1.0) and math.isclose(dist[1, 1], math.sqrt(2.0))
    # the one-cell dilation opens the wall (it is one cell thick), so distances are Euclidean-like
    assert math.isfinite(dist[0, 6])
    thick = np.ones((5, 9), dtype=bool)
    thick[:, 3:6] = False  # a three-cell wall across the whole grid
    cut = holonomic_distance(FreeGrid(thick, (0.0, 0.0), 1.0), np.array([[0.5, 0.5]]))
    assert math.isinf(cut[0, 8]) and math.isfinite(cut[0, 2])
    assert grid.cell_of(np.array([[6.5, 4.5]]))[2].all()


def test_config_is_validated() -> None:
    with pytest.raises(ValueError, match="step_m"):
        SearchConfig(cell_m=1.0, step_m=1.0)
    with pytest.raises(ValueError, match="heading_bins"):
        SearchConfig(heading_bins=0)
    with pytest.raises(ValueError, match="max_expansions"):
        SearchConfig(max_expansions=0)
