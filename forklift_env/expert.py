"""The task family's plans on a scene: its reference plan, starts drawn from its free
C-space and the expert's plans from any state.

``scene_tasks(scene)`` (cached per scene) runs the manipulation planner once on the scene's
own task (``forklift_env.planning``: the same grasps, C-spaces and exact tests as the
``plan`` command) and keeps the result as a ``TaskReference``: the grasp the plan uses, its
pre-grasp pose, the pallet's pose on the forks and the placement pose. The sub-tasks are
cut from it:

- **approach**: the truck drives to the reference pre-grasp pose (forks at the grasp's
  spread);
- **pick**: from near the pre-grasp, insert the forks and lift the pallet;
- **deliver**: from a pose holding the pallet on the forks (as the grasp holds it), to the
  placement, lower, reverse out.

``SceneTasks.draw_start`` draws a start for a sub-task from the scene's free C-space: a
pose at a random distance and bearing from the sub-task's reference pose that the exact box
test finds free and from which a single Dubins or Reeds–Shepp curve to the reference pose is
free in the planner's C-space — a start the planner solves. ``SceneTasks.expert_segments``
plans from a given state: the curves shortest first, the planner's hybrid A* where no single
curve is free. Units: metres, radians.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from forklift_env.grasping import scene_grasp_synthesis
from forklift_env.scene import Scene
from forklift_env.scene_planning import (
    SceneSpaces,
    carried_parts,
    manipulation_task,
    pallet_underside_z_m,
)
from planners.box_collision import BoxCollisionTest
from planners.geometry import Solid
from planners.manipulation import (
    Leg,
    curve_candidates,
    first_collision,
    placement_poses,
    plan_manipulation,
    standoff_m,
    straight_poses,
)
from planners.plan_records import Plan, Segment
from planners.poses import FloatArray, Pose, compose, relative, wrap_angle
from planners.search import SearchConfig, hybrid_astar

CollisionFn = Callable[[FloatArray], NDArray[np.bool_]]

#: Sample spacing (m) of the curves checked (half the 0.1 m C-space cell, as the planner).
CURVE_STEP_M = 0.05
#: Sample spacing (m) of the straight insertion and reverse-out.
STRAIGHT_STEP_M = 0.02
#: Gap (m) between the fork tips and the pallet at the pre-grasp pose (as the planner).
STANDOFF_CLEARANCE_M = 0.30
#: Gap (m) between the fork tips and the placed pallet after the reverse-out.
RETREAT_CLEARANCE_M = 0.03
#: Poses tried per drawn start before giving up.
MAX_START_ATTEMPTS = 400
#: Scenes whose task references are kept in memory.
CACHE_SIZE = 8


def _pose(q: Sequence[float]) -> Pose:
    return (float(q[0]), float(q[1]), float(q[2]))


@dataclass(frozen=True)
class TaskReference:
    """What the sub-tasks are cut from: the reference plan's grasp (truck pose, spread),
    its pre-grasp pose, the pallet in the truck frame while carried, the truck pose at the
    placement, the fork heights and the carried pallet's underside height (m, rad)."""

    grasp_pose: Pose
    spread_m: float
    pregrasp_pose: Pose
    pallet_in_truck: Pose
    placement_pose: Pose
    insert_lift_m: float
    carry_lift_m: float
    carried_z_m: float

    @property
    def grasp_in_pallet(self) -> Pose:
        """The grasp's truck pose in the pallet's frame."""
        return _pose(relative(self.pallet_in_truck, (0.0, 0.0, 0.0)))


class NoPlanError(ValueError):
    """The planner finds no plan for a task from a state; the message says why."""


def find_leg(
    start: Sequence[float],
    goals: Sequence[Sequence[float]],
    collision_fn: CollisionFn,
    radius_m: float,
    bounds: Sequence[float],
    search: bool = True,
) -> tuple[Leg, int] | None:
    """The shortest free Dubins / Reeds–Shepp curve from ``start`` to any of ``goals``
    (sampled every ``CURVE_STEP_M``), else (``search``) the planner's hybrid A*; with the
    index of the goal reached, or None."""
    s = _pose(start)
    merged = []
    for gi, goal in enumerate(goals):
        for rank, (_family, path) in enumerate(curve_candidates(s, _pose(goal), radius_m)):
            merged.append((round(path.length, 9), rank, gi, path))
    merged.sort(key=lambda m: (m[0], m[1]))
    for _, _, gi, path in merged:
        poses, dirs = path.sample_with_direction(CURVE_STEP_M)
        if first_collision(collision_fn, poses) is None:
            return Leg(poses, dirs.astype(np.int8), path.length, path.word, gi), gi
    if not search:
        return None
    result = hybrid_astar(
        s, np.asarray(goals, dtype=float), radius_m, bounds, collision_fn, SearchConfig()
    )
    if not result.found:
        return None
    leg = Leg(
        result.poses,
        result.directions.astype(np.int8),
        result.length_m,
        "search",
        int(result.goal_index),
    )
    return leg, int(result.goal_index)


