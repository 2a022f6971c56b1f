"""The manipulation planner run on a scene: ``plan_scene``, its JSON and its picture.

The planner itself is ``planners.manipulation`` (``plan_manipulation``); what it returns is
``planners.plan_records.Plan``. This module builds its inputs from a scene.

``plan_scene(scene)`` builds the planner's inputs from the scene and runs
``planners.manipulation.plan_manipulation`` (algorithm 5.2 made real):

- **grasps**: the synthesis of the ``grasps`` command (``forklift_env.grasping``:
  ``planners.pallet_grasps`` on a fine local grid round the task pallet, the truck at
  insertion lift, every other solid), so both commands give the same grasps;
- **navigation C-spaces** (``planners.collision.build_cspace``, FFT, height bands, sound
  margins) on the whole floor at the scene's resolution with ``N_THETA`` orientations:
  the empty truck at insertion lift among every solid (transit), and the truck at carrying
  lift with the pallet on its forks among every solid but that pallet (transfer, one per
  pallet pose in the truck frame);
- **exact box tests** (``BoxCollisionTest``: the truck's and the pallet's boxes against the
  scene's boxes, 3-D) for the straight moves next to a pallet, where the forks run inside
  the pockets: the insertion, the lifting and lowering of the pallet (the vertical sweep of
  the forks and the pallet) and the reverse-out after placing, all kept on the floor.
  The transit and transfer tests are exact where the 0.1 m C-space is unsure: wherever a
  curve (a single curve, an analytic expansion of the search, a shortcut) passes, a sample
  the C-space rejects is decided by the exact test. The search's motion primitives use the
  C-space alone, refined near the pick-up and the placement (``SITE_RADIUS_M``), where a
  pallet may stand a hand's width from its neighbours.

``plan_to_dict`` gives the JSON of the ``plan`` command and ``draw_plan`` a
picture in the style of the thesis's figures 5.23–5.30. Units: metres, radians, seconds.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from forklift_env.grasping import scene_grasp_synthesis
from forklift_env.models import ForkliftSpec, PalletModel
from forklift_env.scene import Scene, SceneError, solids_overlap
from planners.box_collision import BoxCollisionTest, convex_hull, kept_box_test
from planners.collision import CSpace, build_cspace
from planners.geometry import Box, Mesh, Solid, boxes_placed
from planners.manipulation import ManipulationTask, PlannerConfig, plan_manipulation
from planners.pallet_grasps import forklift_bands
from planners.plan_records import Plan, Segment, Trial
from planners.poses import BoolArray, FloatArray, Pose, compose, relative, wrap_angle
from planners.raster import Grid
from planners.swept import CellLattice

#: Orientations of the navigation C-spaces (θ_m = -π + m 2π/M), the thesis's M = 256: with
#: 128 the sound margins make about 11 % of the poses called occupied actually free, with
#: 256 under 10 %.
N_THETA = 256
#: Safety distance (m) by which the truck is grown in the navigation C-spaces.
CSPACE_CLEARANCE_M = 0.01
#: Radius (m) around the pick-up and placement poses where the exact test refines the
#: navigation C-space of the transfer.
SITE_RADIUS_M = 2.5
#: Doubtful samples of a path settled by the exact test per call, in path order.
EXACT_CHUNK = 16


# --------------------------------------------------------------------------- the bodies


def entry_side(pallet_in_truck: Sequence[float]) -> str:
    """``"short"`` when the forks run along the pallet's length (x) axis (for an EPAL they
    enter by an 800 mm side), else ``"long"``."""
    return (
        "short"
        if abs(math.cos(pallet_in_truck[2])) >= abs(math.sin(pallet_in_truck[2]))
        else "long"
    )


def pallet_underside_z_m(
    truck: ForkliftSpec, pallet: PalletModel, pallet_in_truck: Sequence[float], lift_m: float
) -> float:
    """Height (m) of the underside of ``pallet`` when the forks of ``truck`` at ``lift_m``
    carry it: it rests on the blades' top faces by the top of its pockets, or on the floor."""
    top = pallet.pocket_height_m(entry_side(pallet_in_truck))[1]
    return max(0.0, lift_m + truck.fork_thickness_m - top)


