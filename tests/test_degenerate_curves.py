"""Degenerate Dubins and Reeds–Shepp queries against their closed-form answers.

Pure arcs at the minimum radius, pure straights, zero-length and coincident poses: the
cases where the general formulas divide rounding noise by rounding noise (two circles that
coincide, a straight that vanishes). Every answer is compared with the length that
geometry gives in closed form, for the single query, the candidate list and the batch.

Closed forms used: a path that changes heading by ``phi`` (mod 2*pi) turns by at least
``min(phi, 2*pi - phi)``, so it is at least ``r * min(phi, 2*pi - phi)`` long; the arc of
that angle (forward, or reversed round the same circle) reaches the goal, so for
Reeds–Shepp that is the distance, and for Dubins (forward only) it is ``r * phi`` when
``phi <= pi``. For ``phi > pi`` the forward arc ``r * phi`` exists and bounds Dubins from
above: a word that adds a loop (``r * (phi + 2*pi)``) is wrong.
"""

from __future__ import annotations

import math
from types import ModuleType

import numpy as np
import pytest

from planners import dubins, reeds_shepp
from planners.paths import Pose, advance

RADIUS_M = 1.71
TWO_PI = 2.0 * math.pi
TOL_M = 1e-7
FAMILIES = (dubins, reeds_shepp)


def _arc_goal(q0: Pose, side: str, phi: float, forward: bool = True) -> Pose:
    """The pose after an exact arc of ``phi`` rad at the minimum radius."""
    length = RADIUS_M * phi * (1.0 if forward else -1.0)
    return advance(q0, side, length, RADIUS_M)


def _random_starts(n: int, seed: int) -> list[Pose]:
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-20, 20, (n, 2))
    yaw = rng.uniform(-math.pi, math.pi, n)
    return [(float(a), float(b), float(t)) for (a, b), t in zip(xy, yaw, strict=True)]


def _all_lengths(family: ModuleType, q0: Pose, q1: Pose) -> tuple[float, float, float]:
    """Shortest length by the single query, the candidate list and the batch."""
    single = family.shortest_length(q0, q1, RADIUS_M)
    listed = family.candidates(q0, q1, RADIUS_M)[0].length
    batch = float(family.batch_shortest_length([q0], [q1], RADIUS_M)[0])
    return single, listed, batch


def test_pure_arcs_have_the_arc_length() -> None:
    # many random poses: the single-arc case once took an extra full loop in a few % of them
    rng = np.random.default_rng(7)
    starts = _random_starts(600, 3)
    for k, q0 in enumerate(starts):
        side = "L" if k % 2 else "R"
        phi = float(rng.uniform(1e-3, TWO_PI - 1e-3))
        q1 = _arc_goal(q0, side, phi)
        closed = RADIUS_M * min(phi, TWO_PI - phi)
        for length in _all_lengths(reeds_shepp, q0, q1):
            assert length == pytest.approx(closed, abs=TOL_M), (q0, side, phi)
        for length in _all_lengths(dubins, q0, q1):
            if phi <= math.pi:
                assert length == pytest.approx(RADIUS_M * phi, abs=TOL_M), (q0, side, phi)
            else:
                assert length <= RADIUS_M * phi + TOL_M, (q0, side, phi)
        best = dubins.candidates(q0, q1, RADIUS_M)[0]
        if phi <= math.pi:
            # the path is the one arc: every segment that moves turns to that side
            moving = {t for t, s in best.segments if abs(s) > 1e-6}
            assert moving == {side}, best.segments
            end = best.sample(0.05)[-1]
            assert np.allclose(end[:2], q1[:2], atol=1e-9)


def test_reversed_arcs_for_reeds_shepp() -> None:
    for k, q0 in enumerate(_random_starts(200, 5)):
        side = "L" if k % 2 else "R"
        phi = 0.1 + 3.0 * k / 200.0
        q1 = _arc_goal(q0, side, phi, forward=False)
        for length in _all_lengths(reeds_shepp, q0, q1):
            assert length == pytest.approx(RADIUS_M * phi, abs=TOL_M), (q0, side, phi)
        best = reeds_shepp.candidates(q0, q1, RADIUS_M)[0]
        moving = [(t, s) for t, s in best.segments if abs(s) > 1e-9]
        assert {t for t, _ in moving} == {side} and all(s < 0 for _, s in moving), best