class SceneTasks:
    """The reference plan of a scene and what the sub-tasks need from it (see the module
    docstring). ``NoPlanError`` if the scene's own task has no plan."""

    def __init__(self, scene: Scene) -> None:
        self.scene = scene
        self.truck = truck = scene.forklift.model
        self.pallet = scene.task_pallet.model
        self.spaces = SceneSpaces(scene)
        self.grasps = scene_grasps(scene)
        self.task = manipulation_task(scene)
        plan = plan_manipulation(self.task, self.grasps, self.spaces)
        if not plan.found or plan.grasp_index is None:
            raise NoPlanError(f"scene {scene.name!r}: the planner finds no plan ({plan.reason})")
        self.plan = plan
        grasp = plan.grasps[plan.grasp_index]
        pit = plan.carried_pallet_pose_in_truck
        assert pit is not None
        lower = plan.segment("lower")
        insert = plan.segment("insert")
        assert lower is not None and insert is not None
        self.reference = TaskReference(
            grasp_pose=_pose(grasp.pose),
            spread_m=float(grasp.spread_m),
            pregrasp_pose=insert.start,
            pallet_in_truck=_pose(pit),
            placement_pose=lower.end,
            insert_lift_m=truck.insert_lift_m,
            carry_lift_m=truck.carry_lift_m,
            carried_z_m=pallet_underside_z_m(truck, self.pallet, pit, truck.carry_lift_m),
        )
        self._exact_empty: dict[float, BoxCollisionTest] = {}
        self._exact_carrying: BoxCollisionTest | None = None

    @property
    def radius_m(self) -> float:
        return self.scene.forklift.min_turn_radius_m

    # ------------------------------------------------------------------ exact tests

    def empty_truck_free(self, pose: Sequence[float], spread_m: float) -> bool:
        """The empty truck at insertion lift free of every solid at ``pose`` (exact test)."""
        key = round(float(spread_m), 6)
        test = self._exact_empty.get(key)
        if test is None:
            test = empty_truck_test(self.scene, key)
            self._exact_empty[key] = test
        return bool(test.are_free(np.asarray([pose], dtype=float))[0])

    def carrying_truck_free(self, pose: Sequence[float]) -> bool:
        """The truck carrying the pallet (reference grasp) free at ``pose`` (exact test)."""
        if self._exact_carrying is None:
            ref = self.reference
            self._exact_carrying = BoxCollisionTest(
                carried_parts(self.truck, self.pallet, ref.pallet_in_truck, ref.spread_m),
                self.spaces.others,
                bounds=self.scene.bounds,
            )
        return bool(self._exact_carrying.are_free(np.asarray([pose], dtype=float))[0])

    # ------------------------------------------------------------------ starts

    def draw_start(
        self,
        task: str,
        rng: np.random.Generator,
        radius_m: tuple[float, float],
        yaw_spread_rad: float,
        target: Pose | None = None,
        bearing_spread_rad: float = math.pi,
    ) -> Pose:
        """A start for ``task`` (``approach``, ``pick`` or ``deliver``) drawn with ``rng``
        at a distance in ``radius_m`` from ``target`` (default: the task's reference pose)
        facing its yaw within ``yaw_spread_rad``, within ``bearing_spread_rad`` of the
        bearing straight behind it (pi: any bearing); free, with a free curve to the target.
        Where ``MAX_START_ATTEMPTS`` draws in that cone find none (a scene with the space
        behind the target blocked), the draws go on at any bearing and yaw."""
        ref = self.reference
        if target is None:
            target = ref.placement_pose if task == "deliver" else ref.pregrasp_pose
        cones = [(bearing_spread_rad, yaw_spread_rad)]
        if bearing_spread_rad < math.pi or yaw_spread_rad < math.pi:
            cones.append((math.pi, math.pi))
        for bearing_spread, yaw_spread in cones:
            q = self._draw_in_cone(task, rng, radius_m, yaw_spread, bearing_spread, target)
            if q is not None:
                return q
        raise NoPlanError(
            f"scene {self.scene.name!r}: no free {task} start within {radius_m[1]} m of "
            f"{[round(v, 3) for v in target]} after {MAX_START_ATTEMPTS} draws"
        )

    def _draw_in_cone(
        self,
        task: str,
        rng: np.random.Generator,
        radius_m: tuple[float, float],
        yaw_spread_rad: float,
        bearing_spread_rad: float,
        target: Pose,
    ) -> Pose | None:
        xmin, ymin, xmax, ymax = self.scene.bounds
        fn = self.leg_space(task)
        for _ in range(MAX_START_ATTEMPTS):
            r = float(rng.uniform(*radius_m))
            if bearing_spread_rad >= math.pi:
                bearing = float(rng.uniform(-math.pi, math.pi))
            else:
                behind = target[2] + math.pi
                bearing = behind + float(rng.uniform(-bearing_spread_rad, bearing_spread_rad))
            yaw = float(wrap_angle(target[2] + float(rng.uniform(-yaw_spread_rad, yaw_spread_rad))))
            q = (target[0] + r * math.cos(bearing), target[1] + r * math.sin(bearing), yaw)
            if not (xmin < q[0] < xmax and ymin < q[1] < ymax):
                continue
            if not self.start_free(task, q):
                continue
            if not bool(fn(np.asarray([q]))[0]):
                continue
            leg = find_leg(q, [target], fn, self.radius_m, self.scene.bounds, search=False)
            if leg is not None:
                return q
        return None

    def start_free(self, task: str, pose: Sequence[float]) -> bool:
        """The truck as ``task`` starts (carrying the pallet for ``deliver``) free at ``pose``."""
        if task == "deliver":
            return self.carrying_truck_free(pose)
        return self.empty_truck_free(pose, self.truck.spread_min_m) and self.empty_truck_free(
            pose, self.reference.spread_m
        )

    def leg_space(self, task: str) -> CollisionFn:
        """The planner's collision test of the driven leg of ``task``."""
        ref = self.reference
        if task == "deliver":
            return self.spaces.transfer(ref.pallet_in_truck, ref.spread_m)
        return self.spaces.transit(ref.spread_m)

    # ------------------------------------------------------------------ expert plans

    def placements(self, goal_pallet_pose: Sequence[float]) -> list[tuple[Pose, FloatArray]]:
        """Truck poses that put the carried pallet on ``goal_pallet_pose`` (either yaw)
        whose lowering and reverse-out are free, with the reverse-out's poses."""
        ref = self.reference
        pit = ref.pallet_in_truck
        d = standoff_m(
            ref.grasp_pose,
            self.scene.task_pallet.pose,
            (self.pallet.length_m, self.pallet.width_m),
            self.truck.fork_tip_x_m,
            RETREAT_CLEARANCE_M,
        )
        lifting = self.spaces.lifting(pit, ref.spread_m)
        out = []
        for place in placement_poses(goal_pallet_pose, pit):
            if first_collision(lifting, np.asarray([place])) is not None:
                continue
            poses = straight_poses(place, -d, STRAIGHT_STEP_M)
            fn = self.spaces.placement(_pose(compose(place, pit)), ref.spread_m)
            if first_collision(fn, poses) is None:
                out.append((_pose(place), poses))
        return out

    def approach_segments(self, start: Pose, goal: Pose, spread_m: float) -> list[Segment]:
        """Drive from ``start`` to the truck pose ``goal`` with the forks at ``spread_m``."""
        fn = self.spaces.transit(spread_m)
        found = find_leg(start, [goal], fn, self.radius_m, self.scene.bounds)
        if found is None:
            raise NoPlanError(f"no free path from {list(start)} to {list(goal)}")
        leg = found[0]
        lift = self.truck.insert_lift_m
        return [_segment("transit", leg, lift, spread_m)]

    def pick_segments(self, start: Pose, grasp: Pose, spread_m: float) -> list[Segment]:
        """To the pre-grasp of ``grasp``, insert the forks, lift the pallet."""
        d = standoff_m(
            grasp,
            self.scene.task_pallet.pose,
            (self.pallet.length_m, self.pallet.width_m),
            self.truck.fork_tip_x_m,
            STANDOFF_CLEARANCE_M,
        )
        pre = _pose(compose(grasp, (-d, 0.0, 0.0)))
        insert = straight_poses(pre, d, STRAIGHT_STEP_M)
        insert[-1] = grasp
        lift = self.truck.insert_lift_m
        out: list[Segment] = []
        if (
            math.hypot(start[0] - pre[0], start[1] - pre[1]) > 1e-6
            or abs(float(wrap_angle(start[2] - pre[2]))) > 1e-6
        ):
            out += self.approach_segments(start, pre, spread_m)
        out.append(Segment("insert", insert, np.ones(len(insert), np.int8), lift, spread_m, d))
        out.append(
            Segment(
                "lift",
                np.asarray([grasp]),
                np.zeros(1, np.int8),
                self.truck.carry_lift_m,
                spread_m,
                0.0,
            )
        )
        return out

    def deliver_segments(self, start: Pose, goal_pallet_pose: Pose) -> list[Segment]:
        """Carry the pallet (reference grasp) from ``start`` to a placement on the goal,
        lower it, reverse out."""
        ref = self.reference
        places = self.placements(goal_pallet_pose)
        if not places:
            raise NoPlanError(f"the pallet cannot be put down on {list(goal_pallet_pose)}")
        fn = self.spaces.transfer(ref.pallet_in_truck, ref.spread_m)
        found = find_leg(start, [p for p, _ in places], fn, self.radius_m, self.scene.bounds)
        if found is None:
            raise NoPlanError(f"no free transfer from {list(start)} to the goal")
        leg, gi = found
        place, retreat = places[gi]
        carry, lift, spread = self.truck.carry_lift_m, self.truck.insert_lift_m, ref.spread_m
        d = float(math.hypot(*(retreat[-1, :2] - retreat[0, :2])))
        return [
            _segment("transfer", leg, carry, spread),
            Segment("lower", np.asarray([place]), np.zeros(1, np.int8), lift, spread, 0.0),
            Segment("retreat", retreat, -np.ones(len(retreat), np.int8), lift, spread, d),
        ]

    def pallet_plan(self, start: Pose, goal_pallet_pose: Pose) -> Plan:
        """The whole task from ``start`` (the planner, as ``plan_scene``)."""
        task = replace(self.task, start=start, goal_pallet_pose=goal_pallet_pose)
        plan = plan_manipulation(task, self.grasps, self.spaces)
        if not plan.found:
            raise NoPlanError(f"the planner finds no plan from {list(start)} ({plan.reason})")
        return plan


