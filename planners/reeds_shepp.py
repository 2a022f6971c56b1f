"""Reeds–Shepp paths: shortest paths of bounded curvature that may reverse.

Reeds & Shepp (1990) showed that the shortest path is one of 48 words in nine families
(``|`` marks a cusp, ``u`` equal arcs, ``90`` a quarter turn)::

    C|C|C   C|CC   CC|C   CSC   CCu|CuC   C|CuCu|C   C|C90SC   CSC90|C   C|C90SC90|C

Twelve base words are solved in closed form below (the formulas of section 8 of the
paper, with the corrections OMPL's ``ReedsSheppStateSpace`` carries) on the problem
normalised by the turning radius: the goal ``(x, y, phi)`` seen from the start, in units of
the radius.  The other 36 words follow from two symmetries:

* **time-flip** — drive the word backwards: ``(x, y, phi) -> (-x, y, -phi)``, every segment
  length negated;
* **reflect** — mirror in the start's x axis: ``(x, y, phi) -> (x, -y, -phi)``, L and R
  swapped.

Signed lengths are in radius units (arcs in radians); negative = reverse.  Words are
spelled with a direction per segment, e.g. ``"L+S-R+"``.  The solvers are written once
against ``paths.ScalarOps`` / ``paths.ArrayOps`` and serve both single queries and the
vectorised batch.

References
----------
J. A. Reeds, L. A. Shepp, "Optimal paths for a car that goes both forwards and backwards",
Pacific J. Math. 145(2), 1990.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planners.paths import (
    PI,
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
    wrap_angle,
)

# Tolerance (radius units / rad) on the sign conditions that decide whether a word exists.
EPS = 1e-10
HALF_PI = 0.5 * PI
#: Rounding noise (radius units) of the offsets whose direction is a word's first turn.
ANGLE_NOISE = 1e-14
#: Centre distance (radius units) below which two circles are one (a word's straight
#: vanishes and its first turn is none; the end moves by less than ``pi * SAME_CIRCLE * r``).
SAME_CIRCLE = 1e-7


class Query(NamedTuple):
    """Goal pose in the start frame, radius units: ``x``, ``y``, ``phi`` (rad) and the
    sine/cosine of ``phi`` (floats, or (n,) arrays for a batch)."""

    x: Any
    y: Any
    phi: Any
    sphi: Any
    cphi: Any


def wrap_pi(v: Any, ops: Ops = ScalarOps) -> Any:
    """Angle(s) wrapped to ``(-pi, pi]``, with either maths back-end (scalar or batch);
    ``planners.poses.wrap_angle`` for one float. (``planners.dubins.mod2pi`` is the other
    reduction: to ``[0, 2*pi)``.)"""
    return v + TWO_PI * ops.floor((PI - v) / TWO_PI)


def polar(x: Any, y: Any, ops: Ops) -> tuple[Any, Any]:
    """``(rho, theta)`` of the vector ``(x, y)``."""
    return ops.hypot(x, y), ops.atan2(y, x)


def tau_omega(
    u: Any, v: Any, su: Any, cu: Any, sv: Any, cv: Any, xi: Any, eta: Any, phi: Any, ops: Ops
) -> tuple[Any, Any]:
    """The outer arcs ``(tau, omega)`` of the CCCC words given the inner arcs ``u``, ``v``
    and their sines/cosines ``su, cu, sv, cv`` (Reeds & Shepp 1990, eq. 8.7/8.8)."""
    sd = su * cv - cu * sv  # sin(u - v)
    cd = cu * cv + su * sv  # cos(u - v)
    a = su - sd
    b = cu - cd - 1.0
    t1 = ops.atan2(eta * a - xi * b, xi * a + eta * b)
    t2 = 2.0 * (cd - cv - cu) + 3.0
    tau = wrap_pi(ops.where(t2 < 0.0, t1 + PI, t1), ops)
    omega = wrap_pi(tau - u + v - phi, ops)
    return tau, omega


# --------------------------------------------------------------------------- symmetries


def timeflip(q: Query) -> Query:
    """The goal seen when the path is driven backwards."""
    return Query(-q.x, q.y, -q.phi, -q.sphi, q.cphi)


def reflect(q: Query) -> Query:
    """The goal mirrored in the start's x axis (L and R swap)."""
    return Query(q.x, -q.y, -q.phi, -q.sphi, q.cphi)