def canonical_pallet_pose(pallet_in_truck: Sequence[float], half_turn: bool = True) -> Pose:
    """The pallet pose rounded to 1e-9 (a cache key), with its yaw in [-pi/2, pi/2) when the
    pallet is the same body after a half turn (``half_turn``; every shipped pallet is)."""
    yaw = float(pallet_in_truck[2])
    yaw = (yaw + 0.5 * math.pi) % math.pi - 0.5 * math.pi if half_turn else wrap_angle(yaw)
    return (round(float(pallet_in_truck[0]), 9), round(float(pallet_in_truck[1]), 9), round(yaw, 9))


def carried_parts(
    truck: ForkliftSpec, pallet: PalletModel, pallet_in_truck: Sequence[float], spread_m: float
) -> list[Box]:
    """The composite robot of the transfer: the truck at carrying lift and the pallet on
    its forks (pallet boxes placed at ``pallet_in_truck``), truck frame, m."""
    z = pallet_underside_z_m(truck, pallet, pallet_in_truck, truck.carry_lift_m)
    load = boxes_placed(pallet.boxes(), pallet_in_truck, z_offset_m=z)
    return truck.parts(truck.carry_lift_m, spread_m) + load


def lift_sweep_parts(
    truck: ForkliftSpec, pallet: PalletModel, pallet_in_truck: Sequence[float], spread_m: float
) -> list[Box]:
    """The truck and the pallet while the forks rise from insertion to carrying lift: every
    part that moves (forks, carriage, backrest; the pallet) as the box spanning its whole
    vertical travel, truck frame, m."""
    low = truck.parts(truck.insert_lift_m, spread_m)
    high = truck.parts(truck.carry_lift_m, spread_m)
    out = [_vertical_union(a, b) for a, b in zip(low, high, strict=True)]
    z = pallet_underside_z_m(truck, pallet, pallet_in_truck, truck.carry_lift_m)
    for b in boxes_placed(pallet.boxes(), pallet_in_truck):
        out.append(
            _vertical_union(
                b,
                Box((b.center_m[0], b.center_m[1], b.center_m[2] + z), b.size_m, b.yaw_rad, b.name),
            )
        )
    return out


def _vertical_union(a: Box, b: Box) -> Box:
    """The box covering ``a`` and ``b``, the same box at two heights."""
    z0, z1 = min(a.z_min_m, b.z_min_m), max(a.z_max_m, b.z_max_m)
    return Box(
        (a.center_m[0], a.center_m[1], 0.5 * (z0 + z1)),
        (a.size_m[0], a.size_m[1], z1 - z0),
        a.yaw_rad,
        a.name,
    )


# --------------------------------------------------------------------------- the spaces


@dataclass(frozen=True)
class _Site:
    """A place where exact checks refine the C-space: samples within ``radius_m``."""

    xy: tuple[float, float]
    radius_m: float


