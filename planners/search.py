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
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import sparse
from scipy.ndimage import binary_dilation
from scipy.sparse.csgraph import dijkstra

from planners.paths import Path
from planners.poses import BoolArray, FloatArray, Pose, wrap_angles

CollisionFn = Callable[[FloatArray], BoolArray]

#: Search outcomes (``SearchResult.reason``).
REASON_FOUND = "found"
REASON_START = "start_in_collision"
REASON_GOAL = "goal_in_collision"
REASON_EXHAUSTED = "exhausted"
REASON_NODES = "node_limit"
REASON_EXPANSIONS = "expansion_limit"
REASON_TIMEOUT = "timeout"

_SQRT2 = math.sqrt(2.0)


@dataclass(frozen=True)
class SearchConfig:
    """Parameters of the hybrid A* (lengths in metres, times in seconds).

    ``cell_m`` and ``heading_bins`` size the closed set; ``step_m`` is the arc length of a
    motion primitive (longer than a cell diagonal, so every primitive leaves its cell);
    ``sample_step_m`` is the spacing of the collision samples along primitives and
    analytic curves (at most half a C-space cell). The work budgets ``max_expansions``
    (nodes expanded) and ``max_nodes`` (nodes stored, memory) decide where a search
    gives up; ``safety_time_s`` is only an outer safety net against a runaway (wall
    clock, reason ``timeout``), far above what the budgets take.
    """

    cell_m: float = 0.3
    heading_bins: int = 72
    step_m: float = 0.9
    reverse: bool = True
    reverse_cost: float = 1.5
    switch_cost_m: float = 2.0
    steer_cost: float = 0.05
    heuristic_weight: float = 1.5
    analytic_every: int = 3
    analytic_goals: int = 2
    analytic_candidates: int = 4
    sample_step_m: float = 0.05
    heuristic_cell_m: float = 0.2
    heuristic_headings: int = 16
    max_nodes: int = 200_000
    max_expansions: int = 4_000
    safety_time_s: float = 600.0
    improve_expansions: int = 200

    def __post_init__(self) -> None:
        positive = {
            "cell_m": self.cell_m,
            "step_m": self.step_m,
            "reverse_cost": self.reverse_cost,
            "heuristic_weight": self.heuristic_weight,
            "sample_step_m": self.sample_step_m,
            "heuristic_cell_m": self.heuristic_cell_m,
            "safety_time_s": self.safety_time_s,
        }
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"SearchConfig.{name} must be finite and > 0, got {value!r}")
        if self.step_m <= _SQRT2 * self.cell_m:
            raise ValueError(
                f"SearchConfig.step_m ({self.step_m} m) must exceed the cell diagonal "
                f"({_SQRT2 * self.cell_m:.3f} m) so that every primitive leaves its cell"
            )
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
    position is outside ``bounds`` count as colliding. ``free_grid`` is the coarse grid of
    the holonomic heuristic (computed from ``collision_fn`` when omitted; the C-space can
    give it cheaply by projecting over all its orientations). Returns the cheapest path
    found within the caps, or ``found=False`` with the reason (``start_in_collision``,
    ``goal_in_collision``, ``exhausted``, ``node_limit``, ``expansion_limit`` or, past
    the safety net, ``timeout``).
    """
    cfg = config or SearchConfig()
    t0 = time.perf_counter()
    q0 = np.asarray(start, dtype=float).reshape(3)
    goal_arr = np.asarray(goals, dtype=float).reshape(-1, 3)
    xmin, ymin, xmax, ymax = (float(b) for b in bounds)
    candidates_fn, lengths_fn = _curve_family(cfg.reverse)

    def free_fn(poses: FloatArray) -> BoolArray:
        inside = (
            (poses[:, 0] >= xmin)
            & (poses[:, 0] <= xmax)
            & (poses[:, 1] >= ymin)
            & (poses[:, 1] <= ymax)
        )
        out = np.zeros(poses.shape[0], dtype=bool)
        if inside.any():
            out[inside] = np.asarray(collision_fn(poses[inside]), dtype=bool)
        return out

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

    if not free_fn(q0[None, :])[0]:
        return failure(REASON_START)
    goal_ok = free_fn(goal_arr)
    if not goal_ok.any():
        return failure(REASON_GOAL)
    goal_index_map = np.flatnonzero(goal_ok)
    goal_arr = goal_arr[goal_ok]

    grid = free_grid or FreeGrid.from_collision_fn(
        free_fn, bounds, cfg.heuristic_cell_m, cfg.heuristic_headings
    )
    h2d = holonomic_distance(grid, goal_arr[:, :2])
    h2d_slack = grid.cell_m * _SQRT2

    def heuristic(poses: FloatArray) -> FloatArray:
        n = poses.shape[0]
        q0s = np.repeat(poses, goal_arr.shape[0], axis=0)
        q1s = np.tile(goal_arr, (n, 1))
        curve = np.asarray(lengths_fn(q0s, q1s, radius_m)).reshape(n, -1).min(axis=1)
        i, j, inside = grid.cell_of(poses[:, :2])
        hol = np.where(inside, h2d[i, j] - h2d_slack, np.inf)
        return cfg.heuristic_weight * np.maximum(curve, np.maximum(hol, 0.0))

    prim_local, prim_dir, prim_len, prim_cost = _primitives(radius_m, cfg)
    n_prim, m_samples = prim_local.shape[:2]
    bin_width = 2.0 * math.pi / cfg.heading_bins
    nx = int(math.ceil((xmax - xmin) / cfg.cell_m)) + 1
    ny = int(math.ceil((ymax - ymin) / cfg.cell_m)) + 1

    def keys(poses: FloatArray) -> NDArray[np.int64]:
        ix = np.floor((poses[:, 0] - xmin) / cfg.cell_m).astype(np.int64)
        iy = np.floor((poses[:, 1] - ymin) / cfg.cell_m).astype(np.int64)
        it = np.mod(np.round(poses[:, 2] / bin_width).astype(np.int64), cfg.heading_bins)
        return (it * ny + iy) * nx + ix

    nodes = _Nodes([], [], [], [], [], [], [])
    root = nodes.add(float(q0[0]), float(q0[1]), float(q0[2]), 0.0, -1, -1, 0)
    h0 = float(heuristic(q0[None, :])[0])
    if not math.isfinite(h0):
        return failure(REASON_EXHAUSTED, 0, 1)
    open_heap: list[tuple[float, int]] = [(h0, root)]
    best_g: dict[int, float] = {int(keys(q0[None, :])[0]): 0.0}
    closed: set[int] = set()

    best_cost = math.inf
    best: tuple[int, Path, int] | None = None  # (node, analytic path, goal index)
    expanded = 0
    since_found = 0
    reason = REASON_EXHAUSTED

    def try_analytic(node: int) -> None:
        nonlocal best_cost, best
        pose = (nodes.x[node], nodes.y[node], nodes.t[node])
        lengths = np.asarray(lengths_fn(np.tile(pose, (goal_arr.shape[0], 1)), goal_arr, radius_m))
        for gi in np.argsort(lengths, kind="stable")[: cfg.analytic_goals]:
            goal = (float(goal_arr[gi, 0]), float(goal_arr[gi, 1]), float(goal_arr[gi, 2]))
            for path in candidates_fn(pose, goal, radius_m)[: cfg.analytic_candidates]:
                cost = nodes.g[node] + path_cost(path, cfg.reverse_cost, cfg.switch_cost_m)
                first = _direction_of_first_motion(path)
                if nodes.direction[node] != 0 and first != nodes.direction[node]:
                    cost += cfg.switch_cost_m
                if cost >= best_cost:
                    continue
                if bool(free_fn(path.sample(cfg.sample_step_m)).all()):
                    best_cost = cost
                    best = (node, path, int(gi))
                    break

    while open_heap:
        if expanded >= cfg.max_expansions:
            reason = REASON_EXPANSIONS
            break
        if time.perf_counter() - t0 > cfg.safety_time_s:
            reason = REASON_TIMEOUT
            break
        f, node = heapq.heappop(open_heap)
        if best is not None and (f >= best_cost or since_found >= cfg.improve_expansions):
            break
        pose = (nodes.x[node], nodes.y[node], nodes.t[node])
        key = int(keys(np.asarray([pose]))[0])
        if key in closed or nodes.g[node] > best_g.get(key, math.inf):
            continue
        closed.add(key)
        expanded += 1
        if best is not None:
            since_found += 1
        if expanded % cfg.analytic_every == 1 or cfg.analytic_every == 1:
            try_analytic(node)
        world = _transform(pose, prim_local)
        ok = free_fn(world.reshape(-1, 3)).reshape(n_prim, m_samples).all(axis=1)
        if not ok.any():
            continue
        ends = world[ok, -1, :]
        succ_prims = np.flatnonzero(ok)
        succ_keys = keys(ends)
        g_new = nodes.g[node] + prim_cost[succ_prims]
        d_node = nodes.direction[node]
        g_new = g_new + np.where(
            (d_node != 0) & (prim_dir[succ_prims] != d_node), cfg.switch_cost_m, 0.0
        )
        fresh = np.array(
            [
                int(k) not in closed and g < best_g.get(int(k), math.inf)
                for k, g in zip(succ_keys, g_new, strict=True)
            ],
            dtype=bool,
        )
        if not fresh.any():
            continue
        h = heuristic(ends[fresh])
        for e, p, k, g, hv in zip(
            ends[fresh], succ_prims[fresh], succ_keys[fresh], g_new[fresh], h, strict=True
        ):
            if not math.isfinite(hv):
                continue
            child = nodes.add(
                float(e[0]), float(e[1]), float(e[2]), float(g), node, int(p), int(prim_dir[p])
            )
            best_g[int(k)] = float(g)
            heapq.heappush(open_heap, (float(g) + float(hv), child))
        if len(nodes.x) >= cfg.max_nodes:
            reason = REASON_NODES
            break

    if best is None:
        return failure(reason, expanded, len(nodes.x))
    end_node, tail, gi = best
    poses, dirs, length = _reconstruct(nodes, end_node, tail, prim_local, prim_dir, prim_len, cfg)
    return SearchResult(
        True,
        REASON_FOUND,
        poses,
        dirs,
        length,
        best_cost,
        int(goal_index_map[gi]),
        expanded,
        len(nodes.x),
        time.perf_counter() - t0,
        tail.word,
    )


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
