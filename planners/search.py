"""Hybrid A* over (x, y, yaw) with analytic Reeds–Shepp / Dubins expansions.

The fallback of the manipulation planner where no single curve from the start to the goal
is free (Dolgov, Thrun, Montemerlo and Diebel, "Practical search techniques in path
planning for autonomous driving", 2008). The search knows nothing of the robot: it takes a
vectorised ``collision_fn(poses (k, 3)) -> (k,) bool`` (True = free), the same C-space test
the curves are checked in, and returns a sampled path or a clear failure.

- Motion primitives: arcs at the maximum curvature (left and right) and a straight segment
  of ``step_m`` of arc, forward and (for Reeds–Shepp) reverse; reverse length costs
  ``reverse_cost`` times more and every change of direction adds ``switch_cost_m``.
- Heuristic: the larger of the obstacle-free curve length (Reeds–Shepp or Dubins, to the
  nearest goal) and a 2-D holonomic-with-obstacles distance (Dijkstra on a coarse grid of
  the positions that are free at some heading), inflated by ``heuristic_weight``.
- Analytic expansion: every ``analytic_every`` expansions the shortest curves from the
  node to the goals are sampled and checked; the first free one closes the path exactly on
  the goal pose.
- Closed set on (x, y, yaw) cells; work budgets on expansions and stored nodes (memory),
  so the result is a function of the inputs alone — the same on any machine under any
  load. A wall-clock limit remains only as an outer safety net (reason ``timeout``) that
  the default budgets never reach.

Several goals may be given (e.g. the pallet's two placement yaws); the search ends on
whichever it reaches at least cost. Units: metres and radians; poses ``(x, y, yaw)``.
"""

from __future__ import annotations

import heapq
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.ndimage import binary_dilation

from planners.paths import Path
from planners.poses import BoolArray, FloatArray, Pose, wrap_angles
from planners.swept import CellLattice, free_along, lattice_of

CollisionFn = Callable[[FloatArray], BoolArray]

#: Search outcomes (``SearchResult.reason``).
REASON_FOUND = "found"
REASON_START = "start_in_collision"
REASON_GOAL = "goal_in_collision"
REASON_EXHAUSTED = "exhausted"
REASON_NODES = "node_limit"
REASON_EXPANSIONS = "expansion_limit"

_SQRT2 = math.sqrt(2.0)
#: Every n-th sample of an analytic curve is checked first (most collisions show there).
_ANALYTIC_STRIDE = 8