class SceneSpaces:
    """The ``ManipulationSpaces`` of a scene (see the module docstring); C-spaces are
    built on first use and kept, their construction time added to ``cspace_s``."""

    def __init__(self, scene: Scene, n_theta: int = N_THETA):
        self.scene = scene
        self.truck = scene.forklift.model
        self.pallet = scene.task_pallet.model
        self.n_theta = int(n_theta)
        self.grid = Grid.covering(scene.bounds, scene.resolution_m)
        task_id = scene.task.pallet
        others: list[Solid] = list(scene.obstacle_solids())
        for p in scene.pallets:
            if p.movable and p.id != task_id:
                others.extend(p.boxes())
        self.others = others  # every solid but the task pallet
        self.pallet_boxes: list[Solid] = list(scene.task_pallet.boxes())
        self._transit: dict[float, CSpace] = {}
        self._transfer: dict[tuple[Pose, float], CSpace] = {}
        self._exact: dict[tuple[object, ...], BoxCollisionTest] = {}
        self.cspace_s = 0.0
        self.sites: list[_Site] = []

    def _build(
        self, robot: Callable[[float], Sequence[Box]], solids: Sequence[Solid], spread: float
    ) -> CSpace:
        t0 = time.perf_counter()
        parts = list(robot(spread))
        cs = build_cspace(
            parts,
            list(solids),
            self.grid,
            self.n_theta,
            (spread,),
            forklift_bands(parts),
            clearance_m=CSPACE_CLEARANCE_M,
        )
        self.cspace_s += time.perf_counter() - t0
        return cs

    def transit_cspace(self, spread_m: float) -> CSpace:
        key = round(float(spread_m), 9)
        if key not in self._transit:
            self._transit[key] = self._build(
                lambda s: self.truck.parts(self.truck.insert_lift_m, s),
                self.others + self.pallet_boxes,
                key,
            )
        return self._transit[key]

    def transfer_cspace(self, pallet_in_truck: Pose, spread_m: float) -> CSpace:
        key = (
            canonical_pallet_pose(pallet_in_truck, self.pallet.half_turn_symmetric),
            round(float(spread_m), 9),
        )
        if key not in self._transfer:
            pit = key[0]
            self._transfer[key] = self._build(
                lambda s: carried_parts(self.truck, self.pallet, pit, s), self.others, key[1]
            )
        return self._transfer[key]

    def _box_test(
        self,
        key: tuple[object, ...],
        robot: Callable[[], Sequence[Box]],
        solids: Callable[[], list],
    ) -> BoxCollisionTest:
        """The exact test ``kept_box_test(robot(), solids())`` of ``key``, asked once per key
        (a plan asks for the same tests many times; building their cache key costs more than
        this look-up)."""
        test = self._exact.get(key)
        if test is None:
            test = kept_box_test(robot(), solids(), bounds=self.scene.bounds)
            self._exact[key] = test
        return test

    def _empty_truck_test(self, spread_m: float) -> BoxCollisionTest:
        """The empty truck at insertion lift among every solid, exactly."""
        return self._box_test(
            ("empty", float(spread_m)),
            lambda: self.truck.parts(self.truck.insert_lift_m, spread_m),
            lambda: self.others + self.pallet_boxes,
        )

    def transit(self, spread_m: float) -> Callable[[FloatArray], BoolArray]:
        cs = self.transit_cspace(spread_m)
        exact = self._empty_truck_test(spread_m)
        return _Refined(cs.are_free, exact.are_free, None, (), cells=cs.cells)

    def insertion(self, spread_m: float) -> Callable[[FloatArray], BoolArray]:
        return self._empty_truck_test(spread_m)

    def transfer(self, pallet_in_truck: Pose, spread_m: float) -> Callable[[FloatArray], BoolArray]:
        cs = self.transfer_cspace(pallet_in_truck, spread_m)
        exact = self._box_test(
            ("carried", tuple(float(v) for v in pallet_in_truck), float(spread_m)),
            lambda: carried_parts(self.truck, self.pallet, pallet_in_truck, spread_m),
            lambda: self.others,
        )
        pallet_pose = self.scene.task_pallet.pose
        grasp = compose(pallet_pose, relative(pallet_in_truck, (0.0, 0.0, 0.0)))
        goal = self.scene.task.goal
        sites = [_Site((grasp[0], grasp[1]), SITE_RADIUS_M)]
        inverse = relative(pallet_in_truck, (0.0, 0.0, 0.0))
        for flip in (0.0, math.pi):
            place = compose((goal[0], goal[1], goal[2] + flip), inverse)
            sites.append(_Site((place[0], place[1]), SITE_RADIUS_M))
        return _Refined(cs.are_free, exact.are_free, None, tuple(sites), cells=cs.cells)

    def placement(self, pallet_pose: Pose, spread_m: float) -> Callable[[FloatArray], BoolArray]:
        def solids() -> list[Solid]:
            return self.others + list(boxes_placed(self.pallet.boxes(), pallet_pose))

        return self._box_test(
            ("placed", tuple(float(v) for v in pallet_pose), float(spread_m)),
            lambda: self.truck.parts(self.truck.insert_lift_m, spread_m),
            solids,
        )

    def lifting(self, pallet_in_truck: Pose, spread_m: float) -> Callable[[FloatArray], BoolArray]:
        return self._box_test(
            ("lifting", tuple(float(v) for v in pallet_in_truck), float(spread_m)),
            lambda: lift_sweep_parts(self.truck, self.pallet, pallet_in_truck, spread_m),
            lambda: self.others,
        )

    def carried_pallet_z_m(self, pallet_in_truck: Pose) -> float:
        return pallet_underside_z_m(
            self.truck, self.pallet, pallet_in_truck, self.truck.carry_lift_m
        )


