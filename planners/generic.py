"""The thesis's method for any robot and any object: grasp synthesis and algorithm 5.2.

Nothing here assumes a forklift or a pallet. A ``RobotModel`` is the robot's solids in its
own frame (at each gripper opening), its grasp zones FA being the ``grasp_faces`` of boxes
and the ``grasp_edges`` of prisms, each with its ``grasp_weight`` (several levels of FA:
thesis §4.3.2, fingertips above the inner faces of the fingers). An ``ObjectModel`` is the
object's solids in its frame, its preferred grasp zones FM as ``GraspZone`` segments with
weights (several levels of FM), and the order of its rotational ``symmetry`` (1: none; 2:
the same after a half turn, like a pallet). ``synthesise`` places them in a scene and runs
the grasp synthesis (``planners.grasps.synthesise_grasps``: FFT C-space, grasp boundary,
the local maxima of ACE over (x, y, θ) above a threshold u).

``plan_pick_and_place`` is algorithm 5.2 for a car-like robot (the thesis's robot: forward
Dubins curves of radius r): for each grasp in quality order, the curves from the start to
the grasp, shortest first, the first whose every sample is free in the robot's C-space
wins (transit); then the robot carrying the object (its solids plus the object's at the
grasp) in a C-space of the scene without the object, curves from the grasp to the goal
(transfer). Two kinds of C-space (``sound``): the thesis's own (``sound=False``: the CE
of the synthesis, exact at the grid's cells and orientations, looked up at the nearest
one), or sound ones (``sound=True``: ``planners.collision.build_cspace``, the robot grown
by the discretisation, so a free sample has no contact). A grasp touches the object, which
a grown robot cannot, so with sound spaces the transit ends ``approach_m`` before the
grasp, backed off along the robot's -x (its approach direction), and the straight
approach to the grasp is checked in the synthesis's exact CE. The goal is the object's configuration (``goal_is="object"``: every pose of its
symmetry is a goal; the robot's goal follows from the grasp) or the robot's
(``goal_is="robot"``, the thesis's reading of q_G). ``backtrack=False`` stops at the first
grasp with a free transit, as the thesis's algorithm does; ``words`` chooses the curve words
(``dubins.CSC_WORDS`` are the thesis's four). Every curve tried is recorded with its first
colliding sample, as the thesis's tables 5.2 and 5.3.

Units: metres and radians; poses ``(x, y, yaw)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from planners import dubins
from planners.collision import CSpace, build_cspace, from_result
from planners.cspace import compute_cspace
from planners.geometry import Box, Mesh
from planners.grasps import Grasp, GraspSynthesis, synthesise_grasps
from planners.paths import Path
from planners.poses import FloatArray, Pose, compose, relative
from planners.raster import (
    ALL_HEIGHTS,
    DEFAULT_WEIGHTS,
    NO_MARGINS,
    Band,
    Grid,
    Prism,
    SceneSolid,
    SceneWeights,
    Shape,
    orientations,
    rasterise_scene,
    robot_kernels,
)

#: Sampling step (m) of the curves checked against the C-space.
CURVE_STEP_M = 0.05
GOAL_KINDS = ("object", "robot")


@dataclass(frozen=True)
class GraspZone:
    """A preferred grasp zone FM of an object: the segment ``start_m``-``end_m`` in the
    object's frame (m), weighted ``weight`` x V_FM."""

    start_m: tuple[float, float]
    end_m: tuple[float, float]
    weight: float = 1.0