@dataclass(frozen=True)
class SearchConfig:
    """Parameters of the hybrid A* (lengths in metres, times in seconds).

    ``cell_m`` and ``heading_bins`` size the closed set; ``step_m`` is the arc length of a
    motion primitive (longer than a cell diagonal, so every primitive leaves its cell);
    ``sample_step_m`` is the spacing of the collision samples along primitives and
    analytic curves (at most half a C-space cell). ``refinements`` are the finer
    ``(cell_m, step_m)`` levels tried in turn where a level ends without a path;
    ``expand_batch`` nodes are expanded per vectorised step. Analytic expansions are tried
    every ``analytic_every`` expansions where the 2-D distance round the obstacles is at
    most ``analytic_detour`` times the curve's length (else the curve surely hits
    something), and at every expansion within two steps of a goal. The work budgets ``max_expansions``
    (nodes expanded) and ``max_nodes`` (nodes stored, memory) decide where a search
    gives up, and nothing else does: no clock is read to stop a search, so its result is
    the same on an idle machine and a busy one.
    """

    cell_m: float = 0.3
    heading_bins: int = 72
    step_m: float = 0.9
    reverse: bool = True
    reverse_cost: float = 1.5
    switch_cost_m: float = 2.0
    steer_cost: float = 0.05
    heuristic_weight: float = 1.5
    analytic_every: int = 10
    analytic_goals: int = 2
    analytic_candidates: int = 4
    sample_step_m: float = 0.05
    heuristic_cell_m: float = 0.2
    heuristic_headings: int = 16
    max_nodes: int = 200_000
    max_expansions: int = 4_000
    refinements: tuple[tuple[float, float], ...] = ((0.15, 0.45), (0.1, 0.3))
    expand_batch: int = 16
    analytic_detour: float = 1.3
    improve_expansions: int = 200

    def __post_init__(self) -> None:
        positive = {
            "cell_m": self.cell_m,
            "step_m": self.step_m,
            "reverse_cost": self.reverse_cost,
            "heuristic_weight": self.heuristic_weight,
            "sample_step_m": self.sample_step_m,
            "heuristic_cell_m": self.heuristic_cell_m,
        }
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"SearchConfig.{name} must be finite and > 0, got {value!r}")
        for cell_m, step_m in ((self.cell_m, self.step_m), *self.refinements):
            if not (math.isfinite(cell_m) and cell_m > 0.0 and math.isfinite(step_m)):
                raise ValueError(f"SearchConfig: cell_m must be finite and > 0, got {cell_m!r}")
            if step_m <= _SQRT2 * cell_m:
                raise ValueError(
                    f"SearchConfig.step_m ({step_m} m) must exceed the cell diagonal "
                    f"({_SQRT2 * cell_m:.3f} m) so that every primitive leaves its cell"
                )
        if self.expand_batch < 1 or not self.analytic_detour > 0.0:
            raise ValueError("SearchConfig: expand_batch must be >= 1, analytic_detour > 0")
        for name in ("heading_bins", "analytic_every", "analytic_goals", "heuristic_headings"):
            if getattr(self, name) < 1:
                raise ValueError(f"SearchConfig.{name} must be >= 1, got {getattr(self, name)}")
        if (
            self.analytic_candidates < 1
            or self.max_nodes < 1
            or self.max_expansions < 1
            or self.improve_expansions < 0
        ):
            raise ValueError(
                "SearchConfig: analytic_candidates, max_nodes and max_expansions must be >= 1"
            )
        if self.switch_cost_m < 0.0 or self.steer_cost < 0.0:
            raise ValueError("SearchConfig: switch_cost_m and steer_cost must be >= 0")


@dataclass(frozen=True)
class SearchResult:
    """The outcome of a search.

    ``poses`` (k, 3) float and ``directions`` (k,) int8 (+1 forward, -1 reverse; the motion
    leaving each pose, the last repeating the last motion) are empty when nothing was
    found. ``length_m`` is the path length driven, ``cost`` the search cost (reverse and
    switch penalties included), ``goal_index`` the goal reached (-1 if none).
    ``analytic_word`` is the word of the curve that closed the path.
    """

    found: bool
    reason: str
    poses: FloatArray
    directions: NDArray[np.int8]
    length_m: float
    cost: float
    goal_index: int
    nodes_expanded: int
    nodes_stored: int
    time_s: float
    analytic_word: str | None = None