def backwards(q: Query) -> Query:
    """The start seen from the goal, for solving a word in reverse segment order."""
    xb = q.x * q.cphi + q.y * q.sphi
    yb = q.x * q.sphi - q.y * q.cphi
    return Query(xb, yb, q.phi, q.sphi, q.cphi)


# --------------------------------------------------------------------------- shared solutions


def _lrl(q: Query, ops: Ops) -> tuple[Any, Any, Any, Any]:
    """L_t R_u L_v with t >= 0, u <= 0 (eq. 8.3/8.4): three mutually tangent circles."""
    xi = q.x - q.sphi
    eta = q.y - 1.0 + q.cphi
    rho, theta = polar(xi, eta, ops)
    u = -2.0 * ops.asin(0.25 * rho)
    t = wrap_pi(theta + 0.5 * u + PI, ops)
    v = wrap_pi(q.phi - t + u, ops)
    return t, u, v, (rho <= 4.0 + EPS) & (t >= -EPS) & (u <= EPS)


def _lrsl(q: Query, ops: Ops) -> tuple[Any, Any, Any, Any]:
    """L_t R_{-pi/2} S_u L_v with t >= 0, u <= 0, v <= 0 (eq. 8.9)."""
    xi = q.x - q.sphi
    eta = q.y - 1.0 + q.cphi
    rho, theta = polar(xi, eta, ops)
    r = ops.sqrt(rho * rho - 4.0)
    u = 2.0 - r
    t = wrap_pi(theta + ops.atan2(r, -2.0), ops)
    v = wrap_pi(q.phi - HALF_PI - t, ops)
    return t, u, v, (rho >= 2.0 - EPS) & (t >= -EPS) & (u <= EPS) & (v <= EPS)


def _lrsr(q: Query, ops: Ops) -> tuple[Any, Any, Any, Any]:
    """L_t R_{-pi/2} S_u R_v with t >= 0, u <= 0, v <= 0 (eq. 8.10)."""
    xi = q.x + q.sphi
    eta = q.y - 1.0 - q.cphi
    rho, theta = polar(-eta, xi, ops)
    t = theta
    u = 2.0 - rho
    v = wrap_pi(t + HALF_PI - q.phi, ops)
    return t, u, v, (rho >= 2.0 - EPS) & (t >= -EPS) & (u <= EPS) & (v <= EPS)


# --------------------------------------------------------------------------- the 12 base words
# Each takes the normalised query and returns the signed segment lengths (radius units) of
# one word, and whether that word exists.

Lengths = tuple[Any, ...]


def left_straight_left(q: Query, ops: Ops) -> tuple[Lengths, Any]:
    """L+ S+ L+ (CSC, eq. 8.1)."""
    u, t = polar(q.x - q.sphi, q.y - 1.0 + q.cphi, ops)
    # the direction of a short straight is rounding noise / u: a turn within that of 0 is
    # none (else a pure straight or a pure arc may fail the sign test and be missed)
    tol = EPS + ANGLE_NOISE / ops.where(u > SAME_CIRCLE, u, SAME_CIRCLE)
    t = ops.where((ops.abs(t) < tol) | (u < SAME_CIRCLE), 0.0, t)
    v = wrap_pi(q.phi - t, ops)
    v = ops.where(ops.abs(v) < tol, 0.0, v)
    return (t, u, v), (t >= -EPS) & (v >= -EPS)


def left_straight_right(q: Query, ops: Ops) -> tuple[Lengths, Any]:
    """L+ S+ R+ (CSC, eq. 8.2)."""
    rho, theta = polar(q.x + q.sphi, q.y - 1.0 - q.cphi, ops)
    u = ops.sqrt(rho * rho - 4.0)
    t = wrap_pi(theta + ops.atan2(2.0, u), ops)
    v = wrap_pi(t - q.phi, ops)
    return (t, u, v), (rho >= 2.0 - EPS) & (t >= -EPS) & (v >= -EPS)


