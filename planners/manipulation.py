"""The manipulation planner of the thesis (algorithm 5.2) made real for a forklift.

grasp → transit → insert → lift → transfer → place (lower) → retreat:

1. Transit (alg. 5.2, lines 5–18). For each grasp in quality order: the pre-grasp pose on
   the grasp's approach axis, far enough back that the fork tips are
   ``standoff_clearance_m`` short of the pallet; the straight fork insertion from it to the
   grasp and the lifting of the pallet there (``ManipulationSpaces.insertion`` and
   ``lifting``: the fine test next to the pallet); then the candidate curves from the start
   to the pre-grasp pose, shortest first (Dubins and Reeds–Shepp merged), each accepted
   only if every sample is free in the navigation C-space (``ManipulationSpaces.transit``).
   The first free curve wins.
2. Transfer (lines 22–36). The composite robot (truck + pallet on its forks at carrying
   height) in the scene without that pallet, its C-space by the same FFT code (built by the
   ``ManipulationSpaces`` given); the truck poses that put the pallet on its goal (the goal
   is the pallet's pose, so yaw θ and θ + π both count); the curves from the grasp to them,
   shortest first; the first free one wins. A grasp whose transfer fails gives way to the
   next grasp in quality order.
3. Place and retreat: lower the pallet, reverse straight out until the fork tips are
   ``retreat_clearance_m`` clear of it, checked with the pallet standing at its goal. Where
   that is impossible on the exact goal, the placement may move along the truck's heading
   within the goal's position tolerance (the smallest shift that works).
4. Where no single curve is free, a hybrid A* over the same C-space (``planners.search``)
   to the pre-grasp poses (transit) or the placement poses (transfer), bounded in work
   (expansions), so the plan is a function of the scene and the configuration alone.

Everything checked is recorded as a ``Trial`` (the thesis's tables 5.2 and 5.3). The
planner knows no robot geometry: collision tests come from a ``ManipulationSpaces``; the
forklift adapter builds one from the scene (``forklift_env.scene_planning``). Units: metres,
radians, seconds; poses are truck front-axle poses ``(x, y, yaw)``, yaw along the forks.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from planners import dubins, reeds_shepp
from planners.paths import Path
from planners.plan_records import DETOUR_NOTE_PREFIX, Plan, Segment, Trial
from planners.poses import BoolArray, FloatArray, Pose, compose, relative, wrap_angle
from planners.search import SearchConfig, SearchResult, hybrid_astar
from planners.swept import crossing_poses, lattice_of

CollisionFn = Callable[[FloatArray], BoolArray]

FAMILIES = ("dubins", "reeds_shepp")
_FAMILY_MODULES = {"dubins": dubins, "reeds_shepp": reeds_shepp}
#: Two candidate curves are the same when their non-zero segments agree to this (m).
SAME_CURVE_TOL_M = 1e-6


class GraspLike(Protocol):
    """What the planner reads from a grasp: the truck pose at the grasp and the spread."""

    @property
    def pose(self) -> Sequence[float]: ...

    @property
    def spread_m(self) -> float: ...


class ManipulationSpaces(Protocol):
    """The collision tests of the planner, each a vectorised ``poses (k, 3) -> (k,) bool``
    (True = free), for a fork spread ``spread_m`` (m).

    ``transit``: the empty truck at insertion lift in the whole scene (all pallets standing).
    ``insertion``: the same truck near the task pallet, in the fine C-space of the grasp
    synthesis (the forks entering the pockets). ``transfer``: the truck at carrying lift with
    the pallet on its forks at ``pallet_in_truck`` (pallet pose in the truck frame), in the
    scene without the task pallet. ``placement``: the empty truck at insertion lift with the
    task pallet standing at ``pallet_pose`` (the reverse-out after placing it).
    ``lifting``: the truck raising (or lowering) the pallet on its forks from insertion
    to carrying lift at a standing pose, among every solid but the task pallet (the vertical
    sweep of the forks and the pallet). ``carried_pallet_z_m``: the height of the pallet's
    underside while carried (m).
    """

    def transit(self, spread_m: float) -> CollisionFn: ...

    def insertion(self, spread_m: float) -> CollisionFn: ...

    def transfer(self, pallet_in_truck: Pose, spread_m: float) -> CollisionFn: ...

    def placement(self, pallet_pose: Pose, spread_m: float) -> CollisionFn: ...

    def lifting(self, pallet_in_truck: Pose, spread_m: float) -> CollisionFn: ...

    def carried_pallet_z_m(self, pallet_in_truck: Pose) -> float: ...


@dataclass(frozen=True)
class ManipulationTask:
    """The task: the truck's ``start``, the task pallet's ``pallet_pose`` and its goal pose
    ``goal_pallet_pose`` (x, y, yaw; m, rad), the pallet's ``pallet_size_m`` (length along
    its x, width), the x of the fork tips in the truck frame ``fork_tip_x_m``, the minimum
    turning radius ``turn_radius_m`` of the front-axle centre, the floor ``bounds``
    (xmin, ymin, xmax, ymax), the fork heights ``insert_lift_m`` (transit, insertion,
    after placing) and ``carry_lift_m`` (transfer), ``pallet_symmetry`` the order of the
    load's rotational symmetry (2: a pallet, goal yaw θ or θ + π; 1: an asymmetric load,
    θ only), and ``goal_tolerance_m``, how far the
    pallet may be put down from its goal (the task's position tolerance), all in metres."""

    start: Pose
    pallet_pose: Pose
    goal_pallet_pose: Pose
    pallet_size_m: tuple[float, float]
    fork_tip_x_m: float
    turn_radius_m: float
    bounds: tuple[float, float, float, float]
    insert_lift_m: float
    carry_lift_m: float
    goal_tolerance_m: float = 0.0
    pallet_symmetry: int = 2  # order of the load's rotational symmetry (its goal poses)


@dataclass(frozen=True)
class PlannerConfig:
    """Parameters of the manipulation planner.

    families : curve families tried, merged shortest first (``"dubins"``, ``"reeds_shepp"``).
    curve_step_m : sample spacing along curves (at most half a C-space cell).
    straight_step_m : sample spacing of the insertion and the retreat.
    standoff_clearance_m : gap between the fork tips and the pallet face at the pre-grasp
        pose.
    retreat_clearance_m : gap between the fork tips and the placed pallet at the end of
        the reverse-out (the forks have cleared it).
    placement_offset_step_m, placement_tolerance_fraction : where the exact goal cannot be
        put down and withdrawn from, the placement may shift along the truck's heading in
        steps of ``placement_offset_step_m`` up to this fraction of the goal's position
        tolerance (the smallest shift that works is used).
    search : hybrid A* parameters for the fallback, None to disable it.
    search_budget_expansions : total expansions of the fallback searches of one phase
        (a work budget: the plan never depends on the machine's speed or load).
    max_transfer_attempts : grasps with a transit for which a transfer is tried.
    cusp_cost_m : what a change of direction costs, in metres of driving, when legs and
        plans are compared (each leg is the free curve of least length + cusp cost; the
        plan the grasp whose legs cost least).
    compare_grasps : grasps whose complete plans (by single curves) are compared before
        the cheapest is chosen (grasps in quality order; 1 = the first that works, as in
        the thesis).
    shortcut_curves : curves tried (at most) to shorten a search result: a free curve
        that joins two of its poses at less cost replaces the stretch between them.
    shortcut_keep_m : the first and last metres of a search result that the shortcut pass
        leaves as they are (where the leg leaves the pick-up or enters the placement).
    detour_ratio : a chosen leg whose free curve is longer than this factor times the
        obstacle-free shortest curve between its ends is also searched (the search and its
        shortcut pass, within the phase's budget), and the cheaper of the two is driven
        (``inf``: never). That search prices what the legs are compared by (length, and
        ``cusp_cost_m`` per change of direction; no extra cost for reversing or steering),
        its heuristic unweighted (a lower bound of that cost), so the first path it finds
        is the cheapest at its resolution unless an analytic expansion closed it early;
        it goes on for ``detour_improve_expansions`` more expansions, or until no open
        node can beat the best path.
    tabulate_all : also check every remaining curve of every grasp (and the transfers of
        one grasp per grasp group) after the plan is found, as in tables 5.2/5.3; the plan
        is the same.
    trial_pose_stride : keep every n-th sample of a trial for drawing.
    """

    families: tuple[str, ...] = FAMILIES
    curve_step_m: float = 0.05
    straight_step_m: float = 0.02
    standoff_clearance_m: float = 0.30
    retreat_clearance_m: float = 0.03
    placement_offset_step_m: float = 0.02
    placement_tolerance_fraction: float = 0.8
    search: SearchConfig | None = field(default_factory=SearchConfig)
    search_budget_expansions: int = 6_000
    max_transfer_attempts: int = 4
    cusp_cost_m: float = 1.0
    compare_grasps: int = 3
    shortcut_curves: int = 60
    shortcut_keep_m: float = 1.5
    detour_ratio: float = 1.05
    detour_improve_expansions: int = 1_000
    tabulate_all: bool = False
    trial_pose_stride: int = 4

    def __post_init__(self) -> None:
        if not self.families or any(f not in FAMILIES for f in self.families):
            raise ValueError(
                f"PlannerConfig.families must be a subset of {FAMILIES}, got {self.families!r}"
            )
        if self.search_budget_expansions < 1:
            raise ValueError(
                "PlannerConfig.search_budget_expansions must be >= 1, "
                f"got {self.search_budget_expansions!r}"
            )
        if self.detour_improve_expansions < 0:
            raise ValueError(
                "PlannerConfig.detour_improve_expansions must be >= 0, "
                f"got {self.detour_improve_expansions!r}"
            )
        for name in ("curve_step_m", "straight_step_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"PlannerConfig.{name} must be finite and > 0, got {v!r}")
        for name in ("standoff_clearance_m", "retreat_clearance_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"PlannerConfig.{name} must be finite and >= 0, got {v!r}")
        if not (math.isfinite(self.placement_offset_step_m) and self.placement_offset_step_m > 0.0):
            raise ValueError("PlannerConfig.placement_offset_step_m must be > 0")
        if not 0.0 <= self.placement_tolerance_fraction <= 1.0:
            raise ValueError("PlannerConfig.placement_tolerance_fraction must be in [0, 1]")
        if not (math.isfinite(self.cusp_cost_m) and self.cusp_cost_m >= 0.0):
            raise ValueError(f"PlannerConfig.cusp_cost_m must be >= 0, got {self.cusp_cost_m!r}")
        if self.compare_grasps < 1 or self.shortcut_curves < 0:
            raise ValueError("PlannerConfig: compare_grasps >= 1 and shortcut_curves >= 0")
        if self.max_transfer_attempts < 1 or self.trial_pose_stride < 1:
            raise ValueError(
                "PlannerConfig: max_transfer_attempts and trial_pose_stride must be >= 1"
            )


# --------------------------------------------------------------------------- geometry helpers


def as_pose(q: Sequence[float]) -> Pose:
    return (float(q[0]), float(q[1]), float(q[2]))


def standoff_m(
    grasp_pose: Sequence[float],
    pallet_pose: Sequence[float],
    pallet_size_m: Sequence[float],
    fork_tip_x_m: float,
    clearance_m: float,
) -> float:
    """How far (m) to back off from ``grasp_pose`` along its heading so that the fork tips
    (at ``fork_tip_x_m`` in the truck frame) are ``clearance_m`` short of the pallet (of
    footprint ``pallet_size_m`` at ``pallet_pose``)."""
    hx, hy = 0.5 * float(pallet_size_m[0]), 0.5 * float(pallet_size_m[1])
    rel = relative(grasp_pose, pallet_pose)
    c, s = math.cos(rel[2]), math.sin(rel[2])
    corners_x = [
        rel[0] + c * px - s * py for px, py in ((hx, hy), (-hx, hy), (-hx, -hy), (hx, -hy))
    ]
    return max(0.0, fork_tip_x_m - min(corners_x)) + clearance_m


def straight_poses(q: Sequence[float], distance_m: float, step_m: float) -> FloatArray:
    """(k, 3) poses from ``q`` along its heading by ``distance_m`` (m; negative = reverse),
    at most ``step_m`` apart, both ends included."""
    n = max(1, int(math.ceil(abs(distance_m) / step_m)))
    s = np.linspace(0.0, distance_m, n + 1)
    out = np.empty((n + 1, 3))
    out[:, 0] = q[0] + s * math.cos(q[2])
    out[:, 1] = q[1] + s * math.sin(q[2])
    out[:, 2] = q[2]
    return out


def placement_poses(
    goal_pallet_pose: Sequence[float], pallet_in_truck: Sequence[float], symmetry: int = 2
) -> list[Pose]:
    """The truck poses that put the pallet (carried at ``pallet_in_truck``) on its goal:
    goal ∘ inverse(pallet_in_truck) for each goal yaw of the pallet's rotational symmetry
    of order ``symmetry`` (θ + 2πk / symmetry; a pallet: θ and θ + π; an asymmetric load: θ)."""
    inverse = relative(pallet_in_truck, (0.0, 0.0, 0.0))
    out = []
    for flip in (2.0 * math.pi * k / symmetry for k in range(symmetry)):
        goal = (
            goal_pallet_pose[0],
            goal_pallet_pose[1],
            float(wrap_angle(goal_pallet_pose[2] + flip)),
        )
        out.append(as_pose(compose(goal, inverse)))
    return out


def curve_candidates(
    q0: Sequence[float], q1: Sequence[float], radius_m: float, families: Sequence[str] = FAMILIES
) -> list[tuple[str, Path]]:
    """(family, path) of every candidate curve from ``q0`` to ``q1`` in the given families,
    shortest first; a Reeds–Shepp path that repeats a Dubins one (all forward, same
    segments) is dropped, so each curve is checked once."""
    found: list[tuple[float, int, str, Path]] = []
    for rank, family in enumerate(families):
        for path in _FAMILY_MODULES[family].candidates(q0, q1, radius_m):
            found.append((path.length, rank, family, path))
    found.sort(key=lambda t: (round(t[0], 9), t[1]))
    kept: list[tuple[str, Path]] = []
    keys: list[list[tuple[str, float]]] = []
    for _, _, family, path in found:
        key = [(t, s) for t, s in path.segments if abs(s) > SAME_CURVE_TOL_M]
        if any(
            len(k) == len(key)
            and all(
                a[0] == b[0] and abs(a[1] - b[1]) <= SAME_CURVE_TOL_M
                for a, b in zip(k, key, strict=True)
            )
            for k in keys
        ):
            continue
        keys.append(key)
        kept.append((family, path))
    return kept


#: Samples ``first_collision`` checks first; the rest of the path only when they are free
#: (a curve that collides mostly does so near its start, by the pallet).
FIRST_SAMPLES = 32


def first_collision(collision_fn: CollisionFn, poses: FloatArray) -> int | None:
    """Index of the first colliding pose of the path ``poses`` (k, 3), or None if all are
    free. For a test with a cell lattice (a C-space), a pose also collides when the motion
    into it from the previous pose crosses a cell the C-space calls occupied.

    The first ``FIRST_SAMPLES`` samples (and the cells crossed on the way to them) are
    asked first and the rest only if those are free: the same index as ``free_along`` on
    the whole path, whose flags are exact up to the first collision (the cells crossed are
    those of the whole path, found once).
    """
    q = np.asarray(poses, dtype=float).reshape(-1, 3)
    cells = lattice_of(collision_fn)
    if cells is not None and q.shape[0] > 1:
        extra, arrival = crossing_poses(q, cells)
    else:
        extra, arrival = np.empty((0, 3)), np.empty(0, dtype=np.int64)
    start = 0
    for stop in (min(FIRST_SAMPLES, q.shape[0]), q.shape[0]):
        if stop <= start:
            continue
        free = np.asarray(collision_fn(q[start:stop]), dtype=bool)
        hit = start + int(np.argmin(free)) if not free.all() else None
        lo, hi = np.searchsorted(arrival, [start, stop])  # crossings into these samples
        if hi > lo:
            ok = np.asarray(collision_fn(extra[lo:hi]), dtype=bool)
            if not ok.all():
                crossed = int(arrival[lo + int(np.argmin(ok))])
                hit = crossed if hit is None else min(hit, crossed)
        if hit is not None:
            return hit
        start = stop
    return None


def grasp_group(
    grasp_pose: Sequence[float], pallet_pose: Sequence[float], spread_m: float
) -> tuple[int, int]:
    """The side of the pallet a grasp takes it by (0..3, quarter turns of the truck in the
    pallet frame) and its spread in cm: grasps of one group share a transfer robot up to a
    small offset."""
    rel = relative(pallet_pose, grasp_pose)
    return (int(round(rel[2] / (0.5 * math.pi))) % 4, int(round(100.0 * spread_m)))


# --------------------------------------------------------------------------- the planner


@dataclass
class _Run:
    """Mutable state of one planning run: trials, clocks and the spaces (timed)."""

    task: ManipulationTask
    grasps: Sequence[GraspLike]
    spaces: ManipulationSpaces
    cfg: PlannerConfig
    trials: list[Trial] = field(default_factory=list)
    clock: dict[str, float] = field(default_factory=dict)
    search_used: dict[str, int] = field(default_factory=dict)
    placements: dict[int, list[_Placement]] = field(default_factory=dict)

    @contextmanager
    def timed(self, key: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.clock[key] = self.clock.get(key, 0.0) + time.perf_counter() - t0

    def space(self, getter: Callable[..., CollisionFn], *args: Any) -> CollisionFn:
        """A collision test from the spaces, its construction time counted as C-space time
        (and taken off the phase being timed, see ``plan_manipulation``)."""
        t0 = time.perf_counter()
        fn = getter(*args)
        self.clock["cspace_in_phase"] = (
            self.clock.get("cspace_in_phase", 0.0) + time.perf_counter() - t0
        )
        return fn

    def record(
        self,
        phase: str,
        grasp_index: int,
        word: str,
        family: str,
        start: Sequence[float],
        goal: Sequence[float],
        length_m: float,
        poses: FloatArray,
        collision: int | None,
        note: str = "",
    ) -> Trial:
        keep = poses[:: self.cfg.trial_pose_stride]
        if poses.shape[0] and (keep.shape[0] == 0 or not np.array_equal(keep[-1], poses[-1])):
            keep = np.vstack([keep, poses[-1:]])
        trial = Trial(
            phase=phase,
            grasp_index=grasp_index,
            word=word,
            family=family,
            start=as_pose(start),
            goal=as_pose(goal),
            length_m=float(length_m),
            feasible=collision is None and poses.shape[0] > 0,
            first_collision=None if collision is None else as_pose(poses[collision]),
            poses=keep,
            note=note,
        )
        self.trials.append(trial)
        return trial


@dataclass(frozen=True)
class Leg:
    """A driven path between two poses: sampled poses (k, 3) (m, m, rad), the motion
    direction leaving each pose (k,) (+1 forward, -1 reverse; the last repeats), its
    length (m), its word (a curve's, or ``"search"``) and the index of the goal it ends
    at (among the goals it was planned to)."""

    poses: FloatArray
    directions: NDArray[np.int8]
    length_m: float
    word: str
    goal_index: int

    @property
    def cusps(self) -> int:
        """Changes of direction along the leg."""
        return count_cusps(self.directions)

    def cost(self, cusp_cost_m: float) -> float:
        """Length plus ``cusp_cost_m`` per change of direction (m)."""
        return self.length_m + cusp_cost_m * self.cusps


def count_cusps(directions: NDArray[np.int8]) -> int:
    """Changes of sign in a sequence of motion directions (+1, -1; 0 = standing)."""
    moving = directions[directions != 0]
    return int(np.count_nonzero(moving[1:] != moving[:-1])) if moving.size > 1 else 0


def _leg_from_search(result: SearchResult) -> Leg:
    return Leg(result.poses, result.directions, result.length_m, "search", result.goal_index)


def _searched_leg(run: _Run, result: SearchResult, fn: CollisionFn) -> Leg:
    """The leg of a search result, shortened by ``shortcut``."""
    return shortcut(_leg_from_search(result), fn, run.task.turn_radius_m, run.cfg.families, run.cfg)


def _path_length(poses: FloatArray) -> FloatArray:
    """Cumulative arc length (k,) along sampled poses (k, 3), m (chords)."""
    steps = np.hypot(np.diff(poses[:, 0]), np.diff(poses[:, 1]))
    return np.concatenate([[0.0], np.cumsum(steps)])


def shortcut(
    leg: Leg,
    fn: CollisionFn,
    radius_m: float,
    families: Sequence[str],
    cfg: PlannerConfig,
) -> Leg:
    """Shorten a sampled leg: from each kept pose, the farthest later pose that a free curve
    reaches at less cost (length + cusp cost) than the stretch it replaces, greedily from
    the start; at most ``cfg.shortcut_curves`` curves are checked. Returns the new leg (or
    ``leg`` itself when nothing shorter is free). The ends are the leg's ends exactly."""
    budget = cfg.shortcut_curves
    poses, dirs = leg.poses, leg.directions
    n = poses.shape[0]
    if budget < 1 or n < 3:
        return leg
    s = _path_length(poses)
    # candidate joints: poses about half a metre apart and the cusps, none within
    # ``shortcut_keep_m`` of either end (there the leg leaves or enters a pallet's place,
    # where clearances are tight: the search's straight primitives are kept)
    stride = max(1, int(round(0.5 / max(cfg.curve_step_m, 1e-9))))
    keep = cfg.shortcut_keep_m
    inner = {
        i
        for i in set(range(0, n, stride))
        | {i for i in range(1, n) if dirs[i] != dirs[i - 1] and dirs[i] != 0}
        if keep <= s[i] <= s[-1] - keep
    }
    if len(inner) < 2:
        return leg
    joints = sorted(inner | {0, n - 1})
    first_inner, last_inner = 1, len(joints) - 2
    out_poses: list[FloatArray] = [poses[:1]]
    out_dirs: list[NDArray[np.int8]] = []
    length = 0.0
    i_pos = 0
    used = 0
    changed = False
    while i_pos < len(joints) - 1:
        i = joints[i_pos]
        taken = False
        lo = i_pos + 2 if first_inner <= i_pos < last_inner else len(joints)
        for j_pos in range(last_inner, lo - 1, -1):
            if used >= budget:
                break
            j = joints[j_pos]
            # the changes of direction where the stretch joins what comes before (as driven
            # so far) and after it count too: a curve that starts or ends the other way
            # than its neighbours adds a cusp there
            before = out_dirs[-1][-1:] if out_dirs else dirs[:0]
            after = dirs[j : j + 1] if j < n - 1 else dirs[:0]
            leg_cost = float(s[j] - s[i]) + cfg.cusp_cost_m * count_cusps(
                np.concatenate([before, dirs[i:j], after])
            )
            q0, q1 = as_pose(poses[i]), as_pose(poses[j])
            for _family, path in curve_candidates(q0, q1, radius_m, families)[:2]:
                if path.length + cfg.cusp_cost_m * path.n_cusps >= leg_cost - 1e-6:
                    continue
                used += 1
                samples, sdirs = path.sample_with_direction(cfg.curve_step_m)
                joined = np.concatenate([before, sdirs[:-1].astype(np.int8), after])
                if path.length + cfg.cusp_cost_m * count_cusps(joined) >= leg_cost - 1e-6:
                    continue
                if first_collision(fn, samples) is None:
                    out_poses.append(samples[1:])
                    out_dirs.append(sdirs[:-1].astype(np.int8))
                    length += path.length
                    i_pos = j_pos
                    taken = changed = True
                    break
                if used >= budget:
                    break
            if taken:
                break
        if not taken:
            j = joints[i_pos + 1]
            out_poses.append(poses[i + 1 : j + 1])
            out_dirs.append(dirs[i:j])
            length += float(s[j] - s[i])
            i_pos += 1
    if not changed:
        return leg
    new_poses = np.vstack(out_poses)
    moving = np.concatenate(out_dirs).astype(np.int8)
    new_dirs = np.concatenate([moving, moving[-1:]]).astype(np.int8)
    # the stretches kept are measured by their chords (0.05 m samples: within 1e-4)
    return Leg(new_poses, new_dirs, length, leg.word, leg.goal_index)


def improve_by_search(
    leg: Leg,
    fn: CollisionFn,
    radius_m: float,
    bounds: Sequence[float],
    cfg: PlannerConfig,
    max_expansions: int,
) -> tuple[Leg, SearchResult | None]:
    """``leg`` (a free curve), or a searched and shortcut path between its ends where that
    costs less (length + cusp cost). The search runs only where the curve is longer than
    ``cfg.detour_ratio`` times the obstacle-free shortest curve between the ends (a way
    round the obstacles may then be shorter), within ``max_expansions``. Returns the leg
    driven and the search's result (None where it did not run)."""
    if cfg.search is None or max_expansions < 1 or not math.isfinite(cfg.detour_ratio):
        return leg, None
    start, goal = as_pose(leg.poses[0]), as_pose(leg.poses[-1])
    candidates = curve_candidates(start, goal, radius_m, cfg.families)
    lower = min((p.length for _f, p in candidates), default=math.inf)
    if not leg.length_m > cfg.detour_ratio * lower:
        return leg, None
    scfg = replace(
        cfg.search,
        reverse="reeds_shepp" in cfg.families,
        max_expansions=min(cfg.search.max_expansions, max_expansions),
        reverse_cost=1.0,
        switch_cost_m=cfg.cusp_cost_m,
        steer_cost=0.0,
        heuristic_weight=1.0,
        improve_expansions=cfg.detour_improve_expansions,
    )
    result = hybrid_astar(start, [goal], radius_m, bounds, fn, scfg)
    if not result.found:
        return leg, result
    searched = shortcut(
        Leg(result.poses, result.directions, result.length_m, "search", leg.goal_index),
        fn,
        radius_m,
        cfg.families,
        cfg,
    )
    if searched.cost(cfg.cusp_cost_m) < leg.cost(cfg.cusp_cost_m) - 1e-9:
        return searched, result
    return leg, result


def _improved(run: _Run, phase: str, gi: int, leg: Leg, fn: CollisionFn) -> Leg:
    """``improve_by_search`` within the phase's search budget, the search recorded (a
    ``{phase}_search`` trial whose note begins with ``DETOUR_NOTE_PREFIX``)."""
    left = run.cfg.search_budget_expansions - run.search_used.get(phase, 0)
    out, result = improve_by_search(leg, fn, run.task.turn_radius_m, run.task.bounds, run.cfg, left)
    if result is not None:
        run.search_used[phase] = run.search_used.get(phase, 0) + result.nodes_expanded
        note = (
            f"{DETOUR_NOTE_PREFIX}{result.reason}: {result.nodes_expanded} expansions"
            f"{', driven' if out is not leg else ''}"
        )
        run.record(
            f"{phase}_search",
            gi,
            "search",
            "search",
            as_pose(leg.poses[0]),
            as_pose(leg.poses[-1]),
            out.length_m if out is not leg else result.length_m,
            out.poses if out is not leg else result.poses,
            None,
            note,
        )
    return out


def _grasp_pose(g: GraspLike) -> Pose:
    return as_pose(g.pose)


def _insertion(run: _Run, gi: int) -> tuple[Pose, FloatArray, float, bool]:
    """Pre-grasp pose, insertion samples, standoff distance and whether the grasp can be
    taken: the straight insertion is free (an ``insert`` trial) and so is the lifting of the
    pallet at the grasp (a ``lift`` trial)."""
    t, cfg = run.task, run.cfg
    g = run.grasps[gi]
    pose = _grasp_pose(g)
    d = standoff_m(pose, t.pallet_pose, t.pallet_size_m, t.fork_tip_x_m, cfg.standoff_clearance_m)
    pre = as_pose(compose(pose, (-d, 0.0, 0.0)))
    poses = straight_poses(pre, d, cfg.straight_step_m)
    poses[-1] = pose
    fn = run.space(run.spaces.insertion, float(g.spread_m))
    hit = first_collision(fn, poses)
    run.record("insert", gi, "S", "straight", pre, pose, d, poses, hit)
    if hit is not None:
        return pre, poses, d, False
    return pre, poses, d, _vertical(run, "lift", gi, pose)


def _vertical(run: _Run, phase: str, gi: int, pose: Pose) -> bool:
    """Check (and record) raising or lowering the pallet at a standing truck pose."""
    g = run.grasps[gi]
    pit = as_pose(relative(_grasp_pose(g), run.task.pallet_pose))
    fn = run.space(run.spaces.lifting, pit, float(g.spread_m))
    at = np.asarray([pose], dtype=float)
    hit = first_collision(fn, at)
    run.record(phase, gi, phase, "vertical", pose, pose, 0.0, at, hit)
    return hit is None


def _grasp_usable(run: _Run, gi: int) -> bool:
    """Whether the insertion and the lift of grasp ``gi`` were found free."""
    checks = [t for t in run.trials if t.grasp_index == gi and t.phase in ("insert", "lift")]
    return len(checks) == 2 and all(t.feasible for t in checks)


def _curves(
    run: _Run,
    phase: str,
    gi: int,
    start: Pose,
    goals: Sequence[Pose],
    goal_ids: Sequence[int],
    fn: CollisionFn,
    exhaustive: bool,
) -> Leg | None:
    """Check the candidate curves from ``start`` to any of ``goals`` shortest first; return
    the free one of least cost (length + ``cusp_cost_m`` per cusp): curves are checked
    until the next is longer than the cheapest free one found (all of them are checked
    and recorded if ``exhaustive``)."""
    cfg = run.cfg
    merged: list[tuple[float, int, str, Path, int]] = []
    for goal, gid in zip(goals, goal_ids, strict=True):
        for k, (family, path) in enumerate(
            curve_candidates(start, goal, run.task.turn_radius_m, cfg.families)
        ):
            merged.append((path.length, k, family, path, gid))
    merged.sort(key=lambda m: (round(m[0], 9), m[1]))
    chosen: Leg | None = None
    best = math.inf
    for _, _, family, path, gid in merged:
        if not exhaustive and path.length >= best:
            break
        poses, dirs = path.sample_with_direction(cfg.curve_step_m)
        hit = first_collision(fn, poses)
        run.record(phase, gi, path.word, family, start, path.q1, path.length, poses, hit)
        cost = path.length + cfg.cusp_cost_m * path.n_cusps
        if hit is None and cost < best:
            chosen = Leg(poses, dirs.astype(np.int8), path.length, path.word, gid)
            best = cost
    return chosen


def _search(
    run: _Run,
    phase: str,
    gi: int,
    start: Pose,
    goals: Sequence[Pose],
    fn: CollisionFn,
) -> SearchResult | None:
    cfg = run.cfg
    if cfg.search is None or not goals:
        return None
    left = cfg.search_budget_expansions - run.search_used.get(phase, 0)
    if left < 1:
        return None
    scfg = replace(
        cfg.search,
        reverse="reeds_shepp" in cfg.families,
        max_expansions=min(cfg.search.max_expansions, left),
    )
    result = hybrid_astar(
        start, np.asarray(goals), run.task.turn_radius_m, run.task.bounds, fn, scfg
    )
    run.search_used[phase] = run.search_used.get(phase, 0) + result.nodes_expanded
    goal = goals[result.goal_index] if result.found else goals[0]
    note = f"{result.reason}: {result.nodes_expanded} expansions, {result.nodes_stored} nodes"
    if result.found:
        run.record(
            f"{phase}_search",
            gi,
            "search",
            "search",
            start,
            goal,
            result.length_m,
            result.poses,
            None,
            note,
        )
    else:
        run.trials.append(
            Trial(
                f"{phase}_search",
                gi,
                "search",
                "search",
                start,
                goal,
                math.inf,
                False,
                None,
                note=note,
            )
        )
    return result


@dataclass(frozen=True)
class _Placement:
    """A truck pose that puts the pallet down (within the goal's tolerance) and whose
    lowering and straight reverse-out are free."""

    pose: Pose
    offset_m: float
    retreat: FloatArray
    retreat_m: float


def placement_offsets(tolerance_m: float, step_m: float) -> list[float]:
    """Shifts (m) of the placement along the truck's heading, tried in order of size:
    0, then ±step, ±2·step… up to ``tolerance_m``."""
    out = [0.0]
    k = 1
    while k * step_m <= tolerance_m + 1e-12:
        out += [k * step_m, -k * step_m]
        k += 1
    return out


def _placements(run: _Run, gi: int) -> list[_Placement]:
    """The placements of grasp ``gi`` closest to the goal: the exact goal (both yaws) if
    one of them can be put down and withdrawn from, else the smallest shift along the
    heading (within the goal tolerance) that can; cached per grasp, every check recorded."""
    if gi in run.placements:
        return run.placements[gi]
    t, cfg = run.task, run.cfg
    g = run.grasps[gi]
    pose = _grasp_pose(g)
    spread = float(g.spread_m)
    pit = as_pose(relative(pose, t.pallet_pose))
    d = standoff_m(pose, t.pallet_pose, t.pallet_size_m, t.fork_tip_x_m, cfg.retreat_clearance_m)
    tolerance = cfg.placement_tolerance_fraction * t.goal_tolerance_m
    exact = placement_poses(t.goal_pallet_pose, pit, t.pallet_symmetry)
    found: list[_Placement] = []
    offsets = placement_offsets(tolerance, cfg.placement_offset_step_m)
    for i, offset in enumerate(offsets):
        for base in exact:
            place = as_pose(compose(base, (offset, 0.0, 0.0)))
            if not _vertical(run, "lower", gi, place):
                continue
            poses = straight_poses(place, -d, cfg.straight_step_m)
            fn_p = run.space(run.spaces.placement, as_pose(compose(place, pit)), spread)
            hit = first_collision(fn_p, poses)
            run.record("retreat", gi, "S", "straight", place, poses[-1], d, poses, hit)
            if hit is None:
                found.append(_Placement(place, offset, poses, d))
        # a shift and its opposite are one tier; stop at the first tier that has one
        if found and (i == 0 or i % 2 == 0):
            break
    run.placements[gi] = found
    return found


def _transfer(
    run: _Run, gi: int, exhaustive: bool, use_curves: bool = True, use_search: bool = False
) -> tuple[Leg, _Placement, Pose] | None:
    """The transfer from grasp ``gi``: (leg, placement, pallet pose in the truck) or None.
    The placements (lowering and reverse-out) are checked first (once per grasp); then the
    curves (``use_curves``) and the fallback search (``use_search``) to them."""
    t = run.task
    g = run.grasps[gi]
    pose = _grasp_pose(g)
    spread = float(g.spread_m)
    pit = as_pose(relative(pose, t.pallet_pose))
    places = _placements(run, gi)
    if not places:
        return None
    fn_t = run.space(run.spaces.transfer, pit, spread)
    goals = [p.pose for p in places]
    ids = list(range(len(places)))
    leg = _curves(run, "transfer", gi, pose, goals, ids, fn_t, exhaustive) if use_curves else None
    if leg is None and use_search:
        result = _search(run, "transfer", gi, pose, goals, fn_t)
        if result is not None and result.found:
            leg = _searched_leg(run, result, fn_t)
    if leg is None:
        return None
    return leg, places[leg.goal_index], pit


def _assemble(
    run: _Run,
    gi: int,
    transit: Leg,
    insert_poses: FloatArray,
    standoff: float,
    transfer: tuple[Leg, _Placement, Pose],
) -> Plan:
    t = run.task
    g = run.grasps[gi]
    spread = float(g.spread_m)
    pose = _grasp_pose(g)
    leg, place, pit = transfer
    n_in, n_out = insert_poses.shape[0], place.retreat.shape[0]
    lift, carry = t.insert_lift_m, t.carry_lift_m
    segments = (
        Segment(
            "transit",
            transit.poses,
            transit.directions,
            lift,
            spread,
            transit.length_m,
            transit.word,
        ),
        Segment("insert", insert_poses, np.ones(n_in, dtype=np.int8), lift, spread, standoff),
        Segment("lift", np.asarray([pose]), np.zeros(1, dtype=np.int8), carry, spread, 0.0),
        Segment("transfer", leg.poses, leg.directions, carry, spread, leg.length_m, leg.word),
        Segment("lower", np.asarray([place.pose]), np.zeros(1, dtype=np.int8), lift, spread, 0.0),
        Segment(
            "retreat", place.retreat, -np.ones(n_out, dtype=np.int8), lift, spread, place.retreat_m
        ),
    )
    return _finish(run, segments, None, gi, pit)


def _finish(
    run: _Run,
    segments: tuple[Segment, ...],
    reason: str | None,
    gi: int | None,
    pit: Pose | None,
) -> Plan:
    z = run.spaces.carried_pallet_z_m(pit) if pit is not None else None
    return Plan(
        segments=segments,
        reason=reason,
        grasps=tuple(run.grasps),
        tried=tuple(run.trials),
        timings_s={},
        carried_pallet_pose_in_truck=pit,
        grasp_index=gi,
        carried_pallet_z_m=z,
    )


def plan_manipulation(
    task: ManipulationTask,
    grasps: Sequence[GraspLike],
    spaces: ManipulationSpaces,
    config: PlannerConfig | None = None,
    prior_timings_s: Mapping[str, float] | None = None,
) -> Plan:
    """Algorithm 5.2 for a forklift: grasp → transit → insert → lift → transfer → lower →
    retreat.

    ``grasps`` are the grasps best first (each with a truck ``pose`` and ``spread_m``);
    ``spaces`` gives the collision tests (see ``ManipulationSpaces``). ``prior_timings_s``
    carries the ``cspace`` and ``grasps`` seconds spent before the call (the C-spaces the
    planner asks ``spaces`` for are added to ``cspace``). Returns a ``Plan``; when there is
    none its ``reason`` is ``no_grasp`` (no grasps), ``no_transit`` (no grasp reachable
    with a free insertion) or ``no_transfer`` (no reachable grasp can be taken to the goal).
    """
    cfg = config or PlannerConfig()
    t_start = time.perf_counter()
    run = _Run(task, grasps, spaces, cfg)
    prior = dict(prior_timings_s or {})
    plan: Plan | None = None
    reached_any = False

    if not grasps:
        plan = _finish(run, (), "no_grasp", None, None)
    else:
        plan, reached = _plan_with_curves(run)
        reached_any = bool(reached)
        if plan is None and reached:
            plan = _plan_with_transfer_search(run, reached)
        if plan is None and not reached:
            plan, reached_any = _plan_with_search(run)
        if plan is None:
            plan = _finish(run, (), "no_transfer" if reached_any else "no_transit", None, None)
        elif cfg.tabulate_all:
            _tabulate(run, plan)
            plan = replace(plan, tried=tuple(run.trials))

    in_phase = run.clock.get("cspace_in_phase", 0.0)
    timings = {
        "cspace": prior.get("cspace", 0.0) + in_phase,
        "grasps": prior.get("grasps", 0.0),
        "transit": run.clock.get("transit", 0.0) - run.clock.get("cspace_transit", 0.0),
        "transfer": run.clock.get("transfer", 0.0) - run.clock.get("cspace_transfer", 0.0),
    }
    timings["total"] = (
        prior.get("cspace", 0.0) + prior.get("grasps", 0.0) + time.perf_counter() - t_start
    )
    return replace(plan, timings_s=timings)


@contextmanager
def _phase(run: _Run, name: str) -> Iterator[None]:
    """Time a phase; the C-space construction inside it is booked as ``cspace``."""
    before = run.clock.get("cspace_in_phase", 0.0)
    with run.timed(name):
        yield
    run.clock[f"cspace_{name}"] = (
        run.clock.get(f"cspace_{name}", 0.0) + run.clock.get("cspace_in_phase", 0.0) - before
    )


_Reached = tuple[int, "Leg", FloatArray, float]


def _plan_with_curves(run: _Run) -> tuple[Plan | None, list[_Reached]]:
    """Lines 5–36 of algorithm 5.2 with curves only: grasps in quality order, the cheapest
    free transit curve, then the transfer curves; the complete plans of up to
    ``compare_grasps`` grasps are compared and the one of least driving cost (length +
    cusp cost of both legs) wins. The grasps reached are returned for the fallback search."""
    cfg = run.cfg
    reached: list[_Reached] = []
    complete: list[tuple[float, int, Leg, FloatArray, float, tuple[Leg, _Placement, Pose]]] = []
    for gi in range(len(run.grasps)):
        if len(complete) >= cfg.compare_grasps:
            break
        g = run.grasps[gi]
        with _phase(run, "transit"):
            pre, insert_poses, d, insert_free = _insertion(run, gi)
            leg = None
            if insert_free:
                fn = run.space(run.spaces.transit, float(g.spread_m))
                leg = _curves(
                    run,
                    "transit",
                    gi,
                    as_pose(run.task.start),
                    [pre],
                    [0],
                    fn,
                    cfg.tabulate_all,
                )
        if leg is None:
            continue
        reached.append((gi, leg, insert_poses, d))
        if len(reached) > cfg.max_transfer_attempts:
            continue
        best = min((c[0] for c in complete), default=math.inf)
        if leg.cost(cfg.cusp_cost_m) >= best:
            continue  # its transit alone costs more than a whole plan already found
        with _phase(run, "transfer"):
            transfer = _transfer(run, gi, cfg.tabulate_all)
        if transfer is not None:
            cost = leg.cost(cfg.cusp_cost_m) + transfer[0].cost(cfg.cusp_cost_m)
            complete.append((cost, gi, leg, insert_poses, d, transfer))
    if not complete:
        return None, reached
    _, gi, leg, insert_poses, d, transfer = min(complete, key=lambda c: (c[0], c[1]))
    g = run.grasps[gi]
    with _phase(run, "transit"):
        leg = _improved(run, "transit", gi, leg, run.space(run.spaces.transit, float(g.spread_m)))
    with _phase(run, "transfer"):
        t_leg, place, pit = transfer
        fn = run.space(run.spaces.transfer, pit, float(g.spread_m))
        transfer = (_improved(run, "transfer", gi, t_leg, fn), place, pit)
    return _assemble(run, gi, leg, insert_poses, d, transfer), reached


def _plan_with_transfer_search(run: _Run, reached: Sequence[_Reached]) -> Plan | None:
    """Transit by a curve, transfer by the fallback search (grasps in quality order)."""
    for gi, leg, insert_poses, d in reached[: run.cfg.max_transfer_attempts]:
        with _phase(run, "transfer"):
            transfer = _transfer(run, gi, False, use_curves=False, use_search=True)
        if transfer is not None:
            return _assemble(run, gi, leg, insert_poses, d, transfer)
    return None


def _plan_with_search(run: _Run) -> tuple[Plan | None, bool]:
    """Transit by search: per spread, one multi-goal search to the pre-grasp poses of the
    grasps with a free insertion (groups in the order of their best grasp)."""
    if run.cfg.search is None:
        return None, False
    free_inserts: dict[int, tuple[Pose, FloatArray, float]] = {}
    for trial_gi in range(len(run.grasps)):
        ins = [t for t in run.trials if t.phase == "insert" and t.grasp_index == trial_gi]
        if ins and _grasp_usable(run, trial_gi):
            g = run.grasps[trial_gi]
            pose = _grasp_pose(g)
            pre = ins[0].start
            d = ins[0].length_m
            poses = straight_poses(pre, d, run.cfg.straight_step_m)
            poses[-1] = pose
            free_inserts[trial_gi] = (pre, poses, d)
    groups: dict[int, list[int]] = {}
    for gi in free_inserts:
        groups.setdefault(int(round(100.0 * float(run.grasps[gi].spread_m))), []).append(gi)
    reached = False
    attempts = 0
    for members in sorted(groups.values(), key=lambda m: m[0]):
        spread = float(run.grasps[members[0]].spread_m)
        with _phase(run, "transit"):
            fn = run.space(run.spaces.transit, spread)
            result = _search(
                run,
                "transit",
                members[0],
                as_pose(run.task.start),
                [free_inserts[m][0] for m in members],
                fn,
            )
        if result is None or not result.found:
            continue
        reached = True
        gi = members[result.goal_index]
        pre, insert_poses, d = free_inserts[gi]
        with _phase(run, "transit"):
            leg = _searched_leg(run, result, fn)
        with _phase(run, "transfer"):
            transfer = _transfer(run, gi, False, use_curves=True, use_search=True)
        if transfer is not None:
            return _assemble(run, gi, leg, insert_poses, d, transfer), True
        attempts += 1
        if attempts >= run.cfg.max_transfer_attempts:
            break
    return None, reached


def _tabulate(run: _Run, plan: Plan) -> None:
    """Complete the tables 5.2/5.3 without changing the plan: every curve of the grasps the
    planner did not reach, and the transfer curves from one grasp of each group (the side
    of the pallet and the spread) that has a free transit."""
    start = as_pose(run.task.start)
    for gi in range(len(run.grasps)):
        if any(t.grasp_index == gi and t.phase == "insert" for t in run.trials):
            continue
        g = run.grasps[gi]
        with _phase(run, "transit"):
            pre, _, _, usable = _insertion(run, gi)
            if usable:
                fn = run.space(run.spaces.transit, float(g.spread_m))
                _curves(run, "transit", gi, start, [pre], [0], fn, True)
    groups_done = {
        grasp_group(
            _grasp_pose(run.grasps[t.grasp_index]),
            run.task.pallet_pose,
            float(run.grasps[t.grasp_index].spread_m),
        )
        for t in run.trials
        if t.phase in ("transfer", "transfer_search", "retreat", "lower")
    }
    for gi in range(len(run.grasps)):
        g = run.grasps[gi]
        group = grasp_group(_grasp_pose(g), run.task.pallet_pose, float(g.spread_m))
        transit_free = any(
            t.grasp_index == gi and t.phase == "transit" and t.feasible for t in run.trials
        )
        if group in groups_done or not transit_free or not _grasp_usable(run, gi):
            continue
        groups_done.add(group)
        with _phase(run, "transfer"):
            _transfer(run, gi, True)