@dataclass(frozen=True, eq=False)
class ObjectModel:
    """An object to grasp: ``parts`` in its frame, preferred zones ``zones``, and the order
    of its rotational symmetry about z (``symmetry`` poses, 2π / symmetry apart, are the
    same body)."""

    parts: tuple[Shape, ...]
    zones: tuple[GraspZone, ...] = ()
    symmetry: int = 1

    def __post_init__(self) -> None:
        if not self.parts:
            raise ValueError("parts is empty: the object has no solid")
        if int(self.symmetry) < 1:
            raise ValueError(f"symmetry must be >= 1, got {self.symmetry!r}")

    def placed_parts(self, pose: Sequence[float]) -> list[Shape]:
        """The object's solids at ``pose`` (world frame)."""
        return [_placed(s, pose) for s in self.parts]

    def scene_solids(self, pose: Sequence[float]) -> list[SceneSolid]:
        """The object at ``pose`` as movable solids carrying its FM zones, one solid per
        zone weight (the first part carries them; the rasteriser ORs the parts)."""
        parts = self.placed_parts(pose)
        by_weight: dict[float, list[FloatArray]] = {}
        for z in self.zones:
            a = compose(pose, (*z.start_m, 0.0))[:2]
            b = compose(pose, (*z.end_m, 0.0))[:2]
            by_weight.setdefault(float(z.weight), []).append(np.array([a, b]))
        solids = [SceneSolid(p, "movable") for p in parts]
        for w, segs in sorted(by_weight.items()):
            solids.append(SceneSolid(parts[0], "movable", tuple(segs), grasp_weight=w))
        return solids

    def equivalent_poses(self, pose: Sequence[float]) -> list[Pose]:
        """The poses of the object's symmetry that are the same body as ``pose``."""
        n = int(self.symmetry)
        return [
            compose(
                (float(pose[0]), float(pose[1]), float(pose[2])), (0.0, 0.0, 2 * math.pi * k / n)
            )
            for k in range(n)
        ]


@dataclass(frozen=True, eq=False)
class RobotModel:
    """A robot (a gripper on a car-like base, or any rigid body): ``parts`` in its frame, or
    ``opening_m -> parts`` for a gripper that opens; ``openings_m`` the openings to try;
    ``bands`` the height bands (a partition of z; one band for a planar robot)."""

    parts: Sequence[Shape] | Callable[[float], Sequence[Shape]]
    openings_m: tuple[float, ...] = (0.0,)
    bands: tuple[Band, ...] = ALL_HEIGHTS

    def at(self, opening_m: float) -> list[Shape]:
        """The robot's solids at an opening."""
        return list(self.parts(opening_m) if callable(self.parts) else self.parts)

    def carrying(self, obj: ObjectModel, object_in_robot: Pose, opening_m: float) -> list[Shape]:
        """The composite robot of the transfer: the robot and the object it holds."""
        return self.at(opening_m) + obj.placed_parts(object_in_robot)


def synthesise(
    robot: RobotModel,
    obj: ObjectModel,
    object_pose: Sequence[float],
    obstacles: Sequence[Shape],
    grid: Grid,
    n_theta: int,
    *,
    threshold: float | None = None,
    relative_threshold: float | None = None,
    weights: SceneWeights = DEFAULT_WEIGHTS,
    maxima: str = "xyt",
) -> GraspSynthesis:
    """The grasps of ``robot`` on ``obj`` standing at ``object_pose`` among ``obstacles``
    on ``grid`` with M = ``n_theta`` orientations, best first (algorithms 4.2-4.4)."""
    solids = obj.scene_solids(object_pose) + [SceneSolid(o, "obstacle") for o in obstacles]
    return synthesise_grasps(
        robot.parts,
        solids,
        grid,
        n_theta,
        robot.openings_m,
        robot.bands,
        threshold=threshold,
        relative=relative_threshold,
        weights=weights,
        maxima=maxima,
    )


