"""The shortcut pass over searched legs: never costlier, ends kept, never through obstacles.

The legs are chains of exact Reeds–Shepp curves between random poses (so they have cusps
inside and where the curves meet), the cost is length + ``cusp_cost_m`` per change of
direction, counted on the whole driven leg.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from planners import reeds_shepp
from planners.manipulation import Leg, PlannerConfig, count_cusps, shortcut

RADIUS_M = 1.8
CFG = PlannerConfig()


def _chain(rng: np.random.Generator, n_curves: int) -> Leg:
    """A leg through ``n_curves + 1`` random poses, each pair joined by the shortest
    Reeds–Shepp curve, sampled at the planner's curve step."""
    poses = [np.array([0.0, 0.0, 0.0])]
    dirs: list[np.ndarray] = []
    length = 0.0
    q = (0.0, 0.0, 0.0)
    for _ in range(n_curves):
        nxt = (
            q[0] + float(rng.uniform(-4.0, 4.0)),
            q[1] + float(rng.uniform(-4.0, 4.0)),
            float(rng.uniform(-math.pi, math.pi)),
        )
        path = min(reeds_shepp.candidates(q, nxt, RADIUS_M), key=lambda p: p.length)
        samples, sdirs = path.sample_with_direction(CFG.curve_step_m)
        poses.append(samples[1:])
        dirs.append(sdirs[:-1].astype(np.int8))
        length += path.length
        q = (float(samples[-1, 0]), float(samples[-1, 1]), float(samples[-1, 2]))
    moving = np.concatenate(dirs)
    return Leg(np.vstack(poses), np.concatenate([moving, moving[-1:]]), length, "search", 0)


def _driven_cost(leg: Leg) -> float:
    """Length from the samples (chords) + cusp cost from the directions: what is driven."""
    chords = float(np.hypot(*np.diff(leg.poses[:, :2], axis=0).T).sum())
    return chords + CFG.cusp_cost_m * count_cusps(leg.directions)


def _free_everywhere(poses: np.ndarray) -> np.ndarray:
    return np.ones(poses.shape[0], dtype=bool)


@pytest.mark.parametrize("seed", range(40))
def test_shortcut_never_costs_more_and_keeps_the_ends(seed: int) -> None:
    rng = np.random.default_rng(seed)
    leg = _chain(rng, int(rng.integers(2, 5)))
    out = shortcut(leg, _free_everywhere, RADIUS_M, CFG.families, CFG)
    assert _driven_cost(out) <= _driven_cost(leg) + 1e-3
    # the leg's own bookkeeping agrees with what it drives
    assert out.length_m == pytest.approx(_driven_cost(out) - CFG.cusp_cost_m * out.cusps, abs=2e-3)
    assert out.cusps == count_cusps(out.directions)
    np.testing.assert_array_equal(out.poses[0], leg.poses[0])
    np.testing.assert_array_equal(out.poses[-1], leg.poses[-1])
    assert out.poses.shape[0] == out.directions.shape[0]


def test_shortcut_shortens_a_detour_in_free_space() -> None:
    # out along a loop and back: a curve between two of its poses is much shorter
    rng = np.random.default_rng(7)
    leg = _chain(rng, 4)
    out = shortcut(leg, _free_everywhere, RADIUS_M, CFG.families, CFG)
    assert _driven_cost(out) < _driven_cost(leg) - 1.0


def test_shortcut_keeps_clear_of_an_obstacle() -> None:
    # a disc the leg skirts: no replacement curve may cut through it
    rng = np.random.default_rng(3)
    for _ in range(30):
        leg = _chain(rng, 3)
        centre = leg.poses[leg.poses.shape[0] // 2, :2] + rng.normal(0.0, 1.0, 2)
        dist = np.hypot(*(leg.poses[:, :2] - centre).T)
        radius = 0.9 * float(dist.min())
        if radius < 0.3:
            continue

        def fn(poses: np.ndarray, c: np.ndarray = centre, r: float = radius) -> np.ndarray:
            return np.asarray(np.hypot(*(poses[:, :2] - c).T) > r)

        out = shortcut(leg, fn, RADIUS_M, CFG.families, CFG)
        assert fn(out.poses).all()
        assert _driven_cost(out) <= _driven_cost(leg) + 1e-3