@dataclass(frozen=True)
class _Refined:
    """A path test exact where the C-space is unsure: free where the C-space says so (it is
    sound: free there is free in 3-D); where it says occupied — a cell it cannot call free
    within its sound margin — the exact box-against-box test decides, within ``sites``
    (None: everywhere a path passes).

    Called on the samples of one path in order, it settles the doubtful samples exactly in
    chunks, in path order, and stops at the first chunk with a real collision: the flags
    are exact up to the first colliding sample; later doubtful samples are reported
    occupied unchecked (so ``.all()`` and the first collision are exact; ``one_path=False``
    settles every doubtful sample, for many paths at once). ``primitives``
    is the cheaper test the search's motion primitives use (exact only within
    ``primitive_sites``; analytic curves, single curves and shortcuts use the full test).
    ``cells`` is the C-space's lattice, so that the planner also checks the cells a path
    passes through between its samples (``planners.swept``).
    """

    coarse: Callable[[FloatArray], BoolArray]
    exact: Callable[[FloatArray], BoolArray]
    sites: Sequence[_Site] | None
    primitive_sites: Sequence[_Site] = ()
    one_path: bool = True
    cells: CellLattice | None = None

    def __call__(self, poses: FloatArray) -> BoolArray:
        q = np.asarray(poses, dtype=float).reshape(-1, 3)
        free = np.asarray(self.coarse(q), dtype=bool).copy()
        doubt = ~free
        if doubt.any():
            if self.sites is not None:
                near = np.zeros(q.shape[0], dtype=bool)
                for s in self.sites:
                    near |= np.hypot(q[:, 0] - s.xy[0], q[:, 1] - s.xy[1]) <= s.radius_m
                doubt &= near
            ask = np.flatnonzero(doubt)
            for k in range(0, ask.size, EXACT_CHUNK):
                chunk = ask[k : k + EXACT_CHUNK]
                ok = np.asarray(self.exact(q[chunk]), dtype=bool)
                free[chunk] = ok
                if self.one_path and not ok.all():
                    free[ask[k + EXACT_CHUNK :]] = False
                    break
        return free

    @property
    def primitives(self) -> Callable[[FloatArray], BoolArray]:
        """The test for the search's motion primitives: the C-space, refined only near the
        ``primitive_sites`` (the exact test costs about a millisecond a pose)."""
        return _Refined(
            self.coarse, self.exact, tuple(self.primitive_sites), one_path=False, cells=self.cells
        )


# --------------------------------------------------------------------------- planning


