"""Reeds–Shepp curves against an independent numeric search over the word families, step by
step integration of every candidate, and the metric's symmetries."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest
from scipy.optimize import minimize_scalar

from planners import dubins, reeds_shepp

RADIUS = 1.71
TWO_PI = 2 * math.pi
HALF_PI = math.pi / 2


def _random_poses(rng: np.random.Generator, n: int, box: float = 20.0) -> np.ndarray:
    return np.column_stack(
        [rng.uniform(0, box, n), rng.uniform(0, box, n), rng.uniform(-math.pi, math.pi, n)]
    )


def _wrap(a):
    """Angle(s) to [-pi, pi)."""
    return (np.asarray(a) + math.pi) % TWO_PI - math.pi


# --------------------------------------------------------------------------- independent search
# Circle geometry with signed arcs (any sign = forward or reverse), sharing nothing with the
# closed-form solver.  Arcs are in radians, turn sign k = +1 left / -1 right; an arc of
# angle a and a - 2*pi reach the same pose, so first/last arcs range over [-pi, pi].


def _drive(x, y, th, k, a, r):
    """Pose after turning by signed angle a (rad) on the circle of sign k."""
    th1 = th + k * a
    return x + k * r * (np.sin(th1) - np.sin(th)), y + k * r * (np.cos(th) - np.cos(th1)), th1


def _centre(x, y, th, k, r):
    return x - k * r * np.sin(th), y + k * r * np.cos(th)


def _heading_on(cx, cy, px, py, k):
    """Heading of a car at point p on the circle of sign k centred at c."""
    return np.arctan2(k * (px - cx), -k * (py - cy))


def _roots(f, lo: float, hi: float, m: int, n: int = 1441) -> tuple[np.ndarray, np.ndarray]:
    """All sign changes of f(t, i) on [lo, hi] for the m problems i = 0..m-1, refined by
    bisection; returns (roots, problem index)."""
    t = np.linspace(lo, hi, n)
    v = f(t[np.newaxis, :], np.arange(m)[:, np.newaxis])
    i, j = np.nonzero(np.signbit(v[:, :-1]) != np.signbit(v[:, 1:]))
    a, b, fa = t[j], t[j + 1], v[i, j]
    for _ in range(60):
        mid = 0.5 * (a + b)
        fm = f(mid, i)
        left = np.signbit(fm) == np.signbit(fa)
        a, fa = np.where(left, mid, a), np.where(left, fm, fa)
        b = np.where(left, b, mid)
    return 0.5 * (a + b), i


def _csc_family(q0, q1, r: float) -> float:
    """C [C90] S [C90] C with free signs: CSC, C|C90SC, CSC90|C, C|C90SC90|C (and more).

    For a trial first arc t the straight's heading is fixed, and it must be tangent to the
    goal circle (after the optional fixed quarter turn): the roots in t are the paths."""
    x0, y0, th0 = q0
    x1, y1, th1 = q1
    fixed = [(0.0, 0.0)] + [(k, a) for k in (1.0, -1.0) for a in (HALF_PI, -HALF_PI)]
    combos = np.array(
        [
            (k1, k_last, pk, pa, sk, sa)
            for k1 in (1.0, -1.0)
            for k_last in (1.0, -1.0)
            for pk, pa in fixed
            for sk, sa in fixed
        ]
    )
    k1, k_last, pre_k, pre_a, post_k, post_a = combos.T
    gx, gy = _centre(x1, y1, th1, k_last, r)

    def geometry(t, i):
        x, y, h = _drive(x0, y0, th0, k1[i], t, r)
        x, y, h = _drive(x, y, h, pre_k[i], pre_a[i], r)  # k = 0: no quarter turn
        ox, oy, h4 = _drive(0.0, 0.0, h, post_k[i], post_a[i], r)
        cx, cy = _centre(ox, oy, h4, k_last[i], r)  # goal circle seen from the straight's end
        return h, h4, gx[i] - x - cx, gy[i] - y - cy

    def residual(t, i):
        h, _, wx, wy = geometry(t, i)
        return np.cos(h) * wy - np.sin(h) * wx

    t, i = _roots(residual, -math.pi, math.pi, len(combos))
    h, h4, wx, wy = geometry(t, i)
    u = np.cos(h) * wx + np.sin(h) * wy
    arcs = np.abs(t) + np.abs(_wrap(th1 - h4)) + np.abs(pre_a[i]) + np.abs(post_a[i])
    return float(np.min(r * arcs + np.abs(u), initial=math.inf))


def _ccc_family(q0, q1, r: float) -> float:
    """C C C with free signs: C|C|C, C|CC, CC|C (and the forward CCC).

    For a trial first arc t the middle circle is fixed and must touch the goal circle."""
    x0, y0, th0 = q0
    x1, y1, th1 = q1
    k1 = np.array([1.0, -1.0])
    k2 = -k1
    gx, gy = _centre(x1, y1, th1, k1, r)

    def middle(t, i):
        x, y, h = _drive(x0, y0, th0, k1[i], t, r)
        cx, cy = _centre(x, y, h, k2[i], r)
        return h, cx, cy

    def gap(t, i):
        _, cx, cy = middle(t, i)
        return np.hypot(gx[i] - cx, gy[i] - cy) - 2 * r

    t, i = _roots(gap, -math.pi, math.pi, 2)
    h, cx, cy = middle(t, i)
    hj = _heading_on(cx, cy, 0.5 * (cx + gx[i]), 0.5 * (cy + gy[i]), k2[i])
    arcs = np.abs(t) + np.abs(_wrap(hj - h)) + np.abs(_wrap(th1 - hj))
    return float(np.min(r * arcs, initial=math.inf))


def _cccc_family(q0, q1, r: float) -> float:
    """C C C C with free signs and free arcs (contains CCu|CuC and C|CuCu|C): a one-
    parameter family, minimised over the first arc."""
    x0, y0, th0 = q0
    x1, y1, th1 = q1
    best = math.inf
    for k1 in (1.0, -1.0):
        k2 = -k1
        gx, gy = _centre(x1, y1, th1, k2, r)  # the fourth circle turns like the second
        for side in (1.0, -1.0):

            def length(t, k1=k1, k2=k2, gx=gx, gy=gy, side=side):
                t = np.asarray(t, dtype=float)
                x, y, h1 = _drive(x0, y0, th0, k1, t, r)
                c2x, c2y = _centre(x, y, h1, k2, r)
                dx, dy = gx - c2x, gy - c2y
                dist = np.hypot(dx, dy)
                half = np.sqrt(np.maximum(4 * r * r - 0.25 * dist * dist, 0.0))
                c3x = 0.5 * (c2x + gx) - side * half * dy / dist
                c3y = 0.5 * (c2y + gy) + side * half * dx / dist
                h23 = _heading_on(c2x, c2y, 0.5 * (c2x + c3x), 0.5 * (c2y + c3y), k2)
                h34 = _heading_on(c3x, c3y, 0.5 * (c3x + gx), 0.5 * (c3y + gy), k1)
                arcs = np.abs(t) + np.abs(_wrap(h23 - h1)) + np.abs(_wrap(h34 - h23))
                arcs = arcs + np.abs(_wrap(th1 - h34))
                return np.where(dist <= 4 * r, r * arcs, np.inf)

            grid = np.linspace(-math.pi, math.pi, 2881)
            values = length(grid)
            if not np.isfinite(values).any():
                continue
            step = grid[1] - grid[0]
            for i in np.argsort(values)[:3]:
                if not np.isfinite(values[i]):
                    continue
                res = minimize_scalar(
                    lambda t, length=length: float(length(t)),
                    bounds=(grid[i] - step, grid[i] + step),
                    method="bounded",
                    options={"xatol": 1e-12},
                )
                best = min(best, float(res.fun), float(values[i]))
    return best


def brute_reeds_shepp(q0, q1, r: float) -> tuple[float, str]:
    """Shortest path over all nine Reeds–Shepp families, found numerically."""
    with np.errstate(invalid="ignore", divide="ignore"):
        found = {
            "CSC-like": _csc_family(q0, q1, r),
            "CCC": _ccc_family(q0, q1, r),
            "CCCC": _cccc_family(q0, q1, r),
        }
    family = min(found, key=found.__getitem__)
    return found[family], family


# --------------------------------------------------------------------------- independent check


def _integrate(q0, segments, r: float, steps: int = 300) -> tuple[float, float, float]:
    """RK4 on x' = cos th, y' = sin th, th' = k, arc length signed (reverse < 0)."""
    state = np.array([float(v) for v in q0])
    for seg_type, length in segments:
        k = {"L": 1.0, "S": 0.0, "R": -1.0}[seg_type] / r
        h = length / steps

        def f(s, k=k):
            return np.array([math.cos(s[2]), math.sin(s[2]), k])

        for _ in range(steps):
            k1 = f(state)
            k2 = f(state + 0.5 * h * k1)
            k3 = f(state + 0.5 * h * k2)
            k4 = f(state + h * k3)
            state = state + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return float(state[0]), float(state[1]), float(state[2])