def left_x_right_x_left(q: Query, ops: Ops) -> tuple[Lengths, Any]:
    """L+ R- L+ (C|C|C, eq. 8.3)."""
    t, u, v, ok = _lrl(q, ops)
    return (t, u, v), ok & (v >= -EPS)


def left_x_right_left(q: Query, ops: Ops) -> tuple[Lengths, Any]:
    """L+ R- L- (C|CC, eq. 8.4)."""
    t, u, v, ok = _lrl(q, ops)
    return (t, u, v), ok & (v <= EPS)


def left_right_x_left(q: Query, ops: Ops) -> tuple[Lengths, Any]:
    """L+ R+ L- (CC|C): C|CC solved backwards and time-flipped."""
    t, u, v, ok = _lrl(timeflip(backwards(q)), ops)
    return (-v, -u, -t), ok & (v <= EPS)


def left_right_x_left_right(q: Query, ops: Ops) -> tuple[Lengths, Any]:
    """L+ R+u L-u R- (CCu|CuC, eq. 8.7)."""
    xi = q.x + q.sphi
    eta = q.y - 1.0 - q.cphi
    rho = 0.25 * (2.0 + ops.hypot(xi, eta))
    u = ops.acos(rho)
    su = ops.sqrt(1.0 - rho * rho)  # sin(u), u in [0, pi]
    t, v = tau_omega(u, -u, su, rho, -su, rho, xi, eta, q.phi, ops)
    return (t, u, -u, v), (rho <= 1.0 + EPS) & (t >= -EPS) & (v <= EPS)


def left_x_right_left_x_right(q: Query, ops: Ops) -> tuple[Lengths, Any]:
    """L+ R-u L-u R+ (C|CuCu|C, eq. 8.8)."""
    xi = q.x + q.sphi
    eta = q.y - 1.0 - q.cphi
    rho = (20.0 - xi * xi - eta * eta) / 16.0
    u = -ops.acos(rho)
    su = -ops.sqrt(1.0 - rho * rho)  # sin(u), u in [-pi, 0]
    t, v = tau_omega(u, u, su, rho, su, rho, xi, eta, q.phi, ops)
    exists = (rho >= -EPS) & (rho <= 1.0 + EPS) & (u >= -HALF_PI - EPS)
    return (t, u, u, v), exists & (t >= -EPS) & (v >= -EPS)


def left_x_right90_straight_left(q: Query, ops: Ops) -> tuple[Lengths, Any]:
    """L+ R-90 S- L- (C|C90SC, eq. 8.9)."""
    t, u, v, ok = _lrsl(q, ops)
    return (t, -HALF_PI, u, v), ok


def left_x_right90_straight_right(q: Query, ops: Ops) -> tuple[Lengths, Any]:
    """L+ R-90 S- R- (C|C90SC, eq. 8.10)."""
    t, u, v, ok = _lrsr(q, ops)
    return (t, -HALF_PI, u, v), ok


def left_straight_right90_x_left(q: Query, ops: Ops) -> tuple[Lengths, Any]:
    """L+ S+ R+90 L- (CSC90|C): eq. 8.9 solved backwards and time-flipped."""
    t, u, v, ok = _lrsl(timeflip(backwards(q)), ops)
    return (-v, -u, HALF_PI, -t), ok


def left_straight_left90_x_right(q: Query, ops: Ops) -> tuple[Lengths, Any]:
    """L+ S+ L+90 R- (CSC90|C): eq. 8.10 solved backwards, time-flipped and reflected."""
    t, u, v, ok = _lrsr(reflect(timeflip(backwards(q))), ops)
    return (-v, -u, HALF_PI, -t), ok


def left_x_right90_straight_left90_x_right(q: Query, ops: Ops) -> tuple[Lengths, Any]:
    """L+ R-90 S- L-90 R+ (C|C90SC90|C, eq. 8.11)."""
    xi = q.x + q.sphi
    eta = q.y - 1.0 - q.cphi
    rho, theta = polar(xi, eta, ops)
    u = 4.0 - ops.sqrt(rho * rho - 4.0)
    t = wrap_pi(ops.atan2((4.0 - u) * xi - 2.0 * eta, -2.0 * xi + (u - 4.0) * eta), ops)
    v = wrap_pi(t - q.phi, ops)
    exists = (rho >= 2.0 - EPS) & (u <= EPS)
    return (t, -HALF_PI, u, -HALF_PI, v), exists & (t >= -EPS) & (v >= -EPS)