@dataclass(frozen=True)
class FreeGrid:
    """A coarse 2-D grid of the positions where the robot is free at some heading.

    ``free`` (ny, nx) bool; cell ``(i, j)`` has its centre at
    ``origin_xy + ((j + 0.5) * cell_m, (i + 0.5) * cell_m)``.
    """

    free: BoolArray
    origin_xy: tuple[float, float]
    cell_m: float

    @classmethod
    def from_collision_fn(
        cls,
        collision_fn: CollisionFn,
        bounds: Sequence[float],
        cell_m: float,
        headings: int,
        chunk: int = 200_000,
    ) -> FreeGrid:
        """Sample ``collision_fn`` at every cell centre of ``bounds`` (xmin, ymin, xmax,
        ymax; m) at ``headings`` evenly spaced yaws; a cell is free if any yaw is."""
        xmin, ymin, xmax, ymax = (float(b) for b in bounds)
        nx = max(1, int(math.ceil((xmax - xmin) / cell_m)))
        ny = max(1, int(math.ceil((ymax - ymin) / cell_m)))
        xs = xmin + (np.arange(nx) + 0.5) * cell_m
        ys = ymin + (np.arange(ny) + 0.5) * cell_m
        yaws = -math.pi + 2.0 * math.pi * np.arange(headings) / headings
        gy, gx, gt = np.meshgrid(ys, xs, yaws, indexing="ij")
        poses = np.column_stack([gx.ravel(), gy.ravel(), gt.ravel()])
        free = np.empty(poses.shape[0], dtype=bool)
        for k in range(0, poses.shape[0], chunk):
            free[k : k + chunk] = collision_fn(poses[k : k + chunk])
        projected = np.asarray(free.reshape(ny, nx, headings).any(axis=2), dtype=bool)
        return cls(projected, (xmin, ymin), float(cell_m))

    def cell_of(self, xy: FloatArray) -> tuple[NDArray[np.int_], NDArray[np.int_], BoolArray]:
        """(row, col, inside) of points ``xy`` (n, 2) in metres."""
        j = np.floor((xy[:, 0] - self.origin_xy[0]) / self.cell_m).astype(np.int_)
        i = np.floor((xy[:, 1] - self.origin_xy[1]) / self.cell_m).astype(np.int_)
        ny, nx = self.free.shape
        inside = (i >= 0) & (i < ny) & (j >= 0) & (j < nx)
        return np.clip(i, 0, ny - 1), np.clip(j, 0, nx - 1), inside


def holonomic_distance(grid: FreeGrid, goals_xy: FloatArray) -> FloatArray:
    """(ny, nx) shortest 8-connected distance (m) over free cells to the nearest goal cell.

    The goal cells count as free; unreachable cells are ``inf``. The grid is dilated by one
    cell first, so that a position free between cell centres is never cut off.
    """
    from scipy import sparse  # imported by the search only: a plan by single curves
    from scipy.sparse.csgraph import dijkstra  # never pays for it

    free = binary_dilation(grid.free, structure=np.ones((3, 3), dtype=bool))
    gi, gj, inside = grid.cell_of(np.asarray(goals_xy, dtype=float).reshape(-1, 2))
    free[gi[inside], gj[inside]] = True
    ny, nx = free.shape
    index = np.arange(ny * nx).reshape(ny, nx)
    rows: list[NDArray[np.int_]] = []
    cols: list[NDArray[np.int_]] = []
    weights: list[FloatArray] = []
    for di, dj in ((0, 1), (1, 0), (1, 1), (1, -1)):
        a = free[max(0, -di) : ny - max(0, di), max(0, -dj) : nx - max(0, dj)]
        b = free[max(0, di) : ny + min(0, di) or None, max(0, dj) : nx + min(0, dj) or None]
        ia = index[max(0, -di) : ny - max(0, di), max(0, -dj) : nx - max(0, dj)]
        ib = index[max(0, di) : ny + min(0, di) or None, max(0, dj) : nx + min(0, dj) or None]
        both = a & b
        rows.append(ia[both])
        cols.append(ib[both])
        w = grid.cell_m * (_SQRT2 if di and dj else 1.0)
        weights.append(np.full(int(both.sum()), w))
    graph = sparse.csr_matrix(
        (np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))),
        shape=(ny * nx, ny * nx),
    )
    sources = np.unique(index[gi[inside], gj[inside]])
    if sources.size == 0:
        return np.full((ny, nx), np.inf)
    dist = dijkstra(graph, directed=False, indices=sources, min_only=True)
    return np.asarray(dist, dtype=float).reshape(ny, nx)


# --------------------------------------------------------------------------- curve families


def _curve_family(
    reverse: bool,
) -> tuple[
    Callable[[Pose, Pose, float], list[Path]], Callable[[ArrayLike, ArrayLike, float], FloatArray]
]:
    if reverse:
        from planners import reeds_shepp as family
    else:
        from planners import dubins as family  # type: ignore[no-redef]
    return family.candidates, family.batch_shortest_length


def path_cost(path: Path, reverse_cost: float, switch_cost_m: float) -> float:
    """Search cost of a curve: forward length + ``reverse_cost`` x reverse length +
    ``switch_cost_m`` per change of direction."""
    cost = sum(abs(s) * (reverse_cost if s < 0.0 else 1.0) for _, s in path.segments)
    return float(cost + switch_cost_m * path.n_cusps)


