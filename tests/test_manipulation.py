"""The manipulation planner (algorithm 5.2 for a forklift) on an exact 2-D model.

The collision tests here are exact rectangle tests in two height bands (the truck body
against every footprint; the fork blades, at insertion lift, against the pallet blocks
only, as they pass under the deck), so the planner is checked independently of the FFT
C-space: every sample it returns must be free in the test it was checked with.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pytest
from shapely.geometry import Point, Polygon

from forklift_env.models import EPAL, FORKLIFT
from planners.geometry import compose, relative, wrap_angle
from planners.manipulation import (
    ManipulationTask,
    PlannerConfig,
    curve_candidates,
    placement_offsets,
    placement_poses,
    plan_manipulation,
    standoff_m,
    straight_poses,
)
from planners.plan_records import SEGMENT_KINDS, Plan
from planners.search import SearchConfig

#: The exact rectangle tests are slow on a whole floor; a coarse heuristic grid keeps the
#: searches in these tests quick (the C-space gives a fine one cheaply).
FAST_SEARCH = SearchConfig(heuristic_cell_m=0.4, heuristic_headings=8)

RADIUS_M = FORKLIFT.min_turn_radius_m
HEEL_X = FORKLIFT.heel_x_m
TIP_X = FORKLIFT.fork_tip_x_m
GAP_M = 0.01  # heel to pallet face at a grasp
BODY = (-1.98, HEEL_X, -0.55, 0.55)


def rect_local(x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)


def placed(local: np.ndarray, pose) -> np.ndarray:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return local @ np.array([[c, -s], [s, c]]).T + np.asarray(pose[:2])


def box(cx: float, cy: float, lx: float, ly: float) -> np.ndarray:
    return rect_local(cx - lx / 2, cx + lx / 2, cy - ly / 2, cy + ly / 2)


def pallet_footprint(pose) -> np.ndarray:
    return placed(box(0, 0, EPAL.length_m, EPAL.width_m), pose)


def pallet_blocks(pose) -> list[np.ndarray]:
    return [
        placed(box(b.center_m[0], b.center_m[1], b.size_m[0], b.size_m[1]), pose)
        for b in EPAL.blocks()
    ]


def forks(spread: float) -> list[np.ndarray]:
    w = FORKLIFT.fork_width_m
    return [rect_local(HEEL_X, TIP_X, y - w / 2, y + w / 2) for y in (-spread / 2, spread / 2)]


def collision_fn(robot_parts: list[np.ndarray], obstacles: list[np.ndarray]):
    """Exact free test (separating axes) of a union of local rectangles against rectangles."""
    if not obstacles:
        return lambda poses: np.ones(np.asarray(poses).reshape(-1, 3).shape[0], dtype=bool)
    parts = np.stack(robot_parts)  # (p, 4, 2)
    obs = np.stack(obstacles)  # (n, 4, 2)

    def axes_of(r: np.ndarray) -> np.ndarray:
        e, f = r[..., 1, :] - r[..., 0, :], r[..., 3, :] - r[..., 0, :]
        return np.stack(
            [
                e / np.linalg.norm(e, axis=-1, keepdims=True),
                f / np.linalg.norm(f, axis=-1, keepdims=True),
            ],
            -2,
        )

    obs_axes = axes_of(obs)  # (n, 2, 2)

    def free(poses: np.ndarray) -> np.ndarray:
        q = np.asarray(poses, dtype=float).reshape(-1, 3)
        c, s = np.cos(q[:, 2]), np.sin(q[:, 2])
        rot = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # (k, 2, 2)
        world = np.einsum("kij,pmj->kpmi", rot, parts) + q[:, None, None, :2]  # (k, p, 4, 2)
        robot_axes = axes_of(world)  # (k, p, 2, 2)
        sep = np.zeros((q.shape[0], parts.shape[0], obs.shape[0]), dtype=bool)
        for a in range(2):
            ax = robot_axes[:, :, a]  # (k, p, 2)
            pr = np.einsum("kpmi,kpi->kpm", world, ax)
            po = np.einsum("nmi,kpi->kpnm", obs, ax)
            sep |= (pr.max(-1)[..., None] < po.min(-1)) | (po.max(-1) < pr.min(-1)[..., None])
            bx = obs_axes[:, a]  # (n, 2)
            pr2 = np.einsum("kpmi,ni->kpnm", world, bx)
            po2 = np.einsum("nmi,ni->nm", obs, bx)
            sep |= (pr2.max(-1) < po2.min(-1)) | (po2.max(-1) < pr2.min(-1))
        return np.asarray(sep.all(axis=(1, 2)), dtype=bool)

    return free


@dataclass(frozen=True)
class HandGrasp:
    pose: tuple[float, float, float]
    spread_m: float
    quality: float = 1.0


class ExactSpaces:
    """The ``ManipulationSpaces`` of a scene of rectangles and EPAL pallets, exact."""

    def __init__(
        self, walls: list[np.ndarray], pallets: list[tuple[float, float, float]], task: int
    ):
        self.walls = walls
        self.pallets = pallets
        self.task = task
        self.calls: list[str] = []

    def _empty(self, spread: float, pallet_poses) -> object:
        body = collision_fn(
            [rect_local(*BODY)], self.walls + [pallet_footprint(p) for p in pallet_poses]
        )
        low = collision_fn(
            forks(spread), self.walls + [b for p in pallet_poses for b in pallet_blocks(p)]
        )
        return lambda poses: body(poses) & low(poses)

    def transit(self, spread_m: float):
        self.calls.append("transit")
        return self._empty(spread_m, self.pallets)

    def insertion(self, spread_m: float):
        self.calls.append("insertion")
        return self._empty(spread_m, self.pallets)

    def transfer(self, pallet_in_truck, spread_m: float):
        self.calls.append("transfer")
        others = [p for i, p in enumerate(self.pallets) if i != self.task]
        parts = [rect_local(*BODY), *forks(spread_m), placed(box(0, 0, 1.2, 0.8), pallet_in_truck)]
        return collision_fn(parts, self.walls + [pallet_footprint(p) for p in others])

    def placement(self, pallet_pose, spread_m: float):
        self.calls.append("placement")
        others = [p for i, p in enumerate(self.pallets) if i != self.task]
        return self._empty(spread_m, [*others, tuple(pallet_pose)])

    def lifting(self, pallet_in_truck, spread_m: float):
        self.calls.append("lifting")
        others = [p for i, p in enumerate(self.pallets) if i != self.task]
        parts = [*forks(spread_m), placed(box(0, 0, 1.2, 0.8), pallet_in_truck)]
        return collision_fn(parts, self.walls + [pallet_footprint(p) for p in others])

    def carried_pallet_z_m(self, pallet_in_truck) -> float:
        return FORKLIFT.carry_lift_m + FORKLIFT.fork_thickness_m - 0.122


def hand_grasps(pallet) -> list[HandGrasp]:
    """The four centred grasps of a pallet: long sides first (spread across the long
    pockets), then the short sides."""
    out = []
    long_spread = 2 * EPAL.pocket_centres_m("long")[1]
    short_spread = 2 * EPAL.pocket_centres_m("short")[1]
    for side, (yaw, depth, spread) in enumerate(
        [
            (math.pi / 2, EPAL.width_m / 2, long_spread),
            (-math.pi / 2, EPAL.width_m / 2, long_spread),
            (0.0, EPAL.length_m / 2, short_spread),
            (math.pi, EPAL.length_m / 2, short_spread),
        ]
    ):
        truck_in_pallet = (
            -(HEEL_X + GAP_M + depth) * math.cos(yaw),
            -(HEEL_X + GAP_M + depth) * math.sin(yaw),
            yaw,
        )
        out.append(HandGrasp(compose(pallet, truck_in_pallet), spread, 1.0 - 0.1 * side))
    return out


BOUNDS = (-12.0, -12.0, 12.0, 12.0)
OUTER = [
    box(0, -11.9, 24, 0.2),
    box(0, 11.9, 24, 0.2),
    box(-11.9, 0, 0.2, 24),
    box(11.9, 0, 0.2, 24),
]
PALLET = (-2.95, 0.0, math.pi / 2)
BLOCKER = (-2.95, 1.35, math.pi / 2)  # the fixed pallet next to the short side (like B3)
GOAL = (6.0, 2.5, math.pi / 2)
START = (-8.0, -8.0, math.pi / 2)


def thesis_like_task(start=START, pallet=PALLET, goal=GOAL) -> ManipulationTask:
    return ManipulationTask(
        start=start,
        pallet_pose=pallet,
        goal_pallet_pose=goal,
        pallet_size_m=(EPAL.length_m, EPAL.width_m),
        fork_tip_x_m=TIP_X,
        turn_radius_m=RADIUS_M,
        bounds=BOUNDS,
        insert_lift_m=FORKLIFT.insert_lift_m,
        carry_lift_m=FORKLIFT.carry_lift_m,
    )


def thesis_like_spaces(walls: list[np.ndarray] | None = None) -> ExactSpaces:
    return ExactSpaces(OUTER + (walls or []), [PALLET, BLOCKER], task=0)


def check_plan(plan: Plan, task: ManipulationTask, spaces: ExactSpaces) -> None:
    """Every invariant of a found plan, and every sample free in its own test."""
    assert plan.found and plan.reason is None
    assert tuple(s.kind for s in plan.segments) == SEGMENT_KINDS
    transit, insert, lift, transfer, lower, retreat = plan.segments
    assert plan.grasp_index is not None
    grasp = plan.grasps[plan.grasp_index]
    spread = grasp.spread_m
    assert np.allclose(transit.poses[0], task.start)
    # transit ends where the insertion starts; the insertion ends on the grasp
    assert np.allclose(transit.end, insert.start)
    assert np.allclose(insert.end, grasp.pose)
    assert lift.poses.shape == (1, 3) and np.allclose(lift.start, grasp.pose)
    assert np.allclose(transfer.start, grasp.pose)
    assert np.allclose(lower.start, transfer.end) and np.allclose(retreat.start, lower.start)
    # the pallet ends on its goal (yaw modulo pi)
    pit = plan.carried_pallet_pose_in_truck
    assert pit is not None and np.allclose(pit, relative(grasp.pose, task.pallet_pose))
    placed_pallet = compose(transfer.end, pit)
    assert (
        math.hypot(
            placed_pallet[0] - task.goal_pallet_pose[0], placed_pallet[1] - task.goal_pallet_pose[1]
        )
        < 1e-9
    )
    dyaw = float(wrap_angle(placed_pallet[2] - task.goal_pallet_pose[2]))
    assert min(abs(dyaw), abs(abs(dyaw) - math.pi)) < 1e-9
    # fork heights, spreads, directions, lengths
    assert [s.lift_m for s in plan.segments] == [
        FORKLIFT.insert_lift_m,
        FORKLIFT.insert_lift_m,
        FORKLIFT.carry_lift_m,
        FORKLIFT.carry_lift_m,
        FORKLIFT.insert_lift_m,
        FORKLIFT.insert_lift_m,
    ]
    assert all(s.spread_m == spread for s in plan.segments)
    assert np.all(insert.directions == 1) and np.all(retreat.directions == -1)
    assert np.all(lift.directions == 0) and np.all(lower.directions == 0)
    assert lift.length_m == 0.0 and lower.length_m == 0.0
    for seg in (transit, transfer):
        steps = np.hypot(*np.diff(seg.poses[:, :2], axis=0).T)
        assert steps.max() <= 0.05 + 1e-9
        assert steps.sum() <= seg.length_m + 1e-6
    # retreat: fork tips clear of the placed pallet by the standoff clearance
    tips = compose(retreat.end, (TIP_X, 0.0, 0.0))
    clear = PlannerConfig().retreat_clearance_m
    assert Polygon(pallet_footprint(placed_pallet)).distance(Point(tips[:2])) >= clear - 1e-6
    # the pre-grasp pose: fork tips 0.3 m short of the pallet
    pre_tips = compose(insert.start, (TIP_X, 0.0, 0.0))
    assert Polygon(pallet_footprint(task.pallet_pose)).distance(Point(pre_tips[:2])) >= 0.3 - 1e-6
    # every sample free in the test of its phase
    empty = spaces.transit(spread)
    assert empty(transit.poses).all() and empty(insert.poses).all()
    carried = spaces.transfer(pit, spread)
    assert carried(transfer.poses).all()
    after = spaces.placement(placed_pallet, spread)
    assert after(retreat.poses).all()


def test_thesis_like_scene_plans_and_every_sample_is_free() -> None:
    task = thesis_like_task()
    spaces = thesis_like_spaces()
    grasps = hand_grasps(PALLET)
    plan = plan_manipulation(task, grasps, spaces)
    check_plan(plan, task, spaces)
    assert set(plan.timings_s) == {"cspace", "grasps", "transit", "transfer", "total"}


def test_transit_curves_are_tried_shortest_first_until_one_is_free() -> None:
    task = thesis_like_task()
    plan = plan_manipulation(task, hand_grasps(PALLET), thesis_like_spaces())
    for gi in {t.grasp_index for t in plan.trials("transit")}:
        lengths = [t.length_m for t in plan.trials("transit") if t.grasp_index == gi]
        assert lengths == sorted(lengths)
        feas = [t.feasible for t in plan.trials("transit") if t.grasp_index == gi]
        assert all(not f for f in feas[:-1])  # stopped at the first free one
    chosen = [t for t in plan.trials("transit") if t.feasible]
    assert chosen and chosen[-1].word == plan.segments[0].word
    for t in plan.tried:
        if not t.feasible and t.first_collision is not None:
            assert np.isfinite(t.first_collision).all()


def test_tabulating_all_curves_keeps_the_plan() -> None:
    task = thesis_like_task()
    grasps = hand_grasps(PALLET)
    a = plan_manipulation(task, grasps, thesis_like_spaces())
    b = plan_manipulation(task, grasps, thesis_like_spaces(), PlannerConfig(tabulate_all=True))
    assert len(b.tried) > len(a.tried)
    for sa, sb in zip(a.segments, b.segments, strict=True):
        assert sa.word == sb.word and np.array_equal(sa.poses, sb.poses)
    # every grasp with a free insertion has all its transit curves listed
    for gi in range(len(grasps)):
        ins = [t for t in b.tried if t.phase == "insert" and t.grasp_index == gi]
        assert ins
        if ins[0].feasible:
            words = [t.word for t in b.trials("transit") if t.grasp_index == gi]
            expected = [p.word for _, p in curve_candidates(task.start, ins[0].start, RADIUS_M)]
            assert sorted(words) == sorted(expected)
    # the transfer table has one entry per grasp group (taken by the same side)
    assert {t.grasp_index for t in b.trials("transfer")} >= {a.grasp_index}


def test_dubins_only_plans_drive_forward() -> None:
    task = thesis_like_task()
    plan = plan_manipulation(
        task,
        hand_grasps(PALLET),
        thesis_like_spaces(),
        PlannerConfig(families=("dubins",), search=FAST_SEARCH),
    )
    assert plan.found
    assert np.all(plan.segments[0].directions == 1) and np.all(plan.segments[3].directions == 1)
    assert "+" not in (plan.segments[0].word or "")


def test_the_side_facing_the_blocker_cannot_be_entered() -> None:
    grasps = hand_grasps(PALLET)
    # truck yaw -pi/2: it would come from above, where the fixed pallet stands 0.15 m away
    blocked = [g for g in grasps if abs(float(wrap_angle(g.pose[2] + math.pi / 2))) < 1e-9]
    assert len(blocked) == 1
    plan = plan_manipulation(
        thesis_like_task(), blocked, thesis_like_spaces(), PlannerConfig(search=None)
    )
    assert plan.reason == "no_transit"
    (ins,) = plan.trials("insert")
    assert not ins.feasible and ins.first_collision is not None
    # the first collision is on the way in, past the pre-grasp pose
    assert ins.first_collision[1] > PALLET[1] + 0.6
    assert not plan.trials("transit")


def test_no_grasp() -> None:
    plan = plan_manipulation(thesis_like_task(), [], thesis_like_spaces())
    assert plan.reason == "no_grasp" and not plan.found and plan.segments == ()


def test_a_boxed_in_pallet_has_no_transit() -> None:
    # walls 0.3 m round the pallet: every insertion and every transit collides
    ring = [
        box(PALLET[0], PALLET[1] + 0.75, 2.0, 0.1),
        box(PALLET[0], PALLET[1] - 0.75, 2.0, 0.1),
        box(PALLET[0] - 0.75, PALLET[1], 0.1, 1.6),
        box(PALLET[0] + 0.75, PALLET[1], 0.1, 1.6),
    ]
    plan = plan_manipulation(
        thesis_like_task(),
        hand_grasps(PALLET),
        thesis_like_spaces(ring),
        PlannerConfig(search=replace(FAST_SEARCH, max_expansions=200)),
    )
    assert plan.reason == "no_transit"
    assert all(not t.feasible for t in plan.trials("insert"))


def test_a_goal_nobody_can_reach_has_no_transfer() -> None:
    # the goal stands in a closed room: its pose is free, no curve or search gets there
    room = [
        box(6.0, 7.5, 10.0, 0.2),
        box(6.0, -2.5, 10.0, 0.2),
        box(1.0, 2.5, 0.2, 10.0),
        box(11.0, 2.5, 0.2, 10.0),
    ]
    plan = plan_manipulation(
        thesis_like_task(),
        hand_grasps(PALLET),
        thesis_like_spaces(room),
        PlannerConfig(
            search=replace(FAST_SEARCH, max_expansions=200),
            search_budget_expansions=300,
            max_transfer_attempts=2,
        ),
    )
    assert plan.reason == "no_transfer"
    assert plan.trials("transit") and any(t.feasible for t in plan.trials("transit"))
    assert not any(t.feasible for t in plan.trials("transfer"))
    assert plan.trials("transfer_search")


def test_transit_falls_back_to_the_search() -> None:
    # a wall between the start and the pallet, open only far to the right: no single
    # curve is free, the search drives round it
    start = (-8.0, -5.0, 0.0)
    wall = [box(-1.0, -2.5, 21.0, 0.2)]
    task = thesis_like_task(start=start)
    spaces = thesis_like_spaces(wall)
    plan = plan_manipulation(task, hand_grasps(PALLET), spaces, PlannerConfig(search=FAST_SEARCH))
    assert plan.found, [t.note for t in plan.tried if t.phase.endswith("search")]
    assert not any(t.feasible for t in plan.trials("transit"))
    assert plan.trials("transit_search") and plan.trials("transit_search")[0].feasible
    assert plan.segments[0].word == "search"
    # every search trial is the fallback's (the transit never had a free curve)
    assert {t.search_kind for t in plan.tried if t.phase.endswith("_search")} == {"fallback"}
    assert all(t.search_kind is None for t in plan.tried if not t.phase.endswith("_search"))
    check_plan(plan, task, spaces)


def test_a_long_free_curve_is_also_searched_as_a_detour() -> None:
    # a column by the start: the free transfer curve is a long way round, so a detour search
    # runs beside it (and is driven); no fallback search runs, as a free curve exists
    task = thesis_like_task()
    spaces = thesis_like_spaces([box(-4.5, -4.5, 1.0, 1.0)])
    plan = plan_manipulation(task, hand_grasps(PALLET), spaces, PlannerConfig(search=FAST_SEARCH))
    check_plan(plan, task, spaces)
    assert any(t.feasible for t in plan.trials("transit"))
    assert any(t.feasible for t in plan.trials("transfer"))
    searches = [t for t in plan.tried if t.phase.endswith("_search")]
    assert searches and {t.search_kind for t in searches} == {"detour"}
    assert plan.segments[3].word == "search"
    assert all(t.search_kind is None for t in plan.tried if not t.phase.endswith("_search"))


def test_the_placement_may_shift_within_the_goal_tolerance() -> None:
    # walls across both ends of the goal's reverse-outs, 4 cm too close: a truck holding the
    # pallet by a long side cannot withdraw its forks from the exact goal, but can once the
    # placement moves 6 cm along its heading
    goal = (6.0, 2.5, 0.0)
    front = 2.5 - EPAL.width_m / 2 - (HEEL_X + GAP_M)  # truck below the goal, facing +y
    retreat = TIP_X - (HEEL_X + GAP_M) + PlannerConfig().retreat_clearance_m
    rear = front - retreat - 1.98  # the counterweight's face after the reverse-out
    wall = [box(6.0, rear + 0.04 - 0.1, 6.0, 0.2), box(6.0, 5.0 - rear - 0.04 + 0.1, 6.0, 0.2)]
    plain = thesis_like_task(goal=goal)
    plan = plan_manipulation(
        plain, hand_grasps(PALLET)[:2], thesis_like_spaces(wall), PlannerConfig(search=None)
    )
    assert plan.reason == "no_transfer"
    tolerant = replace(plain, goal_tolerance_m=0.1)
    plan = plan_manipulation(
        tolerant, hand_grasps(PALLET)[:2], thesis_like_spaces(wall), PlannerConfig(search=None)
    )
    assert plan.found
    pit = plan.carried_pallet_pose_in_truck
    assert pit is not None
    placed = compose(plan.segments[4].start, pit)
    shift = math.hypot(placed[0] - goal[0], placed[1] - goal[1])
    assert math.isclose(shift, 0.06, abs_tol=1e-9)
    assert placement_offsets(0.08, 0.02) == [
        0.0,
        0.02,
        -0.02,
        0.04,
        -0.04,
        0.06,
        -0.06,
        0.08,
        -0.08,
    ]


def test_geometry_helpers() -> None:
    g = HandGrasp((0.0, 0.0, 0.0), 0.5)
    pallet = (HEEL_X + GAP_M + 0.4, 0.0, math.pi / 2)
    d = standoff_m(g.pose, pallet, (1.2, 0.8), TIP_X, 0.3)
    assert math.isclose(d, TIP_X - (HEEL_X + GAP_M) + 0.3)
    poses = straight_poses((1.0, 2.0, math.pi / 2), -0.5, 0.02)
    assert poses.shape == (26, 3) and np.allclose(poses[-1], (1.0, 1.5, math.pi / 2))
    pit = (1.0, 0.0, math.pi / 2)
    a, b = placement_poses((5.0, 5.0, 0.0), pit)
    for q in (a, b):
        p = compose(q, pit)
        assert np.allclose(p[:2], (5.0, 5.0))
    assert math.isclose(abs(float(wrap_angle(a[2] - b[2]))), math.pi)
    (only,) = placement_poses((5.0, 5.0, 0.0), pit, symmetry=1)  # an asymmetric load
    assert only == a
    cands = curve_candidates((0, 0, 0), (6, 3, 1.0), RADIUS_M)
    assert [c[1].length for c in cands] == sorted(c[1].length for c in cands)
    assert {f for f, _ in cands} == {"dubins", "reeds_shepp"}
    # a Reeds–Shepp path equal to a Dubins one is listed once
    keys = [tuple((t, round(s, 6)) for t, s in p.segments if abs(s) > 1e-6) for _, p in cands]
    assert len(keys) == len(set(keys))


def test_config_is_validated() -> None:
    with pytest.raises(ValueError, match="families"):
        PlannerConfig(families=("bezier",))
    with pytest.raises(ValueError, match="curve_step_m"):
        PlannerConfig(curve_step_m=0.0)