Solver = Callable[[Query, Ops], tuple[Lengths, Any]]

# (solver, segment types, nominal directions) of the twelve base words.
BASE_WORDS: tuple[tuple[Solver, str, str], ...] = (
    (left_straight_left, "LSL", "+++"),
    (left_straight_right, "LSR", "+++"),
    (left_x_right_x_left, "LRL", "+-+"),
    (left_x_right_left, "LRL", "+--"),
    (left_right_x_left, "LRL", "++-"),
    (left_right_x_left_right, "LRLR", "++--"),
    (left_x_right_left_x_right, "LRLR", "+--+"),
    (left_x_right90_straight_left, "LRSL", "+---"),
    (left_x_right90_straight_right, "LRSR", "+---"),
    (left_straight_right90_x_left, "LSRL", "+++-"),
    (left_straight_left90_x_right, "LSLR", "+++-"),
    (left_x_right90_straight_left90_x_right, "LRSLR", "+---+"),
)

# (time-flip, reflect) applied to each base word: 12 x 4 = 48 words.
SYMMETRIES = ((False, False), (True, False), (False, True), (True, True))

_SWAP = str.maketrans("LR", "RL")
_FLIP = str.maketrans("+-", "-+")


def _spell(types: str, signs: str) -> str:
    return "".join(t + s for t, s in zip(types, signs, strict=True))


def _word_table() -> tuple[tuple[Solver, bool, bool, str, str, str], ...]:
    rows = []
    for solver, types, signs in BASE_WORDS:
        for flip, refl in SYMMETRIES:
            t = types.translate(_SWAP) if refl else types
            s = signs.translate(_FLIP) if flip else signs
            rows.append((solver, flip, refl, t, s, _spell(t, s)))
    return tuple(rows)


# (solver, time-flip, reflect, segment types, directions, word) for all 48 words.
WORD_TABLE = _word_table()
WORDS = tuple(row[5] for row in WORD_TABLE)
_ORDER = {w: i for i, w in enumerate(WORDS)}


def _transform(q: Query, flip: bool, refl: bool) -> Query:
    if flip:
        q = timeflip(q)
    if refl:
        q = reflect(q)
    return q


# --------------------------------------------------------------------------- single queries


def _query(q0: Pose, q1: Pose, radius: float) -> Query:
    dx, dy = q1[0] - q0[0], q1[1] - q0[1]
    c, s = math.cos(q0[2]), math.sin(q0[2])
    phi = wrap_angle(q1[2] - q0[2])
    return Query(
        (c * dx + s * dy) / radius, (-s * dx + c * dy) / radius, phi, math.sin(phi), math.cos(phi)
    )


def word_lengths(q0: ArrayLike, q1: ArrayLike, radius: float) -> dict[str, float]:
    """Length (m) of every Reeds–Shepp word that exists from ``q0`` to ``q1``."""
    p0, p1, r = as_pose(q0, "q0"), as_pose(q1, "q1"), check_radius(radius)
    base = _query(p0, p1, r)
    out: dict[str, float] = {}
    for solver, flip, refl, _, _, word in WORD_TABLE:
        lengths, ok = solver(_transform(base, flip, refl), ScalarOps)
        if ok:
            out[word] = sum(abs(v) for v in lengths) * r
    return out


def shortest_length(q0: ArrayLike, q1: ArrayLike, radius: float) -> float:
    """Length (m) of the shortest path from ``q0`` to ``q1`` that may reverse.

    ``q0``, ``q1`` are poses (x, y, yaw) in m and rad; ``radius`` the minimum turning radius
    (m).  ``ValueError`` for non-finite poses or ``radius <= 0``.
    """
    p0, p1, r = as_pose(q0, "q0"), as_pose(q1, "q1"), check_radius(radius)
    base = _query(p0, p1, r)
    best = math.inf
    for solver, flip, refl, _, _, _ in WORD_TABLE:
        lengths, ok = solver(_transform(base, flip, refl), ScalarOps)
        if ok:
            best = min(best, sum(abs(v) for v in lengths))
    return best * r