def _check_scene(scene: Scene) -> None:
    """The errors of the planner's input (load_scene checks them too): a task pallet that
    is missing or fixed, a goal off the floor, a start in collision."""
    try:
        pallet = scene.task_pallet
    except KeyError:
        raise SceneError(f"task.pallet: no pallet with id {scene.task.pallet!r}") from None
    if not pallet.movable:
        raise SceneError(f"task.pallet: pallet {pallet.id!r} is not movable")
    xmin, ymin, xmax, ymax = scene.bounds
    corners = np.vstack(
        [b.footprint() for b in boxes_placed(pallet.model.boxes(), scene.task.goal)]
    )
    if (
        corners[:, 0].min() < xmin
        or corners[:, 1].min() < ymin
        or corners[:, 0].max() > xmax
        or corners[:, 1].max() > ymax
    ):
        raise SceneError(
            f"task.goal: the pallet at {list(scene.task.goal)} reaches outside the floor {list(scene.bounds)}"
        )
    model = scene.forklift.model
    truck = boxes_placed(model.parts(model.insert_lift_m, model.spread_min_m), scene.forklift.pose)
    solids: list[Solid] = list(scene.obstacle_solids())
    for p in scene.pallets:
        if p.movable:
            solids.extend(p.boxes())
    if solids_overlap(truck, solids):
        raise SceneError(
            f"forklift.pose: the forklift at {list(scene.forklift.pose)} is in collision"
        )


def manipulation_task(scene: Scene) -> ManipulationTask:
    """The planner's task of a scene (its truck and task pallet models)."""
    truck, pallet = scene.forklift.model, scene.task_pallet.model
    return ManipulationTask(
        start=scene.forklift.pose,
        pallet_pose=scene.task_pallet.pose,
        goal_pallet_pose=scene.task.goal,
        pallet_size_m=(pallet.length_m, pallet.width_m),
        fork_tip_x_m=truck.fork_tip_x_m,
        turn_radius_m=scene.forklift.min_turn_radius_m,
        bounds=scene.bounds,
        insert_lift_m=truck.insert_lift_m,
        carry_lift_m=truck.carry_lift_m,
        pallet_symmetry=2 if pallet.half_turn_symmetric else 1,
        goal_tolerance_m=scene.task.tolerance_position_m,
    )


def plan_scene(
    scene: Scene, config: PlannerConfig | None = None, *, n_theta: int = N_THETA
) -> Plan:
    """Grasps, transit, insertion, lift, transfer, lowering and retreat for the scene's task.

    ``config`` tunes the planner (curve families, fallback search, full tables);
    ``n_theta`` is the number of orientations of the navigation C-spaces. Raises
    ``SceneError`` naming the field for a fixed or missing task pallet, a goal outside the
    floor or a start in collision; an infeasible task is a ``Plan`` with a ``reason``.
    Timings: ``grasps`` is the whole grasp synthesis (its local C-space included),
    ``cspace`` the navigation C-spaces, ``transit`` and ``transfer`` the curve checks and
    searches.
    """
    t0 = time.perf_counter()
    _check_scene(scene)
    spaces = SceneSpaces(scene, n_theta)
    synthesis = scene_grasp_synthesis(scene, spaces.others)
    t_grasps = time.perf_counter() - t0
    plan = plan_manipulation(
        manipulation_task(scene),
        synthesis.grasps,
        spaces,
        config,
        {"grasps": t_grasps, "cspace": 0.0},
    )
    return replace(plan, timings_s={**plan.timings_s, "total": time.perf_counter() - t0})


# --------------------------------------------------------------------------- JSON


def _num(v: float, digits: int = 4) -> float | None:
    """``v`` rounded (``+ 0.0`` turns a rounded -0.0 into 0.0), None if not finite."""
    return round(float(v), digits) + 0.0 if math.isfinite(v) else None


def _pose_list(q: Sequence[float] | None, digits: int = 4) -> list[float] | None:
    if q is None:
        return None
    return [round(float(v), digits) + 0.0 for v in q]


def _segment_dict(s: Segment) -> dict[str, Any]:
    return {
        "kind": s.kind,
        "word": s.word,
        "length": _num(s.length_m),
        "lift": _num(s.lift_m),
        "spread": _num(s.spread_m),
        "start": _pose_list(s.start),
        "end": _pose_list(s.end),
        "samples": int(s.poses.shape[0]),
    }