def _pose_error(a, b) -> float:
    return max(math.hypot(a[0] - b[0], a[1] - b[1]), abs(float(_wrap(a[2] - b[2]))))


# --------------------------------------------------------------------------- tests


def test_word_set() -> None:
    assert len(reeds_shepp.BASE_WORDS) == 12
    assert len(reeds_shepp.WORDS) == 48 == len(set(reeds_shepp.WORDS))
    for word in reeds_shepp.WORDS:
        assert len(word) % 2 == 0 and set(word[1::2]) <= {"+", "-"}
    # closed under time-flip and reflection
    flip = str.maketrans("+-", "-+")
    swap = str.maketrans("LR", "RL")
    for word in reeds_shepp.WORDS:
        assert word.translate(flip) in reeds_shepp.WORDS
        assert word.translate(swap) in reeds_shepp.WORDS


def test_shortest_length_matches_numeric_search() -> None:
    rng = np.random.default_rng(21)
    n = 200
    q0s, q1s = _random_poses(rng, n, box=12.0), _random_poses(rng, n, box=12.0)
    families: Counter[str] = Counter()
    for q0, q1 in zip(q0s, q1s, strict=True):
        brute, family = brute_reeds_shepp(q0, q1, RADIUS)
        ours = reeds_shepp.shortest_length(q0, q1, RADIUS)
        assert ours == pytest.approx(brute, abs=1e-6), (q0, q1, family)
        families[family] += 1
    # the sample exercises several families, not only CSC
    assert len(families) >= 2, families