def test_full_and_half_turns() -> None:
    q0 = (1.0, -2.0, 0.4)
    # a half turn on the left circle: pi r either way (forward L or reversed L)
    half = _arc_goal(q0, "L", math.pi)
    assert dubins.shortest_length(q0, half, RADIUS_M) == pytest.approx(math.pi * RADIUS_M)
    assert reeds_shepp.shortest_length(q0, half, RADIUS_M) == pytest.approx(math.pi * RADIUS_M)
    # a whole turn comes back to the start: the coincident pose, length 0
    full = _arc_goal(q0, "R", TWO_PI)
    for family in FAMILIES:
        for length in _all_lengths(family, q0, full):
            assert length == pytest.approx(0.0, abs=TOL_M)


def test_pure_straights() -> None:
    for k, q0 in enumerate(_random_starts(300, 11)):
        d = 0.01 + 25.0 * k / 300.0
        ahead = advance(q0, "S", d, RADIUS_M)
        behind = advance(q0, "S", -d, RADIUS_M)
        for family in FAMILIES:
            for length in _all_lengths(family, q0, ahead):
                assert length == pytest.approx(d, abs=TOL_M), (q0, d)
        for length in _all_lengths(reeds_shepp, q0, behind):
            assert length == pytest.approx(d, abs=TOL_M), (q0, d)
        best = reeds_shepp.candidates(q0, behind, RADIUS_M)[0]
        assert [t for t, s in best.segments if abs(s) > 1e-9] == ["S"]
        # forward only, a pose straight behind needs at least a turn round: > d + 2r
        assert dubins.shortest_length(q0, behind, RADIUS_M) > d + 2.0 * RADIUS_M


def test_zero_length_and_coincident_poses() -> None:
    for q0 in _random_starts(100, 13):
        same_yaw_wrapped = (q0[0], q0[1], q0[2] + TWO_PI)
        for family in FAMILIES:
            for q1 in (q0, same_yaw_wrapped):
                single, listed, batch = _all_lengths(family, q0, q1)
                assert single == pytest.approx(0.0, abs=1e-9)
                assert listed == pytest.approx(0.0, abs=1e-9)
                assert batch == pytest.approx(0.0, abs=1e-9)
            path = family.candidates(q0, q0, RADIUS_M)[0]
            samples = path.sample(0.05)
            assert samples.shape == (1, 3) and np.allclose(samples[0], q0, atol=1e-12)
        # a tiny step ahead is that step, for both families
        tiny = advance(q0, "S", 1e-6, RADIUS_M)
        for family in FAMILIES:
            assert family.shortest_length(q0, tiny, RADIUS_M) == pytest.approx(1e-6, abs=1e-9)


def test_turning_on_the_spot_positions_coincide() -> None:
    # the same position, heading turned by phi: Reeds–Shepp's answer is the same whichever
    # way it is asked (symmetric), positive, and at least the turning bound r*min(phi, 2pi-phi)
    for phi in (0.1, 0.5, 1.0, math.pi / 2, 2.0, 3.0, math.pi):
        q0 = (0.0, 0.0, 0.3)
        q1 = (0.0, 0.0, 0.3 + phi)
        there = reeds_shepp.shortest_length(q0, q1, RADIUS_M)
        back = reeds_shepp.shortest_length(q1, q0, RADIUS_M)
        bound = RADIUS_M * min(phi, TWO_PI - phi)
        assert there == pytest.approx(back, abs=1e-9)
        assert there >= bound - 1e-9
        assert dubins.shortest_length(q0, q1, RADIUS_M) >= there - 1e-9
        for family in FAMILIES:
            best = family.candidates(q0, q1, RADIUS_M)[0]
            end = best.sample(0.05)[-1]
            assert np.allclose(end[:2], q1[:2], atol=1e-9)
            assert math.isclose(math.cos(end[2] - q1[2]), 1.0, abs_tol=1e-12)