def _trial_dict(t: Trial) -> dict[str, Any]:
    return {
        "phase": t.phase,
        "grasp": t.grasp_index,
        "word": t.word,
        "family": t.family,
        "length": _num(t.length_m),
        "feasible": t.feasible,
        "collision": _pose_list(t.first_collision, 3),
        "goal": _pose_list(t.goal),
        "note": t.note,
    }


def plan_to_dict(plan: Plan) -> dict[str, Any]:
    """The JSON of ``forklift-env plan``.

    Keys: ``grasps`` ({pose, spread, quality}, best first), ``transit`` and ``transfer``
    ({word, length, grasp} or null), ``tried`` (every candidate in the order evaluated:
    phase, grasp index, word, family, length, feasible, first colliding pose or null, goal),
    ``timings_s`` ({cspace, grasps, transit, transfer, total}), ``reason``; also ``found``,
    ``segments`` (kind, word, length, lift, spread, start, end, samples) and
    ``carried_pallet_pose_in_truck``.
    """
    grasps = [
        {"pose": _pose_list(g.pose), "spread": _num(g.spread_m), "quality": int(g.quality)}
        for g in plan.grasps
    ]

    def leg(kind: str) -> dict[str, Any] | None:
        s = plan.segment(kind)
        if s is None:
            return None
        return {"word": s.word, "length": _num(s.length_m), "grasp": plan.grasp_index}

    return {
        "found": plan.found,
        "reason": plan.reason,
        "grasps": grasps,
        "transit": leg("transit"),
        "transfer": leg("transfer"),
        "tried": [_trial_dict(t) for t in plan.tried],
        "timings_s": {k: round(v, 4) for k, v in plan.timings_s.items()},
        "segments": [_segment_dict(s) for s in plan.segments],
        "carried_pallet_pose_in_truck": _pose_list(plan.carried_pallet_pose_in_truck),
    }


# --------------------------------------------------------------------------- picture


def _solid_outline(s: Solid) -> FloatArray:
    if isinstance(s, Box):
        return s.footprint()
    assert isinstance(s, Mesh)
    return convex_hull(s.vertices_m[:, :2])


def _truck_outline(truck: ForkliftSpec, pose: Sequence[float], spread_m: float) -> list[FloatArray]:
    parts = [
        b
        for b in truck.parts(truck.insert_lift_m, spread_m)
        if "blade" in b.name or b.name in ("deck", "counterweight")
    ]
    return [b.footprint() for b in boxes_placed(parts, pose)]