def test_short_range_queries_match_numeric_search() -> None:
    """Close poses, where the cusped words (CCCC, C|C90SC) are optimal."""
    rng = np.random.default_rng(22)
    n = 60
    q0s = np.zeros((n, 3))
    q1s = np.column_stack(
        [rng.uniform(-3, 3, n), rng.uniform(-3, 3, n), rng.uniform(-math.pi, math.pi, n)]
    )
    words: Counter[int] = Counter()
    for q0, q1 in zip(q0s, q1s, strict=True):
        brute, _ = brute_reeds_shepp(q0, q1, 1.0)
        path = reeds_shepp.shortest_path(q0, q1, 1.0)
        assert path.length == pytest.approx(brute, abs=1e-6), (q1, path.word)
        words[len(path.segments)] += 1
    assert words[4] + words[5] > 0  # four- and five-segment words occur


def test_every_candidate_reaches_goal_when_integrated() -> None:
    rng = np.random.default_rng(23)
    q0s, q1s = _random_poses(rng, 6, box=8.0), _random_poses(rng, 6, box=8.0)
    seen: set[str] = set()
    for q0, q1 in zip(q0s, q1s, strict=True):
        cands = reeds_shepp.candidates(q0, q1, RADIUS)
        assert len(cands) >= 4
        lengths = [p.length for p in cands]
        assert lengths == sorted(lengths)
        for p in cands:
            seen.add(p.word)
            assert p.word in reeds_shepp.WORDS
            assert "".join(p.segment_types) == p.word[::2]
            for d, s in zip(p.directions, p.segment_lengths, strict=True):
                assert s == 0.0 or (s > 0) == (d > 0)
            assert _pose_error(_integrate(q0, p.segments, RADIUS), q1) < 1e-6, p.word
    assert len(seen) >= 12


def test_batch_equals_single_queries() -> None:
    rng = np.random.default_rng(24)
    q0s, q1s = _random_poses(rng, 1500), _random_poses(rng, 1500)
    batch = reeds_shepp.batch_shortest_length(q0s, q1s, RADIUS)
    single = [reeds_shepp.shortest_length(a, b, RADIUS) for a, b in zip(q0s, q1s, strict=True)]
    assert batch.shape == (1500,)
    np.testing.assert_allclose(batch, single, rtol=0, atol=1e-9)
    cands = [
        reeds_shepp.candidates(a, b, RADIUS)[0].length
        for a, b in zip(q0s[:200], q1s[:200], strict=True)
    ]
    np.testing.assert_allclose(cands, single[:200], rtol=0, atol=1e-9)