@dataclass(frozen=True)
class PickPlaceTask:
    """Move the object from ``object_pose`` to ``goal`` (its configuration, or the robot's
    with ``goal_is="robot"``), the robot starting at ``start``; forward curves of radius
    ``turn_radius_m``."""

    start: Pose
    object_pose: Pose
    goal: Pose
    turn_radius_m: float
    goal_is: str = "object"

    def __post_init__(self) -> None:
        if self.goal_is not in GOAL_KINDS:
            raise ValueError(f"goal_is must be one of {GOAL_KINDS}, got {self.goal_is!r}")
        if not (math.isfinite(self.turn_radius_m) and self.turn_radius_m > 0):
            raise ValueError(f"turn_radius_m must be > 0, got {self.turn_radius_m!r}")


@dataclass(frozen=True)
class CurveTrial:
    """One curve evaluated: ``phase`` (``transit`` / ``transfer``), the grasp's index, the
    word, its length (m), and the first colliding sample (None: the curve is free)."""

    phase: str
    grasp_index: int
    word: str
    length_m: float
    first_collision: Pose | None

    @property
    def feasible(self) -> bool:
        return self.first_collision is None


@dataclass(frozen=True)
class PickPlacePlan:
    """The plan: the grasp used, the transit, approach and transfer curves (None when not found),
    every curve tried in order, and ``reason`` (None, ``no_grasp``, ``no_transit``,
    ``no_transfer``)."""

    grasp: Grasp | None
    transit: Path | None
    transfer: Path | None
    tried: tuple[CurveTrial, ...] = field(default=())
    reason: str | None = None
    approach: Path | None = None  # sound spaces: the straight move from pre-grasp to grasp

    @property
    def found(self) -> bool:
        return self.reason is None


def robot_goals(task: PickPlaceTask, obj: ObjectModel, grasp_pose: Pose) -> list[Pose]:
    """The robot's goal poses: the task's goal itself (``goal_is="robot"``), or the robot
    pose that puts the object, held as at the grasp, on each pose of its symmetry."""
    if task.goal_is == "robot":
        return [task.goal]
    held = relative(grasp_pose, task.object_pose)  # the object in the robot's frame
    inverse = relative(held, (0.0, 0.0, 0.0))
    return [compose(g, inverse) for g in obj.equivalent_poses(task.goal)]


def _first_free(
    space: CSpace,
    phase: str,
    grasp_index: int,
    q0: Pose,
    goals: Sequence[Pose],
    radius: float,
    words: Sequence[str],
    tried: list[CurveTrial],
) -> Path | None:
    """The shortest free curve from ``q0`` to one of ``goals``; every curve tried recorded."""
    curves = [c for q1 in goals for c in dubins.candidates(q0, q1, radius) if c.word in words]
    for c in sorted(curves, key=lambda c: c.length):
        poses = c.sample(CURVE_STEP_M)
        free = space.are_free(poses)
        hit: Pose | None = None
        if not bool(np.all(free)):
            x, y, t = (float(v) for v in poses[int(np.argmin(free))])
            hit = (x, y, t)
        tried.append(CurveTrial(phase, grasp_index, c.word, float(c.length), hit))
        if hit is None:
            return c
    return None


def exact_cspace(
    robot: Callable[[float], Sequence[Shape]],
    solids: Sequence[Shape],
    grid: Grid,
    n_theta: int,
    opening_m: float,
    bands: Sequence[Band] = ALL_HEIGHTS,
) -> CSpace:
    """The thesis's C-space: CE = 0 exactly at the grid's cells and orientations (no
    growth), looked up at the nearest cell and orientation (not sound between them)."""
    kernels = robot_kernels(
        robot, grid.resolution_m, orientations(n_theta), (opening_m,), bands, v_grasp=1
    )
    scene = rasterise_scene(
        [SceneSolid(s, "obstacle") for s in solids], grid, bands, weights=SceneWeights(v_grasp=1)
    )
    result = compute_cspace(scene, kernels, with_ace=False)
    return from_result(result, NO_MARGINS, kernels.radius_m)


