"""Dubins curves against an independent numeric solution, the thesis's construction, and
the metric's symmetries."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planners import dubins, reeds_shepp

RADIUS = 1.71
TWO_PI = 2 * math.pi


def _random_poses(rng: np.random.Generator, n: int, box: float = 20.0) -> np.ndarray:
    return np.column_stack(
        [rng.uniform(0, box, n), rng.uniform(0, box, n), rng.uniform(-math.pi, math.pi, n)]
    )


# --------------------------------------------------------------------------- independent solver
# Circle geometry and 1-D root finding on the first arc, sharing nothing with the
# closed-form solver: for a trial first arc t, the rest of a CSC word is fixed by the
# tangency of the straight to the goal circle, and the rest of a CCC word by the middle
# circle touching the goal circle; the roots of that condition in t are the paths.


def _drive(x, y, th, k, s, r):
    """Pose after an arc of signed length s (m) with turn sign k (+1 left, -1 right)."""
    th1 = th + k * s / r
    return x + k * r * (np.sin(th1) - np.sin(th)), y + k * r * (np.cos(th) - np.cos(th1)), th1


def _centre(x, y, th, k, r):
    """Centre of the turning circle with sign k at a pose."""
    return x - k * r * np.sin(th), y + k * r * np.cos(th)


def _roots(f, lo: float, hi: float, n: int = 1441) -> list[float]:
    """All sign changes of the vectorised f on [lo, hi], refined by bisection."""
    t = np.linspace(lo, hi, n)
    v = f(t)
    idx = np.nonzero(np.signbit(v[:-1]) != np.signbit(v[1:]))[0]
    a, b = t[idx], t[idx + 1]
    fa = v[idx]
    for _ in range(60):
        m = 0.5 * (a + b)
        fm = f(m)
        left = np.signbit(fm) == np.signbit(fa)
        a, fa = np.where(left, m, a), np.where(left, fm, fa)
        b = np.where(left, b, m)
    return list(0.5 * (a + b))


def brute_dubins(q0, q1, r: float) -> dict[str, list[float]]:
    """Every forward path of each word found numerically: word -> list of lengths (m)."""
    x0, y0, th0 = q0
    x1, y1, th1 = q1
    found: dict[str, list[float]] = {w: [] for w in dubins.WORDS}
    sign = {"L": 1.0, "R": -1.0}
    for a in "LR":
        for c in "LR":
            ka, kc = sign[a], sign[c]
            gx, gy = _centre(x1, y1, th1, kc, r)

            def residual(t, ka=ka, kc=kc, gx=gx, gy=gy):
                ax, ay, h = _drive(x0, y0, th0, ka, t * r, r)
                # the point of the goal circle where the heading is h
                bx, by = gx + kc * r * np.sin(h), gy - kc * r * np.cos(h)
                return np.cos(h) * (by - ay) - np.sin(h) * (bx - ax)

            for t in _roots(residual, 0.0, TWO_PI):
                ax, ay, h = _drive(x0, y0, th0, ka, t * r, r)
                bx, by = gx + kc * r * math.sin(h), gy - kc * r * math.cos(h)
                u = math.cos(h) * (bx - ax) + math.sin(h) * (by - ay)
                if u < -1e-9:
                    continue
                v = (kc * (th1 - h)) % TWO_PI
                found[a + "S" + c].append(r * (t + v) + max(u, 0.0))
        # CCC: outer circles of the same sense, the middle one of the other
        ka, kb = sign[a], -sign[a]
        gx, gy = _centre(x1, y1, th1, ka, r)

        def gap(t, ka=ka, kb=kb, gx=gx, gy=gy):
            px, py, h = _drive(x0, y0, th0, ka, t * r, r)
            cx, cy = _centre(px, py, h, kb, r)
            return np.hypot(gx - cx, gy - cy) - 2 * r

        for t in _roots(gap, 0.0, TWO_PI):
            px, py, h = _drive(x0, y0, th0, ka, t * r, r)
            cx, cy = _centre(px, py, h, kb, r)
            jx, jy = 0.5 * (cx + gx), 0.5 * (cy + gy)
            hj = math.atan2(kb * (jx - cx), -kb * (jy - cy))
            u = (kb * (hj - h)) % TWO_PI
            v = (ka * (th1 - hj)) % TWO_PI
            found[a + ("R" if a == "L" else "L") + a].append(r * (t + u + v))
    return found


# --------------------------------------------------------------------------- independent check
# Integrate the car's kinematics with RK4 in small steps (not the closed-form arcs).


def _integrate(q0, segments, r: float, steps: int = 400) -> tuple[float, float, float]:
    x, y, th = (float(v) for v in q0)
    for seg_type, length in segments:
        k = {"L": 1.0, "S": 0.0, "R": -1.0}[seg_type] / r
        h = length / steps
        for _ in range(steps):

            def f(state, k=k):
                return np.array([math.cos(state[2]), math.sin(state[2]), k])

            s = np.array([x, y, th])
            k1 = f(s)
            k2 = f(s + 0.5 * h * k1)
            k3 = f(s + 0.5 * h * k2)
            k4 = f(s + h * k3)
            x, y, th = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x, y, th


def _pose_error(a, b) -> float:
    dyaw = (a[2] - b[2] + math.pi) % TWO_PI - math.pi
    return max(math.hypot(a[0] - b[0], a[1] - b[1]), abs(dyaw))


# --------------------------------------------------------------------------- tests


def test_shortest_length_matches_numeric_search() -> None:
    rng = np.random.default_rng(1)
    q0s, q1s = _random_poses(rng, 300), _random_poses(rng, 300)
    ccc_best = 0
    for q0, q1 in zip(q0s, q1s, strict=True):
        brute = brute_dubins(q0, q1, RADIUS)
        ours = dubins.word_lengths(q0, q1, RADIUS)
        for word in dubins.CSC_WORDS:
            # a CSC word has one forward solution or none
            assert len(brute[word]) == (1 if word in ours else 0), word
            if word in ours:
                assert ours[word] == pytest.approx(brute[word][0], abs=1e-7)
        for word in ("RLR", "LRL"):
            if word in ours:
                # ours is the solution whose middle arc exceeds pi (the one that can be
                # optimal); the numeric search also finds the other
                assert min(abs(ours[word] - v) for v in brute[word]) < 1e-7
        best_brute = min(v for vs in brute.values() for v in vs)
        assert dubins.shortest_length(q0, q1, RADIUS) == pytest.approx(best_brute, abs=1e-7)
        ccc_best += min(ours, key=ours.__getitem__) in ("RLR", "LRL")
    assert ccc_best > 0  # the sample exercises the CCC words


def test_every_candidate_reaches_goal_when_integrated() -> None:
    rng = np.random.default_rng(2)
    q0s, q1s = _random_poses(rng, 8), _random_poses(rng, 8)
    for q0, q1 in zip(q0s, q1s, strict=True):
        cands = dubins.candidates(q0, q1, RADIUS)
        assert 4 <= len(cands) <= 6
        lengths = [p.length for p in cands]
        assert lengths == sorted(lengths)
        for p in cands:
            assert all(length >= 0.0 for length in p.segment_lengths)
            assert "".join(p.segment_types) == p.word
            assert _pose_error(_integrate(q0, p.segments, RADIUS), q1) < 1e-6


def test_batch_equals_single_queries() -> None:
    rng = np.random.default_rng(3)
    q0s, q1s = _random_poses(rng, 3000), _random_poses(rng, 3000)
    batch = dubins.batch_shortest_length(q0s, q1s, RADIUS)
    single = [dubins.shortest_length(a, b, RADIUS) for a, b in zip(q0s, q1s, strict=True)]
    assert batch.shape == (3000,)
    np.testing.assert_allclose(batch, single, rtol=0, atol=1e-9)
    words = dubins.batch_word_lengths(q0s, q1s, RADIUS)
    assert words.shape == (3000, 6)
    np.testing.assert_allclose(words.min(axis=1), batch, rtol=0, atol=1e-9)
    # one pose against many broadcasts
    one = dubins.batch_shortest_length(q0s[0], q1s[:5], RADIUS)
    np.testing.assert_allclose(one, [dubins.shortest_length(q0s[0], b, RADIUS) for b in q1s[:5]])


def test_ccc_words_matter() -> None:
    """In a 20 m box with r = 1.71 m a CCC word is the shortest in about 5 % of queries,
    and there the best CSC word can be more than twice as long."""
    rng = np.random.default_rng(4)
    q0s, q1s = _random_poses(rng, 40000), _random_poses(rng, 40000)
    words = dubins.batch_word_lengths(q0s, q1s, RADIUS)
    best = words.min(axis=1)
    ccc = words[:, 4:].min(axis=1) < words[:, :4].min(axis=1)
    assert 0.03 < ccc.mean() < 0.07
    assert (words[:, :4].min(axis=1) / best).max() > 2.0


def test_thesis_construction_agrees_with_closed_form() -> None:
    rng = np.random.default_rng(5)
    q0s, q1s = _random_poses(rng, 300), _random_poses(rng, 300)
    for q0, q1 in zip(q0s, q1s, strict=True):
        ours = {p.word: p for p in dubins.candidates(q0, q1, RADIUS)}
        thesis = dubins.thesis_csc_candidates(q0, q1, RADIUS)
        assert [p.word for p in thesis] == sorted(
            (w for w in ours if w in dubins.CSC_WORDS), key=lambda w: ours[w].length
        )
        for p in thesis:
            np.testing.assert_allclose(p.segment_lengths, ours[p.word].segment_lengths, atol=1e-9)


def test_thesis_validation_example() -> None:
    """q_I = (-30, 30, 0), q_G = (30, -30, pi/4): the four CSC words of figs. 5.18-5.21,
    and the LSR geometry of fig. 5.22 (both turns pass angular position 0)."""
    q_i, q_g = (-30.0, 30.0, 0.0), (30.0, -30.0, math.pi / 4)
    words = {p.word for p in dubins.candidates(q_i, q_g, RADIUS)}
    assert {"LSL", "RSR", "RSL", "LSR"} <= words
    built = dubins.thesis_csc_construction(q_i, q_g, RADIUS)
    assert set(built) == {"LSL", "RSR", "RSL", "LSR"}
    lsr = built["LSR"]
    r = RADIUS
    # circles of eq. 5.10: left of q_I, right of q_G
    assert lsr.centre_out == pytest.approx((-30.0, 30.0 + r))
    assert lsr.centre_in == pytest.approx(
        (30.0 + r * math.sin(math.pi / 4), -30.0 - r * math.cos(math.pi / 4))
    )
    a, b = np.array(lsr.point_a), np.array(lsr.point_b)
    ca, cb = np.array(lsr.centre_out), np.array(lsr.centre_in)
    assert np.linalg.norm(a - ca) == pytest.approx(r) and np.linalg.norm(b - cb) == pytest.approx(r)
    # AB is tangent to both circles, and an inner tangent (centres on opposite sides)
    ab = b - a
    assert abs((a - ca) @ ab) < 1e-9 and abs((b - cb) @ ab) < 1e-9
    cross = lambda u, v: u[0] * v[1] - u[1] * v[0]  # noqa: E731
    assert cross(ab, ca - a) * cross(ab, cb - b) < 0
    # fig. 5.22: L1 = L1_1 + L1_2 (theta_out > theta_c) and R2 = R2_1 + R2_2
    assert lsr.theta_out == pytest.approx(1.5 * math.pi)
    assert lsr.exit_wraps and lsr.entry_wraps
    assert lsr.exit_arc_rad > math.pi and lsr.entry_arc_rad > math.pi
    # the closed-form LSR passes through A and B
    ours = next(p for p in dubins.candidates(q_i, q_g, RADIUS) if p.word == "LSR")
    s_a = abs(ours.segment_lengths[0])
    s_b = s_a + abs(ours.segment_lengths[1])
    assert np.allclose(ours.pose_at(s_a)[:2], a, atol=1e-9)
    assert np.allclose(ours.pose_at(s_b)[:2], b, atol=1e-9)
    assert ours.length == pytest.approx(lsr.path.length, abs=1e-9)


def test_zero_distance() -> None:
    for q in [(0.0, 0.0, 0.0), (3.0, -4.0, 2.0), (1.0, 1.0, math.pi)]:
        assert dubins.shortest_length(q, q, RADIUS) == 0.0
        q_turned = (q[0], q[1], q[2] + TWO_PI)
        assert dubins.shortest_length(q, q_turned, RADIUS) == pytest.approx(0.0, abs=1e-9)
        (p,) = dubins.candidates(q, q, RADIUS)[:1]
        assert p.length == 0.0
    assert dubins.batch_shortest_length([(0.0, 0.0, 1.0)], [(0.0, 0.0, 1.0)], RADIUS)[0] == 0.0


def test_straight_ahead_is_the_distance() -> None:
    cands = dubins.candidates((0.0, 0.0, 0.3), (10 * math.cos(0.3), 10 * math.sin(0.3), 0.3), 2.0)
    assert cands[0].length == pytest.approx(10.0)
    # the four CSC words all collapse to the same straight line: returned once
    assert sum(p.length == pytest.approx(10.0) for p in cands) == 1


def test_metric_properties() -> None:
    rng = np.random.default_rng(6)
    q0s, q1s = _random_poses(rng, 2000), _random_poses(rng, 2000)
    d = dubins.batch_shortest_length(q0s, q1s, RADIUS)
    euclid = np.hypot(*(q1s - q0s)[:, :2].T)
    rs = reeds_shepp.batch_shortest_length(q0s, q1s, RADIUS)
    assert np.all(d >= euclid - 1e-9)
    assert np.all(rs <= d + 1e-9)
    # upper bound d + kappa*pi*r, kappa < 2.658 (Savla, Frazzoli & Bullo 2008)
    assert np.all(d <= euclid + 2.658 * math.pi * RADIUS)
    # mirror image (y -> -y, yaw -> -yaw) swaps L and R, same length
    mirror = np.array([1.0, -1.0, -1.0])
    np.testing.assert_allclose(
        dubins.batch_shortest_length(q0s * mirror, q1s * mirror, RADIUS), d, atol=1e-9
    )
    # driving the path backwards: from q1 turned round to q0 turned round
    turn = np.array([0.0, 0.0, math.pi])
    np.testing.assert_allclose(
        dubins.batch_shortest_length(q1s + turn, q0s + turn, RADIUS), d, atol=1e-9
    )
    # rigid motion of both poses
    c, s = math.cos(0.7), math.sin(0.7)

    def move(q):
        return np.column_stack(
            [c * q[:, 0] - s * q[:, 1] + 5, s * q[:, 0] + c * q[:, 1] - 2, q[:, 2] + 0.7]
        )

    np.testing.assert_allclose(
        dubins.batch_shortest_length(move(q0s), move(q1s), RADIUS), d, atol=1e-9
    )
    # the problem scales with the radius
    np.testing.assert_allclose(
        dubins.batch_shortest_length(q0s * [3, 3, 1], q1s * [3, 3, 1], 3 * RADIUS),
        3 * d,
        rtol=1e-12,
    )


def test_two_pi_r_over_distance_is_not_a_bound() -> None:
    """Turning round on the spot costs 7*pi/3 r (LRL), more than distance + 2*pi*r."""
    length = dubins.shortest_length((0.0, 0.0, 0.0), (0.0, 0.0, math.pi), 1.0)
    assert length == pytest.approx(7 * math.pi / 3)
    assert dubins.shortest_path((0.0, 0.0, 0.0), (0.0, 0.0, math.pi), 1.0).word in ("LRL", "RLR")


def test_sub_paths_are_optimal() -> None:
    """d(q0, mid) + d(mid, q1) = d(q0, q1) for a pose mid on the shortest path."""
    rng = np.random.default_rng(7)
    q0s, q1s = _random_poses(rng, 100), _random_poses(rng, 100)
    for q0, q1 in zip(q0s, q1s, strict=True):
        p = dubins.shortest_path(q0, q1, RADIUS)
        s = rng.uniform(0.0, p.length)
        mid = p.pose_at(s)
        assert dubins.shortest_length(q0, mid, RADIUS) == pytest.approx(s, abs=1e-7)
        assert dubins.shortest_length(mid, q1, RADIUS) == pytest.approx(p.length - s, abs=1e-7)


@pytest.mark.parametrize(
    ("q0", "q1", "radius", "name"),
    [
        ((math.nan, 0.0, 0.0), (1.0, 1.0, 0.0), 1.0, "q0"),
        ((0.0, 0.0, 0.0), (1.0, math.inf, 0.0), 1.0, "q1"),
        ((0.0, 0.0), (1.0, 1.0, 0.0), 1.0, "q0"),
        ((0.0, 0.0, 0.0), (1.0, 1.0, 0.0), 0.0, "radius"),
        ((0.0, 0.0, 0.0), (1.0, 1.0, 0.0), -1.0, "radius"),
        ((0.0, 0.0, 0.0), (1.0, 1.0, 0.0), math.nan, "radius"),
    ],
)
def test_bad_input(q0, q1, radius, name) -> None:
    for fn in (dubins.shortest_length, dubins.candidates, dubins.thesis_csc_candidates):
        with pytest.raises(ValueError, match=name):
            fn(q0, q1, radius)
    with pytest.raises(ValueError, match=name):
        dubins.batch_shortest_length([q0], [q1], radius)