def test_metric_properties() -> None:
    rng = np.random.default_rng(25)
    n = 2000
    q0s, q1s, q2s = _random_poses(rng, n), _random_poses(rng, n), _random_poses(rng, n)
    d = reeds_shepp.batch_shortest_length(q0s, q1s, RADIUS)
    euclid = np.hypot(*(q1s - q0s)[:, :2].T)
    assert np.all(d >= euclid - 1e-9)
    assert np.all(d <= dubins.batch_shortest_length(q0s, q1s, RADIUS) + 1e-9)
    # symmetric: drive the path backwards
    np.testing.assert_allclose(reeds_shepp.batch_shortest_length(q1s, q0s, RADIUS), d, atol=1e-9)
    # reflection in the x axis
    mirror = np.array([1.0, -1.0, -1.0])
    np.testing.assert_allclose(
        reeds_shepp.batch_shortest_length(q0s * mirror, q1s * mirror, RADIUS), d, atol=1e-9
    )
    # time-flip: both poses turned round (forward and reverse exchange)
    turn = np.array([0.0, 0.0, math.pi])
    np.testing.assert_allclose(
        reeds_shepp.batch_shortest_length(q0s + turn, q1s + turn, RADIUS), d, atol=1e-9
    )
    # triangle inequality
    d02 = reeds_shepp.batch_shortest_length(q0s, q2s, RADIUS)
    d21 = reeds_shepp.batch_shortest_length(q2s, q1s, RADIUS)
    assert np.all(d <= d02 + d21 + 1e-9)
    # rigid motion and scale
    c, s = math.cos(-1.1), math.sin(-1.1)

    def move(q):
        return np.column_stack(
            [c * q[:, 0] - s * q[:, 1] - 3, s * q[:, 0] + c * q[:, 1] + 8, q[:, 2] - 1.1]
        )

    np.testing.assert_allclose(
        reeds_shepp.batch_shortest_length(move(q0s), move(q1s), RADIUS), d, atol=1e-9
    )
    np.testing.assert_allclose(
        reeds_shepp.batch_shortest_length(q0s * [2, 2, 1], q1s * [2, 2, 1], 2 * RADIUS),
        2 * d,
        rtol=1e-12,
    )


def test_sub_paths_are_optimal() -> None:
    """d(q0, mid) = s and d(mid, q1) = L - s for a pose mid at arc s on the shortest path."""
    rng = np.random.default_rng(26)
    q0s, q1s = _random_poses(rng, 100, box=10.0), _random_poses(rng, 100, box=10.0)
    for q0, q1 in zip(q0s, q1s, strict=True):
        p = reeds_shepp.shortest_path(q0, q1, RADIUS)
        s = rng.uniform(0.0, p.length)
        mid = p.pose_at(s)
        assert reeds_shepp.shortest_length(q0, mid, RADIUS) == pytest.approx(s, abs=1e-7)
        assert reeds_shepp.shortest_length(mid, q1, RADIUS) == pytest.approx(p.length - s, abs=1e-7)


def test_reversing_beats_dubins_behind() -> None:
    """A goal straight behind is reached in reverse at exactly the distance."""
    p = reeds_shepp.shortest_path((0.0, 0.0, 0.0), (-5.0, 0.0, 0.0), RADIUS)
    assert p.length == pytest.approx(5.0)
    assert p.directions[[abs(s) > 0 for s in p.segment_lengths].index(True)] == -1
    poses, direction = p.sample_with_direction(0.5)
    assert np.all(direction == -1) and np.allclose(poses[:, 1:], 0.0, atol=1e-12)
    assert dubins.shortest_length((0.0, 0.0, 0.0), (-5.0, 0.0, 0.0), RADIUS) > 5.0 + 2 * RADIUS


def test_zero_distance() -> None:
    for q in [(0.0, 0.0, 0.0), (3.0, -4.0, 2.0), (1.0, 1.0, -math.pi)]:
        assert reeds_shepp.shortest_length(q, q, RADIUS) == 0.0
        assert reeds_shepp.shortest_length(q, (q[0], q[1], q[2] - TWO_PI), RADIUS) == pytest.approx(
            0.0, abs=1e-9
        )
        assert reeds_shepp.candidates(q, q, RADIUS)[0].length == 0.0
    assert reeds_shepp.batch_shortest_length([(1.0, 2.0, 3.0)], [(1.0, 2.0, 3.0)], RADIUS)[0] == 0.0


@pytest.mark.parametrize(
    ("q0", "q1", "radius", "name"),
    [
        ((math.nan, 0.0, 0.0), (1.0, 1.0, 0.0), 1.0, "q0"),
        ((0.0, 0.0, 0.0), (1.0, 1.0, -math.inf), 1.0, "q1"),
        ((0.0, 0.0, 0.0), "abc", 1.0, "q1"),
        ((0.0, 0.0, 0.0), (1.0, 1.0, 0.0), 0.0, "radius"),
        ((0.0, 0.0, 0.0), (1.0, 1.0, 0.0), math.inf, "radius"),
    ],
)
def test_bad_input(q0, q1, radius, name) -> None:
    for fn in (reeds_shepp.shortest_length, reeds_shepp.candidates):
        with pytest.raises(ValueError, match=name):
            fn(q0, q1, radius)
    with pytest.raises(ValueError, match=name):
        reeds_shepp.batch_shortest_length([q0], [q1], radius)
