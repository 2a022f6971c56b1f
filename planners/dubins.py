"""Dubins paths: the six forward-only shortest-path words, closed form and batched.

Dubins (1957) showed that the shortest forward-only path of bounded curvature between two
poses is one of the six words LSL, RSR, RSL, LSR, RLR, LRL.  Each word is solved here in
closed form on the problem normalised by the turning radius (Shkel & Lumelsky 2001, the way
OMPL's ``DubinsStateSpace`` does): ``d = dist / r`` and the start/goal headings ``alpha``,
``beta`` measured from the line joining the two positions.  The per-word solvers are written
once against a small maths interface (``paths.ScalarOps`` / ``paths.ArrayOps``) and serve both
the single-query API and the vectorised batch.

The thesis's own construction (algorithm 5.1, appendix A: circles at both poses, tangents
between them, only the four CSC words) is kept in ``thesis_csc_construction`` as an
independent check of the CSC words.

References
----------
L. E. Dubins, "On curves of minimal length with a constraint on average curvature, and with
prescribed initial and terminal positions and tangents", Amer. J. Math. 79(3), 1957.
A. M. Shkel, V. Lumelsky, "Classification of the Dubins set", Robotics and Autonomous
Systems 34, 2001.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planners.paths import (
    TWO_PI,
    ArrayOps,
    Ops,
    Path,
    Pose,
    ScalarOps,
    as_pose,
    as_poses,
    check_radius,
    dedupe_and_sort,
)

# Tolerance (on normalised lengths/angles) for word feasibility and for snapping turns of
# ~2*pi to zero.
EPS = 1e-10

#: Centre distance (normalised) below which the two circles of an LSL or RSR word are one
#: circle: the straight vanishes and the word is the single arc from the start heading to
#: the goal heading (the end moves by less than ``SAME_CIRCLE * r``, far inside
#: ``paths.ENDPOINT_TOL_M``). Without it the direction of the vanishing straight is
#: ``atan2`` of rounding noise, and the word may go once more round the circle, +2*pi*r.
SAME_CIRCLE = 1e-7
#: Rounding noise (normalised length) of the centre offsets: the direction of a straight of
#: normalised length p is known to ``ANGLE_NOISE / p`` rad, and a turn within that of 0 or
#: 2*pi is no turn (not a full loop).
ANGLE_NOISE = 1e-14

WORDS = ("LSL", "RSR", "RSL", "LSR", "RLR", "LRL")
CSC_WORDS = WORDS[:4]
_ORDER = {w: i for i, w in enumerate(WORDS)}


def mod2pi(v: Any, ops: Ops = ScalarOps) -> Any:
    """Angle(s) in ``[0, 2*pi)``; values within ``EPS`` below ``2*pi`` snap to 0."""
    m = v - TWO_PI * ops.floor(v / TWO_PI)
    return ops.where(m > TWO_PI - EPS, 0.0, m)


def snap_turn(v: Any, tol: Any, ops: Ops = ScalarOps) -> Any:
    """A turn ``v`` in ``[0, 2*pi)`` (rad) that is within ``tol`` of 0 or of a full loop is
    no turn: 0."""
    return ops.where((v < tol) | (v > TWO_PI - tol), 0.0, v)


class Normalised(NamedTuple):
    """A query in the radius-normalised frame: ``d`` and headings ``alpha``, ``beta`` (rad)
    relative to the start→goal line, with their sines/cosines (floats or (n,) arrays)."""

    d: Any
    alpha: Any
    beta: Any
    ca: Any
    sa: Any
    cb: Any
    sb: Any
    cab: Any  # cos(alpha - beta)


def normalise(dx: Any, dy: Any, th0: Any, th1: Any, radius: float, ops: Ops) -> Normalised:
    """Normalise a query given the goal offset ``(dx, dy)`` (m) and headings (rad).

    Coincident positions (``d < EPS``) take the start heading as the reference line, so the
    problem stays well defined (and ``d(q, q) = 0``).
    """
    d = ops.hypot(dx, dy) / radius
    theta = ops.where(d < EPS, th0, ops.atan2(dy, dx))
    alpha = mod2pi(th0 - theta, ops)
    beta = mod2pi(th1 - theta, ops)
    ca, sa, cb, sb = ops.cos(alpha), ops.sin(alpha), ops.cos(beta), ops.sin(beta)
    return Normalised(d, alpha, beta, ca, sa, cb, sb, ca * cb + sa * sb)


# --------------------------------------------------------------------------- the six words
# Each returns normalised (t, p, q) — first arc (rad), middle (straight length / r, or arc
# in rad), last arc (rad) — and whether the word exists.


def dubins_lsl(n: Normalised, ops: Ops) -> tuple[Any, Any, Any, Any]:
    """L_t S_p L_q: outer tangent between the two left circles."""
    tmp = 2.0 + n.d * n.d - 2.0 * n.cab + 2.0 * n.d * (n.sa - n.sb)
    p = ops.sqrt(tmp)
    theta = ops.where(p < SAME_CIRCLE, n.alpha, ops.atan2(n.cb - n.ca, n.d + n.sa - n.sb))
    tol = EPS + ANGLE_NOISE / ops.where(p > SAME_CIRCLE, p, SAME_CIRCLE)
    t = snap_turn(mod2pi(theta - n.alpha, ops), tol, ops)
    q = snap_turn(mod2pi(n.beta - theta, ops), tol, ops)
    return t, p, q, tmp >= -EPS


def dubins_rsr(n: Normalised, ops: Ops) -> tuple[Any, Any, Any, Any]:
    """R_t S_p R_q: outer tangent between the two right circles."""
    tmp = 2.0 + n.d * n.d - 2.0 * n.cab + 2.0 * n.d * (n.sb - n.sa)
    p = ops.sqrt(tmp)
    theta = ops.where(p < SAME_CIRCLE, n.alpha, ops.atan2(n.ca - n.cb, n.d - n.sa + n.sb))
    tol = EPS + ANGLE_NOISE / ops.where(p > SAME_CIRCLE, p, SAME_CIRCLE)
    t = snap_turn(mod2pi(n.alpha - theta, ops), tol, ops)
    q = snap_turn(mod2pi(theta - n.beta, ops), tol, ops)
    return t, p, q, tmp >= -EPS


def dubins_rsl(n: Normalised, ops: Ops) -> tuple[Any, Any, Any, Any]:
    """R_t S_p L_q: inner tangent, right circle to left circle (needs centres >= 2r apart)."""
    tmp = n.d * n.d - 2.0 + 2.0 * n.cab - 2.0 * n.d * (n.sa + n.sb)
    p = ops.sqrt(tmp)
    theta = ops.atan2(n.ca + n.cb, n.d - n.sa - n.sb) - ops.atan2(2.0, p)
    t = mod2pi(n.alpha - theta, ops)
    q = mod2pi(n.beta - theta, ops)
    return t, p, q, tmp >= -EPS


def dubins_lsr(n: Normalised, ops: Ops) -> tuple[Any, Any, Any, Any]:
    """L_t S_p R_q: inner tangent, left circle to right circle (needs centres >= 2r apart)."""
    tmp = -2.0 + n.d * n.d + 2.0 * n.cab + 2.0 * n.d * (n.sa + n.sb)
    p = ops.sqrt(tmp)
    theta = ops.atan2(-n.ca - n.cb, n.d + n.sa + n.sb) - ops.atan2(-2.0, p)
    t = mod2pi(theta - n.alpha, ops)
    q = mod2pi(theta - n.beta, ops)
    return t, p, q, tmp >= -EPS


def dubins_rlr(n: Normalised, ops: Ops) -> tuple[Any, Any, Any, Any]:
    """R_t L_p R_q with p > pi: a left circle tangent to both right circles."""
    tmp = (6.0 - n.d * n.d + 2.0 * n.cab + 2.0 * n.d * (n.sa - n.sb)) / 8.0
    p = mod2pi(TWO_PI - ops.acos(tmp), ops)
    theta = ops.atan2(n.ca - n.cb, n.d - n.sa + n.sb)
    t = mod2pi(n.alpha - theta + 0.5 * p, ops)
    q = mod2pi(n.alpha - n.beta - t + p, ops)
    return t, p, q, ops.abs(tmp) <= 1.0 + EPS


def dubins_lrl(n: Normalised, ops: Ops) -> tuple[Any, Any, Any, Any]:
    """L_t R_p L_q with p > pi: a right circle tangent to both left circles."""
    tmp = (6.0 - n.d * n.d + 2.0 * n.cab - 2.0 * n.d * (n.sa - n.sb)) / 8.0
    p = mod2pi(TWO_PI - ops.acos(tmp), ops)
    theta = ops.atan2(n.cb - n.ca, n.d + n.sa - n.sb)
    t = mod2pi(theta - n.alpha + 0.5 * p, ops)
    q = mod2pi(n.beta - n.alpha - t + p, ops)
    return t, p, q, ops.abs(tmp) <= 1.0 + EPS


SOLVERS = {
    "LSL": dubins_lsl,
    "RSR": dubins_rsr,
    "RSL": dubins_rsl,
    "LSR": dubins_lsr,
    "RLR": dubins_rlr,
    "LRL": dubins_lrl,
}


# --------------------------------------------------------------------------- single queries


def _normalise_query(q0: Pose, q1: Pose, radius: float) -> Normalised:
    return normalise(q1[0] - q0[0], q1[1] - q0[1], q0[2], q1[2], radius, ScalarOps)


def word_lengths(q0: ArrayLike, q1: ArrayLike, radius: float) -> dict[str, float]:
    """Length (m) of every Dubins word that exists from ``q0`` to ``q1``, keyed by word."""
    p0, p1, r = as_pose(q0, "q0"), as_pose(q1, "q1"), check_radius(radius)
    n = _normalise_query(p0, p1, r)
    out: dict[str, float] = {}
    for word, solver in SOLVERS.items():
        t, p, q, ok = solver(n, ScalarOps)
        if ok:
            out[word] = (t + p + q) * r
    return out


def shortest_length(q0: ArrayLike, q1: ArrayLike, radius: float) -> float:
    """Length (m) of the shortest forward-only path from ``q0`` to ``q1``.

    ``q0``, ``q1`` are poses (x, y, yaw) in m and rad; ``radius`` the minimum turning radius
    (m).  ``ValueError`` for non-finite poses or ``radius <= 0``.
    """
    return min(word_lengths(q0, q1, radius).values())


def candidates(q0: ArrayLike, q1: ArrayLike, radius: float) -> list[Path]:
    """Every Dubins word that exists from ``q0`` to ``q1`` as a ``Path``, shortest first.

    Up to six paths; ties keep the order of ``WORDS``; geometrically identical paths (e.g.
    the four CSC words of a straight line) are returned once.  This is the list the
    thesis's planner walks, first collision-free path wins.
    """
    p0, p1, r = as_pose(q0, "q0"), as_pose(q1, "q1"), check_radius(radius)
    n = _normalise_query(p0, p1, r)
    paths = []
    for word, solver in SOLVERS.items():
        t, p, q, ok = solver(n, ScalarOps)
        if not ok:
            continue
        segments = tuple(zip(word, (t * r, p * r, q * r), strict=True))
        paths.append(Path(p0, p1, r, word, segments))
    return dedupe_and_sort(paths, _ORDER)


def shortest_path(q0: ArrayLike, q1: ArrayLike, radius: float) -> Path:
    """The shortest Dubins ``Path`` from ``q0`` to ``q1`` (``candidates(...)[0]``)."""
    return candidates(q0, q1, radius)[0]


# --------------------------------------------------------------------------- batches


# Queries per block in the batch: keeps the temporaries cache-resident.
BATCH_BLOCK = 8192


def _check_batch(
    q0s: ArrayLike, q1s: ArrayLike, radius: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    a = as_poses(q0s, "q0s")
    b = as_poses(q1s, "q1s")
    if a.shape[0] != b.shape[0] and a.shape[0] != 1 and b.shape[0] != 1:
        raise ValueError(f"q0s and q1s must have the same length, got {a.shape} and {b.shape}")
    a, b = np.broadcast_arrays(a, b)
    return a, b, check_radius(radius)


def _normalise_block(a: NDArray[np.float64], b: NDArray[np.float64], r: float) -> Normalised:
    return normalise(b[:, 0] - a[:, 0], b[:, 1] - a[:, 1], a[:, 2], b[:, 2], r, ArrayOps)


def batch_word_lengths(q0s: ArrayLike, q1s: ArrayLike, radius: float) -> NDArray[np.float64]:
    """Lengths (m) of the six words, shape ``(n, 6)`` in the order of ``WORDS``; ``inf``
    where a word does not exist.  ``q0s``, ``q1s``: poses ``(n, 3)`` (or one pose ``(3,)``,
    broadcast)."""
    a, b, r = _check_batch(q0s, q1s, radius)
    out = np.empty((a.shape[0], len(WORDS)))
    for lo in range(0, a.shape[0], BATCH_BLOCK):
        n = _normalise_block(a[lo : lo + BATCH_BLOCK], b[lo : lo + BATCH_BLOCK], r)
        for i, solver in enumerate(SOLVERS.values()):
            t, p, q, ok = solver(n, ArrayOps)
            out[lo : lo + BATCH_BLOCK, i] = np.where(ok, (t + p + q) * r, np.inf)
    return out


def batch_shortest_length(q0s: ArrayLike, q1s: ArrayLike, radius: float) -> NDArray[np.float64]:
    """Shortest Dubins length (m) for each query, shape ``(n,)``, vectorised with numpy.

    ``q0s``, ``q1s``: start and goal poses ``(n, 3)`` (m, m, rad); a single ``(3,)`` pose
    broadcasts against the other.  ``ValueError`` for non-finite poses or ``radius <= 0``.
    """
    a, b, r = _check_batch(q0s, q1s, radius)
    best = np.full(a.shape[0], np.inf)
    for lo in range(0, a.shape[0], BATCH_BLOCK):
        n = _normalise_block(a[lo : lo + BATCH_BLOCK], b[lo : lo + BATCH_BLOCK], r)
        block = best[lo : lo + BATCH_BLOCK]
        for solver in SOLVERS.values():
            t, p, q, ok = solver(n, ArrayOps)
            np.minimum(block, t + p + q, out=block, where=ok)
    return best * r


# --------------------------------------------------------------------------- thesis check


@dataclass(frozen=True)
class TangentConstruction:
    """One CSC word built the thesis's way (algorithm 5.1, appendix A.2–A.5).

    Angular positions on the circles are in ``[0, 2*pi)`` (eq. 5.18: ``yaw -/+ pi/2`` for
    left/right circles).  ``exit_wraps`` / ``entry_wraps`` say whether the turn passes
    angular position 0 and is built from two pieces (eqs. 5.20, 5.22, 5.24, 5.26).
    """

    word: str
    centre_out: tuple[float, float]
    centre_in: tuple[float, float]
    theta_out: float
    theta_a: float
    theta_b: float
    theta_in: float
    point_a: tuple[float, float]
    point_b: tuple[float, float]
    exit_arc_rad: float
    straight_m: float
    entry_arc_rad: float
    exit_wraps: bool
    entry_wraps: bool
    path: Path


def _circle_centre(q: Pose, turn: str, r: float) -> tuple[float, float]:
    """Eq. 5.10: centre of the left (positive) or right (negative) circle at ``q``."""
    offset = -math.pi / 2 if turn == "L" else math.pi / 2
    return (q[0] - r * math.cos(q[2] + offset), q[1] - r * math.sin(q[2] + offset))


def _angular_position(heading: float, turn: str) -> float:
    """Eq. 5.18: where on its circle a car with ``heading`` sits, in ``[0, 2*pi)``."""
    a = (heading - math.pi / 2 if turn == "L" else heading + math.pi / 2) % TWO_PI
    return 0.0 if a >= TWO_PI else a


def _turn(start: float, end: float, turn: str) -> tuple[float, bool]:
    """Turn (rad) from angular position ``start`` to ``end`` on a left (increasing) or right
    (decreasing) circle, and whether it passes 0 — the two cases of eqs. 5.19–5.26.
    Positions closer than ``EPS`` count as equal (no turn rather than a full circle)."""
    if abs(end - start) < EPS or abs(abs(end - start) - TWO_PI) < EPS:
        return 0.0, False
    if turn == "L":
        return (end - start, False) if start < end else ((TWO_PI - start) + end, True)
    return (start - end, False) if start > end else (start + (TWO_PI - end), True)


def thesis_csc_construction(
    q0: ArrayLike, q1: ArrayLike, radius: float
) -> dict[str, TangentConstruction]:
    """The four CSC words by the thesis's circle-tangent construction, keyed by word.

    Circles of radius ``r`` at both poses (eq. 5.10), the connecting tangent between the
    exit and entry circle, its tangent points A and B (eq. 5.17), the exit turn to A, the
    straight AB and the entry turn from B (eqs. 5.18–5.26).  The tangent points are exact
    (the thesis samples the circles at ``dtheta``): for the outer tangents (LSL, RSR) the
    tangent runs parallel to the centre line (eq. 5.13); for the inner tangents (LSR, RSL)
    it is turned by ``asin(2r / D)`` from it.  LSR and RSL are missing when the circles are
    closer than ``2r``.
    """
    p0, p1, r = as_pose(q0, "q0"), as_pose(q1, "q1"), check_radius(radius)
    out: dict[str, TangentConstruction] = {}
    for word in CSC_WORDS:
        t_out, t_in = word[0], word[2]
        c_out = _circle_centre(p0, t_out, r)
        c_in = _circle_centre(p1, t_in, r)
        dx, dy = c_in[0] - c_out[0], c_in[1] - c_out[1]
        dist = math.hypot(dx, dy)
        if t_out == t_in:
            # outer tangent: heading along the centre line (concentric: the goal heading)
            heading = math.atan2(dy, dx) if dist > EPS * r else p1[2]
        else:
            if dist < 2.0 * r:
                continue
            offset = math.asin(2.0 * r / dist)
            heading = math.atan2(dy, dx) + (offset if t_out == "L" else -offset)
        theta_a = _angular_position(heading, t_out)
        theta_b = _angular_position(heading, t_in)
        point_a = (c_out[0] + r * math.cos(theta_a), c_out[1] + r * math.sin(theta_a))
        point_b = (c_in[0] + r * math.cos(theta_b), c_in[1] + r * math.sin(theta_b))
        theta_out = _angular_position(p0[2], t_out)
        theta_in = _angular_position(p1[2], t_in)
        exit_arc, exit_wraps = _turn(theta_out, theta_a, t_out)
        entry_arc, entry_wraps = _turn(theta_b, theta_in, t_in)
        straight = math.hypot(point_b[0] - point_a[0], point_b[1] - point_a[1])
        segments = ((t_out, exit_arc * r), ("S", straight), (t_in, entry_arc * r))
        out[word] = TangentConstruction(
            word=word,
            centre_out=c_out,
            centre_in=c_in,
            theta_out=theta_out,
            theta_a=theta_a,
            theta_b=theta_b,
            theta_in=theta_in,
            point_a=point_a,
            point_b=point_b,
            exit_arc_rad=exit_arc,
            straight_m=straight,
            entry_arc_rad=entry_arc,
            exit_wraps=exit_wraps,
            entry_wraps=entry_wraps,
            path=Path(p0, p1, r, word, segments),
        )
    return out


def thesis_csc_candidates(q0: ArrayLike, q1: ArrayLike, radius: float) -> list[Path]:
    """The thesis's CSC paths (algorithm 5.1), sorted shortest first (line 25)."""
    built = thesis_csc_construction(q0, q1, radius)
    return sorted((c.path for c in built.values()), key=lambda p: (p.length, _ORDER[p.word]))