def _direction_of_first_motion(path: Path) -> int:
    for d, (_, s) in zip(path.directions, path.segments, strict=True):
        if abs(s) > 1e-12:
            return int(d)
    return 1


# --------------------------------------------------------------------------- the search


@dataclass
class _Nodes:
    """Struct-of-lists node store (parallel lists: pose, g, parent, primitive, direction)."""

    x: list[float]
    y: list[float]
    t: list[float]
    g: list[float]
    parent: list[int]
    prim: list[int]
    direction: list[int]

    def add(self, x: float, y: float, t: float, g: float, parent: int, prim: int, d: int) -> int:
        self.x.append(x)
        self.y.append(y)
        self.t.append(t)
        self.g.append(g)
        self.parent.append(parent)
        self.prim.append(prim)
        self.direction.append(d)
        return len(self.x) - 1


def _primitives(
    radius_m: float, config: SearchConfig
) -> tuple[FloatArray, NDArray[np.int8], FloatArray, FloatArray]:
    """Local samples (P, m, 3), directions (P,), arc lengths (P,) and costs (P,) of the
    motion primitives (the first sample is after the start; the last is the end)."""
    m = max(2, int(math.ceil(config.step_m / config.sample_step_m)))
    s = np.linspace(0.0, config.step_m, m + 1)[1:]
    dirs = (1, -1) if config.reverse else (1,)
    samples, directions, lengths, costs = [], [], [], []
    for d in dirs:
        for steer in (1.0, 0.0, -1.0):
            ss = d * s
            if steer == 0.0:
                local = np.column_stack([ss, np.zeros_like(ss), np.zeros_like(ss)])
            else:
                k = steer / radius_m
                local = np.column_stack([np.sin(k * ss) / k, (1.0 - np.cos(k * ss)) / k, k * ss])
            samples.append(local)
            directions.append(d)
            lengths.append(config.step_m)
            factor = (config.reverse_cost if d < 0 else 1.0) * (
                1.0 + config.steer_cost * abs(steer)
            )
            costs.append(config.step_m * factor)
    return (
        np.stack(samples),
        np.asarray(directions, dtype=np.int8),
        np.asarray(lengths),
        np.asarray(costs),
    )