def candidates(q0: ArrayLike, q1: ArrayLike, radius: float) -> list[Path]:
    """Every Reeds–Shepp word that exists from ``q0`` to ``q1`` as a ``Path``, shortest first.

    Words are spelled with their directions (``"L+S-R+"``); ``Path.directions`` gives the
    sign of motion per segment.  Ties keep the order of ``WORDS``; geometrically identical
    paths are returned once.
    """
    p0, p1, r = as_pose(q0, "q0"), as_pose(q1, "q1"), check_radius(radius)
    base = _query(p0, p1, r)
    paths = []
    for solver, flip, refl, types, signs, word in WORD_TABLE:
        lengths, ok = solver(_transform(base, flip, refl), ScalarOps)
        if not ok:
            continue
        segments = []
        for seg_type, sign, value in zip(types, signs, lengths, strict=True):
            nominal = 1.0 if sign == "+" else -1.0
            value = -value if flip else value
            # clip the EPS-sized wrong-sign slack so each segment keeps its word's direction
            segments.append((seg_type, math.copysign(max(nominal * value, 0.0) * r, nominal)))
        paths.append(Path(p0, p1, r, word, tuple(segments)))
    return dedupe_and_sort(paths, _ORDER)


def shortest_path(q0: ArrayLike, q1: ArrayLike, radius: float) -> Path:
    """The shortest Reeds–Shepp ``Path`` from ``q0`` to ``q1`` (``candidates(...)[0]``)."""
    return candidates(q0, q1, radius)[0]


# --------------------------------------------------------------------------- batches


# Queries per block in the batch: keeps the temporaries cache-resident (about twice as
# fast as one pass over 100,000 queries).
BATCH_BLOCK = 4096


def batch_shortest_length(q0s: ArrayLike, q1s: ArrayLike, radius: float) -> NDArray[np.float64]:
    """Shortest Reeds–Shepp length (m) for each query, shape ``(n,)``, vectorised.

    ``q0s``, ``q1s``: start and goal poses ``(n, 3)`` (m, m, rad); a single ``(3,)`` pose
    broadcasts against the other.  The four symmetric variants of every base word are
    evaluated at once on stacked arrays, in blocks of ``BATCH_BLOCK`` queries.
    """
    a = as_poses(q0s, "q0s")
    b = as_poses(q1s, "q1s")
    if a.shape[0] != b.shape[0] and a.shape[0] != 1 and b.shape[0] != 1:
        raise ValueError(f"q0s and q1s must have the same length, got {a.shape} and {b.shape}")
    r = check_radius(radius)
    a, b = np.broadcast_arrays(a, b)
    out = np.empty(a.shape[0])
    with np.errstate(invalid="ignore", divide="ignore"):
        for i in range(0, a.shape[0], BATCH_BLOCK):
            out[i : i + BATCH_BLOCK] = _block_shortest(
                a[i : i + BATCH_BLOCK], b[i : i + BATCH_BLOCK], r
            )
    return out * r


def _block_shortest(
    a: NDArray[np.float64], b: NDArray[np.float64], r: float
) -> NDArray[np.float64]:
    """Normalised shortest lengths for one block of start/goal poses ``(m, 3)``."""
    n = a.shape[0]
    dx, dy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    x = (c * dx + s * dy) / r
    y = (-s * dx + c * dy) / r
    phi = wrap_pi(b[:, 2] - a[:, 2], ArrayOps)
    sphi, cphi = np.sin(phi), np.cos(phi)
    # identity, time-flip, reflect, both — stacked so each base word runs once
    stacked = Query(
        np.concatenate([x, -x, x, -x]),
        np.concatenate([y, y, -y, -y]),
        np.concatenate([phi, -phi, -phi, phi]),
        np.concatenate([sphi, -sphi, -sphi, sphi]),
        np.concatenate([cphi, cphi, cphi, cphi]),
    )
    best = np.full(4 * n, np.inf)
    for solver, _, _ in BASE_WORDS:
        lengths, ok = solver(stacked, ArrayOps)
        total = np.abs(lengths[0])
        for value in lengths[1:]:
            total = total + np.abs(value)
        np.minimum(best, total, out=best, where=ok)
    result: NDArray[np.float64] = best.reshape(4, n).min(axis=0)
    return result