def draw_plan(scene: Scene, plan: Plan, png_path: str | Path) -> Path:
    """A top view of the plan (thesis figs. 5.23–5.30): the scene, the grasps as stars,
    every candidate curve tried (free solid, colliding dashed with its first collision
    marked ×), the chosen transit and transfer in bold, the truck at start, grasp and
    placement. Written whole to ``png_path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt
    from matplotlib.patches import Polygon as MplPolygon

    from forklift_env.outputs import write_figure

    xmin, ymin, xmax, ymax = scene.bounds
    fig, ax = plt.subplots(figsize=(11.5, 8.5 * (ymax - ymin) / (xmax - xmin) + 0.8))
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_aspect("equal")
    ax.set_facecolor("#f4f4f2")
    for s in scene.obstacle_solids():
        ax.add_patch(MplPolygon(_solid_outline(s), closed=True, fc="#5b7fb3", ec="#2e4a73", lw=0.5))
    for p in scene.pallets:
        if p.movable:
            color = "#4caf50" if p.id == scene.task.pallet else "#8bc34a"
            for b in p.boxes():
                if b.name.startswith("deck") or b.name.startswith("block"):
                    ax.add_patch(
                        MplPolygon(b.footprint(), closed=True, fc=color, ec="#2e7d32", lw=0.3)
                    )
    pallet, truck = scene.task_pallet.model, scene.forklift.model
    size = (pallet.length_m, pallet.width_m, pallet.height_m)
    goal = boxes_placed([Box((0, 0, 0.5 * size[2]), size)], scene.task.goal)[0]
    ax.add_patch(
        MplPolygon(goal.footprint(), closed=True, fill=False, ec="#2e7d32", lw=1.5, ls="--")
    )
    ax.annotate("goal", scene.task.goal[:2], color="#2e7d32", fontsize=8, ha="center", va="center")

    chosen_spread = (
        plan.grasps[plan.grasp_index].spread_m
        if plan.grasp_index is not None
        else truck.spread_min_m
    )
    for outline in _truck_outline(truck, scene.forklift.pose, chosen_spread):
        ax.add_patch(MplPolygon(outline, closed=True, fill=False, ec="#444444", lw=0.8))
    ax.plot(*scene.forklift.pose[:2], "o", color="#444444", ms=4)

    styles = {
        "transit": "#1f77b4",
        "transfer": "#d62728",
        "transit_search": "#17becf",
        "transfer_search": "#ff7f0e",
    }
    for t in plan.tried:
        if t.phase not in styles or t.poses.shape[0] < 2:
            continue
        ls = "-" if t.feasible else "--"
        ax.plot(t.poses[:, 0], t.poses[:, 1], ls, color=styles[t.phase], lw=0.6, alpha=0.55)
        if t.first_collision is not None:
            ax.plot(*t.first_collision[:2], "x", color="black", ms=5, mew=1.0)
    for kind, color in (("transit", "#0b3d91"), ("transfer", "#9b111e")):
        seg = plan.segment(kind)
        if seg is not None:
            ax.plot(
                seg.poses[:, 0],
                seg.poses[:, 1],
                "-",
                color=color,
                lw=2.4,
                label=f"{kind} {seg.word} {seg.length_m:.1f} m",
            )
    for kind in ("insert", "retreat"):
        seg = plan.segment(kind)
        if seg is not None:
            ax.plot(seg.poses[:, 0], seg.poses[:, 1], "-", color="#6a1b9a", lw=2.0)
    if plan.found:
        place = plan.segments[3].end
        for outline in _truck_outline(truck, place, chosen_spread):
            ax.add_patch(MplPolygon(outline, closed=True, fill=False, ec="#9b111e", lw=0.8))
        g = plan.grasps[plan.grasp_index or 0]
        for outline in _truck_outline(truck, g.pose, chosen_spread):
            ax.add_patch(MplPolygon(outline, closed=True, fill=False, ec="#0b3d91", lw=0.8))
    if plan.grasps:
        gxy = np.array([g.pose[:2] for g in plan.grasps])
        ax.plot(
            gxy[:, 0], gxy[:, 1], "*", color="red", ms=11, mec="darkred", label="grasps", zorder=5
        )
    ax.plot([], [], "-", color=styles["transit"], lw=0.8, label="transit candidates")
    ax.plot([], [], "-", color=styles["transfer"], lw=0.8, label="transfer candidates")
    if any(t.phase.endswith("search") for t in plan.tried):
        ax.plot([], [], "-", color=styles["transit_search"], lw=0.8, label="search results")
    ax.plot([], [], "--", color="grey", lw=0.8, label="colliding (× first collision)")
    ax.plot([], [], "-", color="grey", lw=0.8, label="free")
    ax.plot([], [], "-", color="#6a1b9a", lw=2.0, label="insertion / reverse-out")
    title = f"{scene.name}: " + ("plan found" if plan.found else f"no plan ({plan.reason})")
    title += f" — {plan.timings_s.get('total', 0.0):.2f} s"
    ax.set_title(title, fontsize=10)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, framealpha=0.9)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    fig.tight_layout()
    try:
        return write_figure(png_path, fig, dpi=110)
    finally:
        plt.close(fig)