def _transform(pose: Sequence[float], local: FloatArray) -> FloatArray:
    """Local poses (..., 3) in the frame of ``pose`` to world poses (..., 3), yaw wrapped."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    out = np.empty_like(local)
    out[..., 0] = pose[0] + c * local[..., 0] - s * local[..., 1]
    out[..., 1] = pose[1] + s * local[..., 0] + c * local[..., 1]
    out[..., 2] = wrap_angles(pose[2] + local[..., 2])
    return out


def hybrid_astar(
    start: Sequence[float],
    goals: ArrayLike,
    radius_m: float,
    bounds: Sequence[float],
    collision_fn: CollisionFn,
    config: SearchConfig | None = None,
    free_grid: FreeGrid | None = None,
) -> SearchResult:
    """Search a path from ``start`` to any of ``goals`` (g, 3) for a car of turning radius
    ``radius_m`` (m) on the floor ``bounds`` (xmin, ymin, xmax, ymax; m).

    ``collision_fn(poses (k, 3)) -> (k,) bool`` says which poses are free; poses whose
    position is outside ``bounds`` count as colliding. The motion primitives use
    ``collision_fn.primitives`` where the test has that attribute (a cheaper sound test;
    analytic curves use the full one). ``free_grid`` is the coarse grid of
    the holonomic heuristic (computed from ``collision_fn`` when omitted; the C-space can
    give it cheaply by projecting over all its orientations).

    Multi-resolution: the search runs first with ``(cell_m, step_m)``; where that level
    ends without a path (its closed set exhausted, or its share of the expansions spent)
    it runs again with each finer ``refinements`` level in turn, so it is complete up to
    the finest level (within ``max_expansions``). Returns the cheapest path found, or
    ``found=False`` with the reason (``start_in_collision``, ``goal_in_collision``,
    ``exhausted`` — nothing exists at the finest level —, ``node_limit`` or
    ``expansion_limit``).
    """
    cfg = config or SearchConfig()
    t0 = time.perf_counter()
    q0 = np.asarray(start, dtype=float).reshape(3)
    goal_arr = np.asarray(goals, dtype=float).reshape(-1, 3)
    xmin, ymin, xmax, ymax = (float(b) for b in bounds)
    candidates_fn, lengths_fn = _curve_family(cfg.reverse)

    def bounded(fn: CollisionFn) -> CollisionFn:
        def free(poses: FloatArray) -> BoolArray:
            inside = (
                (poses[:, 0] >= xmin)
                & (poses[:, 0] <= xmax)
                & (poses[:, 1] >= ymin)
                & (poses[:, 1] <= ymax)
            )
            out = np.zeros(poses.shape[0], dtype=bool)
            if inside.any():
                out[inside] = np.asarray(fn(poses[inside]), dtype=bool)
            return out

        return free

    curve_fn = bounded(collision_fn)
    primitive_test = getattr(collision_fn, "primitives", collision_fn)
    free_fn = bounded(primitive_test)

    def failure(reason: str, expanded: int = 0, stored: int = 0) -> SearchResult:
        return SearchResult(
            False,
            reason,
            np.empty((0, 3)),
            np.empty(0, dtype=np.int8),
            math.inf,
            math.inf,
            -1,
            expanded,
            stored,
            time.perf_counter() - t0,
        )

    if not curve_fn(q0[None, :])[0]:
        return failure(REASON_START)
    goal_ok = curve_fn(goal_arr)
    if not goal_ok.any():
        return failure(REASON_GOAL)
    goal_index_map = np.flatnonzero(goal_ok)
    goal_arr = goal_arr[goal_ok]

    grid = free_grid or FreeGrid.from_collision_fn(
        free_fn, bounds, cfg.heuristic_cell_m, cfg.heuristic_headings
    )
    h2d = holonomic_distance(grid, goal_arr[:, :2])
    h2d_slack = grid.cell_m * _SQRT2
    shared = _Shared(
        q0,
        goal_arr,
        radius_m,
        (xmin, ymin, xmax, ymax),
        free_fn,
        curve_fn,
        lattice_of(primitive_test),
        lattice_of(collision_fn),
        candidates_fn,
        lengths_fn,
        grid,
        h2d,
        h2d_slack,
        t0,
    )
    i0, j0, in0 = grid.cell_of(q0[None, :2])
    if not (in0[0] and math.isfinite(float(h2d[i0[0], j0[0]]))):
        return failure(REASON_EXHAUSTED, 0, 1)

    levels = [(cfg.cell_m, cfg.step_m), *cfg.refinements]
    expanded_total = 0
    stored_total = 0
    reason = REASON_EXHAUSTED
    for k, (cell_m, step_m) in enumerate(levels):
        left = cfg.max_expansions - expanded_total
        if left < 1:
            reason = REASON_EXPANSIONS
            break
        share = left if k == len(levels) - 1 else max(1, left // 2)
        level = _search_level(shared, cfg, cell_m, step_m, share)
        expanded_total += level.expanded
        stored_total = max(stored_total, level.stored)
        reason = level.reason
        if level.best is not None:
            end_node, tail, gi = level.best
            poses, dirs, length = _reconstruct(
                level.nodes, end_node, tail, level.prim_local, level.prim_dir, level.prim_len, cfg
            )
            return SearchResult(
                True,
                REASON_FOUND,
                poses,
                dirs,
                length,
                level.best_cost,
                int(goal_index_map[gi]),
                expanded_total,
                stored_total,
                time.perf_counter() - t0,
                tail.word,
            )
        if reason == REASON_NODES:
            break
    return failure(reason, expanded_total, stored_total)


@dataclass(frozen=True)
class _Shared:
    """What every resolution level of one search shares: the query, the tests and the
    holonomic heuristic."""

    q0: FloatArray
    goals: FloatArray
    radius_m: float
    bounds: tuple[float, float, float, float]
    free_fn: CollisionFn
    curve_fn: CollisionFn
    free_cells: CellLattice | None
    curve_cells: CellLattice | None
    candidates_fn: Callable[[Pose, Pose, float], list[Path]]
    lengths_fn: Callable[[ArrayLike, ArrayLike, float], FloatArray]
    grid: FreeGrid
    h2d: FloatArray
    h2d_slack: float
    t0: float

    def estimates(self, poses: FloatArray) -> tuple[FloatArray, FloatArray]:
        """(curve, holonomic): the obstacle-free curve length to the nearest goal and the
        2-D distance round the obstacles (``inf`` where cut off), (n,) each, m."""
        n = poses.shape[0]
        g = self.goals.shape[0]
        q0s = np.repeat(poses, g, axis=0)
        q1s = np.tile(self.goals, (n, 1))
        curve = np.asarray(self.lengths_fn(q0s, q1s, self.radius_m)).reshape(n, g).min(axis=1)
        i, j, inside = self.grid.cell_of(poses[:, :2])
        hol = np.where(inside, self.h2d[i, j] - self.h2d_slack, np.inf)
        return curve, np.maximum(hol, 0.0)


@dataclass
class _Level:
    """The outcome of one resolution level."""

    best: tuple[int, Path, int] | None
    best_cost: float
    reason: str
    expanded: int
    stored: int
    nodes: _Nodes
    prim_local: FloatArray
    prim_dir: NDArray[np.int8]
    prim_len: FloatArray


def _search_level(
    sh: _Shared, cfg: SearchConfig, cell_m: float, step_m: float, budget: int
) -> _Level:
    """Hybrid A* at one resolution: closed set on ``cell_m`` cells and ``heading_bins``,
    primitives of ``step_m``, at most ``budget`` expansions. Nodes are expanded
    ``expand_batch`` at a time (the best of the open list), their successors checked and
    scored in one vectorised call."""
    xmin, ymin, xmax, ymax = sh.bounds
    prim_local, prim_dir, prim_len, prim_cost = _primitives(
        sh.radius_m, replace(cfg, cell_m=cell_m, step_m=step_m)
    )
    n_prim, m_samples = prim_local.shape[:2]
    bin_width = 2.0 * math.pi / cfg.heading_bins
    nx = int(math.ceil((xmax - xmin) / cell_m)) + 1
    ny = int(math.ceil((ymax - ymin) / cell_m)) + 1

    def keys(poses: FloatArray) -> NDArray[np.int64]:
        ix = np.floor((poses[:, 0] - xmin) / cell_m).astype(np.int64)
        iy = np.floor((poses[:, 1] - ymin) / cell_m).astype(np.int64)
        it = np.mod(np.round(poses[:, 2] / bin_width).astype(np.int64), cfg.heading_bins)
        return (it * ny + iy) * nx + ix

    nodes = _Nodes([], [], [], [], [], [], [])
    curve_to_goal: list[float] = []
    hol_to_goal: list[float] = []
    q0 = sh.q0
    root = nodes.add(float(q0[0]), float(q0[1]), float(q0[2]), 0.0, -1, -1, 0)
    c0, h0 = sh.estimates(q0[None, :])
    curve_to_goal.append(float(c0[0]))
    hol_to_goal.append(float(h0[0]))
    f0 = cfg.heuristic_weight * max(float(c0[0]), float(h0[0]))
    node_key: list[int] = [int(keys(q0[None, :])[0])]
    open_heap: list[tuple[float, int]] = [(f0, root)]
    best_g: dict[int, float] = {node_key[0]: 0.0}
    closed: set[int] = set()

    best_cost = math.inf
    best: tuple[int, Path, int] | None = None  # (node, analytic path, goal index)
    expanded = 0
    since_found = 0
    reason = REASON_EXHAUSTED

    def try_analytic(node: int) -> None:
        nonlocal best_cost, best
        pose = (nodes.x[node], nodes.y[node], nodes.t[node])
        lengths = np.asarray(
            sh.lengths_fn(np.tile(pose, (sh.goals.shape[0], 1)), sh.goals, sh.radius_m)
        )
        for gi in np.argsort(lengths, kind="stable")[: cfg.analytic_goals]:
            goal = (float(sh.goals[gi, 0]), float(sh.goals[gi, 1]), float(sh.goals[gi, 2]))
            for path in sh.candidates_fn(pose, goal, sh.radius_m)[: cfg.analytic_candidates]:
                cost = nodes.g[node] + path_cost(path, cfg.reverse_cost, cfg.switch_cost_m)
                first = _direction_of_first_motion(path)
                if nodes.direction[node] != 0 and first != nodes.direction[node]:
                    cost += cfg.switch_cost_m
                if cost >= best_cost:
                    continue
                samples = path.sample(cfg.sample_step_m)
                # a coarse pass first: most curves that collide do so at one of these
                if not bool(sh.free_fn(samples[::_ANALYTIC_STRIDE]).all()):
                    continue
                if bool(free_along(sh.free_fn, samples[None], sh.free_cells).all()):
                    best_cost = cost
                    best = (node, path, int(gi))
                    break

    def analytic_due(node: int) -> bool:
        if cfg.analytic_every == 1 or expanded % cfg.analytic_every == 1:
            return hol_to_goal[node] <= cfg.analytic_detour * curve_to_goal[node] + step_m
        return curve_to_goal[node] <= 2.0 * step_m

    stop = False
    while open_heap and not stop:
        batch: list[int] = []
        while open_heap and len(batch) < cfg.expand_batch:
            if expanded >= budget:
                reason = REASON_EXPANSIONS
                stop = True
                break
            f, node = heapq.heappop(open_heap)
            if best is not None and (f >= best_cost or since_found >= cfg.improve_expansions):
                stop = True
                break
            key = node_key[node]
            if key in closed or nodes.g[node] > best_g.get(key, math.inf):
                continue
            closed.add(key)
            expanded += 1
            if best is not None:
                since_found += 1
            if analytic_due(node):
                try_analytic(node)
            batch.append(node)
        if not batch:
            continue
        parents = np.asarray(batch, dtype=np.int64)
        px = np.asarray([nodes.x[b] for b in batch])
        py = np.asarray([nodes.y[b] for b in batch])
        pt = np.asarray([nodes.t[b] for b in batch])
        world = _transform_many(px, py, pt, prim_local)  # (B, P, m, 3)
        ok = _primitives_free(sh, world, px, py, pt)
        bi, pi = np.nonzero(ok)
        if bi.size == 0:
            continue
        ends = world[bi, pi, -1, :]
        succ_keys = keys(ends)
        pdir = np.asarray([nodes.direction[b] for b in batch], dtype=np.int64)[bi]
        pg = np.asarray([nodes.g[b] for b in batch])[bi]
        g_new = (
            pg
            + prim_cost[pi]
            + np.where((pdir != 0) & (prim_dir[pi] != pdir), cfg.switch_cost_m, 0.0)
        )
        fresh_idx: list[int] = []
        for idx in range(bi.size):
            k = int(succ_keys[idx])
            g = float(g_new[idx])
            if k in closed or g >= best_g.get(k, math.inf):
                continue
            best_g[k] = g
            fresh_idx.append(idx)
        if not fresh_idx:
            continue
        sel = np.asarray(fresh_idx, dtype=np.int64)
        curve, hol = sh.estimates(ends[sel])
        h = cfg.heuristic_weight * np.maximum(curve, hol)
        for j, idx in enumerate(fresh_idx):
            hv = float(h[j])
            if not math.isfinite(hv):
                continue
            e = ends[idx]
            p = int(pi[idx])
            child = nodes.add(
                float(e[0]),
                float(e[1]),
                float(e[2]),
                float(g_new[idx]),
                int(parents[bi[idx]]),
                p,
                int(prim_dir[p]),
            )
            node_key.append(int(succ_keys[idx]))
            curve_to_goal.append(float(curve[j]))
            hol_to_goal.append(float(hol[j]))
            heapq.heappush(open_heap, (float(g_new[idx]) + hv, child))
        if len(nodes.x) >= cfg.max_nodes:
            reason = REASON_NODES
            break

    return _Level(
        best, best_cost, reason, expanded, len(nodes.x), nodes, prim_local, prim_dir, prim_len
    )


def _primitives_free(
    sh: _Shared, world: FloatArray, px: FloatArray, py: FloatArray, pt: FloatArray
) -> BoolArray:
    """(B, P) bool: which primitives (world samples (B, P, m, 3) from the B poses ``px``,
    ``py``, ``pt``) are free, the cells between their samples (and between the start
    pose and the first sample) included."""
    b, n_prim, m = world.shape[:3]
    if sh.free_cells is None:
        flat = np.asarray(sh.free_fn(world.reshape(-1, 3)), dtype=bool)
        return np.asarray(flat.reshape(b, n_prim, m).all(axis=2), dtype=bool)
    starts = np.broadcast_to(np.stack([px, py, pt], axis=-1)[:, None, None, :], (b, n_prim, 1, 3))
    paths = np.concatenate([starts, world], axis=2).reshape(b * n_prim, m + 1, 3)
    free = free_along(sh.free_fn, paths, sh.free_cells)
    return np.asarray(free[:, 1:].reshape(b, n_prim, m).all(axis=2), dtype=bool)


def _transform_many(
    px: FloatArray, py: FloatArray, pt: FloatArray, local: FloatArray
) -> FloatArray:
    """Local poses (P, m, 3) in the frames of B poses (``px``, ``py``, ``pt`` (B,)) to world
    poses (B, P, m, 3), yaw wrapped."""
    c = np.cos(pt)[:, None, None]
    s = np.sin(pt)[:, None, None]
    lx, ly, lt = local[None, ..., 0], local[None, ..., 1], local[None, ..., 2]
    out = np.empty((px.shape[0], *local.shape))
    out[..., 0] = px[:, None, None] + c * lx - s * ly
    out[..., 1] = py[:, None, None] + s * lx + c * ly
    out[..., 2] = wrap_angles(pt[:, None, None] + lt)
    return out


def _reconstruct(
    nodes: _Nodes,
    end_node: int,
    tail: Path,
    prim_local: FloatArray,
    prim_dir: NDArray[np.int8],
    prim_len: FloatArray,
    cfg: SearchConfig,
) -> tuple[FloatArray, NDArray[np.int8], float]:
    chain: list[int] = []
    n = end_node
    while nodes.parent[n] >= 0:
        chain.append(n)
        n = nodes.parent[n]
    chain.reverse()
    pieces: list[FloatArray] = [np.array([[nodes.x[n], nodes.y[n], nodes.t[n]]])]
    dir_pieces: list[NDArray[np.int8]] = []
    length = 0.0
    for child in chain:
        parent = nodes.parent[child]
        p = nodes.prim[child]
        pose = (nodes.x[parent], nodes.y[parent], nodes.t[parent])
        pieces.append(_transform(pose, prim_local[p]))
        dir_pieces.append(np.full(prim_local.shape[1], prim_dir[p], dtype=np.int8))
        length += float(prim_len[p])
    tail_poses, tail_dirs = tail.sample_with_direction(cfg.sample_step_m)
    if tail_poses.shape[0] > 1:
        pieces.append(tail_poses[1:])
        dir_pieces.append(tail_dirs[:-1].astype(np.int8))
    length += tail.length
    poses = np.vstack(pieces)
    if dir_pieces:
        moving = np.concatenate(dir_pieces)
        dirs = np.concatenate([moving, moving[-1:]]).astype(np.int8)
    else:
        dirs = np.zeros(1, dtype=np.int8)
    return poses, dirs, length
