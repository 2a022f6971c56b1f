"""The manipulation plan as value objects: segments, curve trials and the plan itself.

A ``Plan`` is what the manipulation planner returns and what an executor drives: an ordered
tuple of ``Segment`` (transit, insert, lift, transfer, lower, retreat), each with its
sampled truck poses and motion directions and the fork height and spread it ends at, plus
the diagnostics of everything that was tried (``Trial``: per grasp and per curve, feasible
or the first colliding pose — the thesis's tables 5.2 and 5.3) and the timings. When no
plan exists, ``reason`` says why: ``no_grasp``, ``no_transit`` or ``no_transfer``.

Poses are truck front-axle poses ``(x, y, yaw)`` in metres and radians, yaw along the forks.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from planners.poses import Pose

SEGMENT_KINDS = ("transit", "insert", "lift", "transfer", "lower", "retreat")
#: Why no plan exists (``Plan.reason``).
REASONS = ("no_grasp", "no_transit", "no_transfer")
#: Phases of a ``Trial``: the curves to a pre-grasp pose, the straight fork insertion, the
#: lifting of the pallet at the grasp, the curves to the placement pose, the lowering there,
#: the straight reverse-out, and the searches of the two legs (see ``Trial.search_kind``).
PHASES = (
    "transit",
    "insert",
    "lift",
    "transfer",
    "lower",
    "retreat",
    "transit_search",
    "transfer_search",
)
#: How the note of a detour search's trial begins. The detour search runs beside a chosen
#: free curve that is a long way round (``PlannerConfig.detour_ratio``); every other
#: ``*_search`` trial is the fallback search's, run where no single curve was free.
DETOUR_NOTE_PREFIX = "detour "
#: The kinds of search a ``*_search`` trial records (``Trial.search_kind``).
SEARCH_KINDS = ("fallback", "detour")


def _pose_tuple(q: Sequence[float]) -> Pose:
    return (float(q[0]), float(q[1]), float(q[2]))


@dataclass(frozen=True)
class Segment:
    """One stage of the plan.

    Attributes
    ----------
    kind : ``"transit"``, ``"insert"``, ``"lift"``, ``"transfer"``, ``"lower"`` or
        ``"retreat"``.
    poses : (k, 3) float, truck front-axle poses (x, y, yaw) [m, rad], k >= 1.
    directions : (k,) int8, motion leaving each pose: +1 forward (along the forks), -1
        reverse, 0 in place (lift, lower).
    lift_m : fork (blade underside) height above the floor at the end of the segment [m].
    spread_m : fork spread, centre to centre, during the segment [m].
    length_m : path length driven [m] (0 for lift and lower).
    word : curve word for transit/transfer (``"LSR"``, ``"L+S-R+"``, ``"search"``).
    """

    kind: str
    poses: NDArray[np.float64]
    directions: NDArray[np.int8]
    lift_m: float
    spread_m: float
    length_m: float
    word: str | None = None

    def __post_init__(self) -> None:
        if self.kind not in SEGMENT_KINDS:
            raise ValueError(f"Segment.kind must be one of {SEGMENT_KINDS}, got {self.kind!r}")
        poses = np.array(self.poses, dtype=np.float64).reshape(-1, 3)
        dirs = np.array(self.directions, dtype=np.int8).reshape(-1)
        if poses.shape[0] < 1 or dirs.shape[0] != poses.shape[0]:
            raise ValueError(
                f"Segment: poses (k, 3) and directions (k,) must match, k >= 1; got "
                f"{poses.shape} and {dirs.shape}"
            )
        if not np.isfinite(poses).all():
            raise ValueError("Segment.poses must be finite")
        if not np.isin(dirs, (-1, 0, 1)).all():
            raise ValueError("Segment.directions must be -1, 0 or +1")
        poses.flags.writeable = False
        dirs.flags.writeable = False
        object.__setattr__(self, "poses", poses)
        object.__setattr__(self, "directions", dirs)
        object.__setattr__(self, "lift_m", float(self.lift_m))
        object.__setattr__(self, "spread_m", float(self.spread_m))
        object.__setattr__(self, "length_m", float(self.length_m))

    @property
    def start(self) -> Pose:
        return _pose_tuple(self.poses[0])

    @property
    def end(self) -> Pose:
        return _pose_tuple(self.poses[-1])


@dataclass(frozen=True)
class Trial:
    """One candidate that was checked: a curve, a straight move or a search.

    Attributes
    ----------
    phase : one of ``PHASES``.
    grasp_index : index into ``Plan.grasps`` of the grasp the candidate serves.
    word : curve word (``"LSR"``, ``"L+S-R+"``), ``"S"`` for a straight move,
        ``"lift"`` / ``"lower"`` for the vertical move of the forks, or ``"search"``.
    family : ``"dubins"``, ``"reeds_shepp"``, ``"straight"``, ``"vertical"`` or
        ``"search"``.
    start, goal : (x, y, yaw) the candidate runs between [m, rad].
    length_m : its length [m] (``inf`` for a search that found nothing).
    feasible : every sample free in the C-space.
    first_collision : the first colliding sample (x, y, yaw), or None.
    poses : (k, 3) the samples that were checked (for drawing), possibly empty.
    note : extra detail (a search's outcome, ``"start_in_collision"``…), or "".
    """

    phase: str
    grasp_index: int
    word: str
    family: str
    start: Pose
    goal: Pose
    length_m: float
    feasible: bool
    first_collision: Pose | None
    poses: NDArray[np.float64] = field(default_factory=lambda: np.empty((0, 3)), repr=False)
    note: str = ""

    def __post_init__(self) -> None:
        if self.phase not in PHASES:
            raise ValueError(f"Trial.phase must be one of {PHASES}, got {self.phase!r}")
        poses = np.array(self.poses, dtype=np.float64).reshape(-1, 3)
        poses.flags.writeable = False
        object.__setattr__(self, "poses", poses)
        object.__setattr__(self, "start", _pose_tuple(self.start))
        object.__setattr__(self, "goal", _pose_tuple(self.goal))
        if self.first_collision is not None:
            object.__setattr__(self, "first_collision", _pose_tuple(self.first_collision))

    @property
    def search_kind(self) -> str | None:
        """Which search this trial records: ``"fallback"`` (the search run where no single
        curve was free), ``"detour"`` (the search run beside a free curve that is a long way
        round, its note beginning with ``DETOUR_NOTE_PREFIX``), or None for a trial that
        is no search (a curve, a straight move, a vertical move)."""
        if not self.phase.endswith("_search"):
            return None
        return "detour" if self.note.startswith(DETOUR_NOTE_PREFIX) else "fallback"


@dataclass(frozen=True)
class Plan:
    """A manipulation plan, or the reason there is none.

    Attributes
    ----------
    segments : the ordered segments (empty when ``reason`` is set).
    reason : None, ``"no_grasp"``, ``"no_transit"`` or ``"no_transfer"``.
    grasps : the grasps, best first (objects of the grasp synthesis; each has a truck pose
        and a fork spread).
    tried : every candidate checked, in the order evaluated.
    timings_s : seconds spent in ``cspace``, ``grasps``, ``transit``, ``transfer`` and
        ``total``.
    carried_pallet_pose_in_truck : (x, y, yaw) of the pallet in the truck frame while it is
        carried [m, rad], or None without a transit.
    grasp_index : index into ``grasps`` of the grasp used, or None.
    carried_pallet_z_m : height of the pallet's underside above the floor while carried
        at the carrying lift [m], or None.
    """

    segments: tuple[Segment, ...]
    reason: str | None
    grasps: tuple[Any, ...]
    tried: tuple[Trial, ...]
    timings_s: dict[str, float]
    carried_pallet_pose_in_truck: Pose | None
    grasp_index: int | None = None
    carried_pallet_z_m: float | None = None

    def __post_init__(self) -> None:
        if self.reason is not None and self.reason not in REASONS:
            raise ValueError(f"Plan.reason must be None or one of {REASONS}, got {self.reason!r}")
        if self.reason is None:
            kinds = tuple(s.kind for s in self.segments)
            if kinds != SEGMENT_KINDS:
                raise ValueError(
                    f"Plan: a found plan has the segments {SEGMENT_KINDS}, got {kinds}"
                )
        elif self.segments:
            raise ValueError("Plan: a plan with a reason has no segments")
        object.__setattr__(self, "segments", tuple(self.segments))
        object.__setattr__(self, "grasps", tuple(self.grasps))
        object.__setattr__(self, "tried", tuple(self.tried))
        object.__setattr__(self, "timings_s", {k: float(v) for k, v in self.timings_s.items()})
        if self.carried_pallet_pose_in_truck is not None:
            object.__setattr__(
                self, "carried_pallet_pose_in_truck", _pose_tuple(self.carried_pallet_pose_in_truck)
            )

    @property
    def found(self) -> bool:
        return self.reason is None

    def segment(self, kind: str) -> Segment | None:
        """The segment of a kind, or None."""
        for s in self.segments:
            if s.kind == kind:
                return s
        return None

    @property
    def length_m(self) -> float:
        """Total length driven [m] (``inf`` without a plan)."""
        if not self.found:
            return math.inf
        return float(sum(s.length_m for s in self.segments))

    def trials(self, phase: str) -> tuple[Trial, ...]:
        """The trials of one phase, in the order evaluated."""
        return tuple(t for t in self.tried if t.phase == phase)