def _segment(kind: str, leg: Leg, lift_m: float, spread_m: float) -> Segment:
    return Segment(kind, leg.poses, leg.directions, lift_m, spread_m, leg.length_m, leg.word)


def empty_truck_test(scene: Scene, spread_m: float) -> BoxCollisionTest:
    """The exact test of the empty truck at insertion lift and ``spread_m`` against every
    solid of the scene (all pallets at their scene poses) and the floor's bounds."""
    solids: list[Solid] = list(scene.obstacle_solids())
    for p in scene.pallets:
        if p.movable:
            solids.extend(p.boxes())
    truck = scene.forklift.model
    return BoxCollisionTest(truck.parts(truck.insert_lift_m, spread_m), solids, bounds=scene.bounds)


_GRASPS: OrderedDict[Scene, tuple[Any, ...]] = OrderedDict()
_CACHE: OrderedDict[Scene, SceneTasks] = OrderedDict()


def scene_grasps(scene: Scene) -> tuple[Any, ...]:
    """The grasps of the scene's task pallet, best first (``scene_grasp_synthesis``),
    kept for the ``CACHE_SIZE`` most recent scenes."""
    hit = _GRASPS.get(scene)
    if hit is None:
        hit = tuple(scene_grasp_synthesis(scene).grasps)
        _GRASPS[scene] = hit
        while len(_GRASPS) > CACHE_SIZE:
            _GRASPS.popitem(last=False)
    else:
        _GRASPS.move_to_end(scene)
    return hit


def scene_tasks(scene: Scene) -> SceneTasks:
    """The ``SceneTasks`` of a scene, kept for the ``CACHE_SIZE`` most recent scenes."""
    hit = _CACHE.get(scene)
    if hit is not None:
        _CACHE.move_to_end(scene)
        return hit
    tasks = SceneTasks(scene)
    _CACHE[scene] = tasks
    while len(_CACHE) > CACHE_SIZE:
        _CACHE.popitem(last=False)
    return tasks