def plan_pick_and_place(
    robot: RobotModel,
    obj: ObjectModel,
    obstacles: Sequence[Shape],
    grasps: Sequence[Grasp],
    task: PickPlaceTask,
    grid: Grid,
    n_theta: int,
    *,
    words: Sequence[str] = dubins.WORDS,
    backtrack: bool = True,
    sound: bool = True,
    approach_m: float = 0.5,
    clearance_m: float = 0.01,
    transit_robot: Callable[[float], Sequence[Shape]] | None = None,
    carrying: Callable[[Pose, float], Sequence[Shape]] | None = None,
) -> PickPlacePlan:
    """Algorithm 5.2 (see the module docstring) on ``grid`` with M = ``n_theta``.

    ``transit_robot`` (opening -> solids) and ``carrying`` (object in robot frame, opening ->
    solids) replace ``robot.at`` and ``robot.carrying`` where the robot changes shape when it
    carries (a forklift lifts its forks).
    """
    if not grasps:
        return PickPlacePlan(None, None, None, (), "no_grasp")
    at = transit_robot or robot.at
    composite = carrying or (lambda held, o: robot.carrying(obj, held, o))
    object_solids = obj.placed_parts(task.object_pose)

    def space(parts: Callable[[float], Sequence[Shape]], solids: list[Shape], o: float) -> CSpace:
        if sound:
            return build_cspace(
                parts, solids, grid, n_theta, (o,), robot.bands, clearance_m=clearance_m
            )
        return exact_cspace(parts, solids, grid, n_theta, o, robot.bands)

    transit_spaces: dict[float, tuple[CSpace, CSpace | None]] = {}
    tried: list[CurveTrial] = []
    reason = "no_transit"
    for gi, g in enumerate(grasps):
        o = float(g.spread_m)
        if o not in transit_spaces:
            scene = [*obstacles, *object_solids]
            exact = exact_cspace(at, scene, grid, n_theta, o, robot.bands) if sound else None
            transit_spaces[o] = (space(at, scene, o), exact)
        coarse, exact = transit_spaces[o]
        pose = (float(g.pose[0]), float(g.pose[1]), float(g.pose[2]))
        target = compose(pose, (-approach_m, 0.0, 0.0)) if sound else pose
        transit = _first_free(
            coarse, "transit", gi, task.start, [target], task.turn_radius_m, words, tried
        )
        if transit is None:
            continue
        approach = None
        if exact is not None:
            approach = dubins.candidates(target, pose, task.turn_radius_m)[0]
            if not bool(np.all(exact.are_free(approach.sample(CURVE_STEP_M)))):
                continue
        held = relative(pose, task.object_pose)
        carried = space(_holding(composite, held), list(obstacles), o)
        goals = robot_goals(task, obj, pose)
        transfer = _first_free(
            carried, "transfer", gi, pose, goals, task.turn_radius_m, words, tried
        )
        if transfer is not None:
            return PickPlacePlan(g, transit, transfer, tuple(tried), None, approach)
        reason = "no_transfer"
        if not backtrack:
            return PickPlacePlan(g, transit, None, tuple(tried), reason, approach)
    return PickPlacePlan(None, None, None, tuple(tried), reason)


def _holding(
    composite: Callable[[Pose, float], Sequence[Shape]], held: Pose
) -> Callable[[float], Sequence[Shape]]:
    """``opening -> solids`` of the robot holding the object at ``held``."""

    def parts(opening_m: float) -> Sequence[Shape]:
        return composite(held, opening_m)

    return parts


def _placed(shape: Shape, pose: Sequence[float]) -> Shape:
    """A solid given in a body frame moved to the floor pose ``pose``."""
    if isinstance(shape, Box):
        return shape.placed(pose)
    if isinstance(shape, Prism):
        return shape.placed(pose)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    rot = np.array([[c, -s], [s, c]])
    v = shape.vertices_m.copy()
    v[:, :2] = v[:, :2] @ rot.T + np.asarray(pose[:2], dtype=float)
    return Mesh(v, shape.faces, shape.name)
