"""The curve ``Path`` value object shared by Dubins and Reeds–Shepp, its sampling, and the
small numeric helpers (input checks, angle wrapping, scalar/array maths) both families use.

A path is a sequence of at most five segments of constant curvature: ``L`` (turn left on a
circle of radius ``radius_m``), ``S`` (straight) and ``R`` (turn right).  Every segment has a
signed length in metres; a negative length is driven in reverse (for the forklift, "forward"
is the direction the forks point, so ``+`` moves along the heading).  Poses are
``(x, y, yaw)`` in metres and radians, yaw counter-clockwise from +x, normalised to
``(-pi, pi]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from planners.poses import Pose, wrap_angle, wrap_angles

Segment = tuple[str, float]

PI = math.pi
TWO_PI = 2.0 * math.pi

# Largest position / heading mismatch between the end of the segments and ``q1`` that a
# ``Path`` accepts.  The closed-form solvers are accurate to ~1e-12 m; this only guards
# against inconsistent input.
ENDPOINT_TOL_M = 1e-6
ENDPOINT_TOL_RAD = 1e-6
# Segments shorter than this (m) are skipped when sampling.
ZERO_LENGTH_M = 1e-12
# ``sample(step)`` refuses to allocate more poses than this.
MAX_SAMPLES = 10_000_000

SEGMENT_TYPES = ("L", "S", "R")
_CURVATURE_SIGN = {"L": 1.0, "S": 0.0, "R": -1.0}


# --------------------------------------------------------------------------- input checks


def as_pose(q: ArrayLike, name: str) -> Pose:
    """Return ``q`` as a finite ``(x, y, yaw)`` tuple of floats, yaw unchanged.

    Raises ``ValueError`` naming the argument ``name`` if ``q`` is not three finite reals.
    """
    values: Any = q
    try:
        x, y, yaw = (float(v) for v in values)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a pose (x, y, yaw) of three reals, got {q!r}") from exc
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(yaw)):
        raise ValueError(f"{name} must be finite, got {(x, y, yaw)!r}")
    return (x, y, yaw)


def as_poses(q: ArrayLike, name: str) -> NDArray[np.float64]:
    """Return ``q`` as a finite float array of shape ``(n, 3)`` (a single pose gives n = 1)."""
    try:
        arr = np.asarray(q, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be an array of poses (n, 3) of reals") from exc
    if arr.ndim == 1:
        arr = arr[np.newaxis, :]
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (n, 3), got {np.shape(q)}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite")
    return arr


def positive_metres(value: float, name: str) -> float:
    """Return ``value`` (m) as a float; ``ValueError`` naming ``name`` unless finite and > 0."""
    if isinstance(value, bool):
        raise ValueError(f"{name} must be a positive number of metres, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a positive number of metres, got {value!r}") from exc
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")
    return v


#: Smallest turning radius accepted (m): below it lengths normalised by the radius overflow.
MIN_RADIUS_M = 1e-6


def check_radius(radius: float) -> float:
    """Return the turning radius (m) as a float; ``ValueError`` unless finite and
    >= ``MIN_RADIUS_M``."""
    r = positive_metres(radius, "radius")
    if r < MIN_RADIUS_M:
        raise ValueError(f"radius must be at least {MIN_RADIUS_M:g} m, got {radius!r}")
    return r


def check_step(step: float) -> float:
    """Return the sampling step (m) as a float; ``ValueError`` unless finite and > 0."""
    return positive_metres(step, "step")


# --------------------------------------------------------------------------- angles


# --------------------------------------------------------------------------- maths back-ends


class ScalarOps:
    """Python-float maths for the per-word solvers (one query at a time, no numpy overhead).

    The solvers in ``dubins`` and ``reeds_shepp`` are written once against this interface
    and run unchanged on numpy arrays with ``ArrayOps``.  ``sqrt``/``acos``/``asin`` clamp
    their argument into the domain; callers mask infeasible words themselves.
    """

    sin = staticmethod(math.sin)
    cos = staticmethod(math.cos)
    atan2 = staticmethod(math.atan2)
    hypot = staticmethod(math.hypot)
    floor = staticmethod(math.floor)

    @staticmethod
    def sqrt(v: Any) -> Any:
        return math.sqrt(v) if v > 0.0 else 0.0

    @staticmethod
    def acos(v: Any) -> Any:
        return math.acos(min(1.0, max(-1.0, v)))

    @staticmethod
    def asin(v: Any) -> Any:
        return math.asin(min(1.0, max(-1.0, v)))

    @staticmethod
    def where(cond: Any, a: Any, b: Any) -> Any:
        return a if cond else b

    @staticmethod
    def abs(v: Any) -> Any:
        return abs(v)


class ArrayOps:
    """numpy maths with the same interface as ``ScalarOps`` (vectorised over a batch)."""

    @staticmethod
    def sin(v: Any) -> Any:
        return np.sin(v)

    @staticmethod
    def cos(v: Any) -> Any:
        return np.cos(v)

    @staticmethod
    def atan2(y: Any, x: Any) -> Any:
        return np.arctan2(y, x)

    @staticmethod
    def hypot(x: Any, y: Any) -> Any:
        # several times faster than np.hypot; no overflow risk at planning scales
        return np.sqrt(x * x + y * y)

    @staticmethod
    def floor(v: Any) -> Any:
        return np.floor(v)

    @staticmethod
    def where(cond: Any, a: Any, b: Any) -> Any:
        return np.where(cond, a, b)

    @staticmethod
    def abs(v: Any) -> Any:
        return np.abs(v)

    @staticmethod
    def sqrt(v: Any) -> Any:
        return np.sqrt(np.maximum(v, 0.0))

    @staticmethod
    def acos(v: Any) -> Any:
        return np.arccos(np.minimum(np.maximum(v, -1.0), 1.0))

    @staticmethod
    def asin(v: Any) -> Any:
        return np.arcsin(np.minimum(np.maximum(v, -1.0), 1.0))


Ops = type[ScalarOps] | type[ArrayOps]


# --------------------------------------------------------------------------- kinematics


def advance(pose: Pose, seg_type: str, signed_length: float, radius: float) -> Pose:
    """Pose after driving one segment from ``pose`` (closed form, yaw not wrapped).

    ``seg_type`` is ``'L'``, ``'S'`` or ``'R'``; ``signed_length`` (m) is negative in reverse.
    """
    x, y, th = pose
    if seg_type == "S":
        return (x + signed_length * math.cos(th), y + signed_length * math.sin(th), th)
    k = _CURVATURE_SIGN[seg_type]
    th1 = th + k * signed_length / radius
    return (
        x + k * radius * (math.sin(th1) - math.sin(th)),
        y + k * radius * (math.cos(th) - math.cos(th1)),
        th1,
    )


def _poses_on_segments(
    starts: NDArray[np.float64], curvature: NDArray[np.float64], signed_arc: NDArray[Any]
) -> NDArray[np.float64]:
    """Poses at signed arc lengths ``signed_arc`` (m, (k,)) from segment start poses.

    ``starts`` (k, 3) is the start pose of the segment each sample lies on, ``curvature``
    (k,) its signed curvature (1/m; 0 for straight).  Yaw is not wrapped.
    """
    x0, y0, th0 = starts[:, 0], starts[:, 1], starts[:, 2]
    th = th0 + curvature * signed_arc
    straight = curvature == 0.0
    safe_k = np.where(straight, 1.0, curvature)
    out = np.empty((signed_arc.shape[0], 3))
    out[:, 0] = np.where(
        straight, x0 + signed_arc * np.cos(th0), x0 + (np.sin(th) - np.sin(th0)) / safe_k
    )
    out[:, 1] = np.where(
        straight, y0 + signed_arc * np.sin(th0), y0 + (np.cos(th0) - np.cos(th)) / safe_k
    )
    out[:, 2] = th
    return out


# --------------------------------------------------------------------------- the value object


@dataclass(frozen=True)
class Path:
    """One curve from ``q0`` to ``q1``: a word of L/S/R segments on a turning radius.

    Attributes
    ----------
    q0, q1 : (x, y, yaw) tuples, m and rad, yaw normalised to (-pi, pi].
    radius_m : minimum turning radius (m) of the arcs.
    word : ``"LSR"`` for Dubins; Reeds–Shepp marks each segment's direction,
        ``"L+S-R+"``.
    segments : tuple of ``(type, signed length in m)``; type is ``'L'``, ``'S'`` or ``'R'``,
        a negative length is driven in reverse.
    length : total absolute length (m) — the cost the planners minimise.

    Construction checks that the segments, driven from ``q0``, end at ``q1`` (within
    ``ENDPOINT_TOL_M`` / ``ENDPOINT_TOL_RAD``) and raises ``ValueError`` otherwise.
    """

    q0: Pose
    q1: Pose
    radius_m: float
    word: str
    segments: tuple[Segment, ...]
    length: float = field(init=False)

    def __post_init__(self) -> None:
        q0 = as_pose(self.q0, "q0")
        q1 = as_pose(self.q1, "q1")
        radius = check_radius(self.radius_m)
        segments = tuple((str(t), float(s)) for t, s in self.segments)
        for seg_type, seg_len in segments:
            if seg_type not in SEGMENT_TYPES or not math.isfinite(seg_len):
                raise ValueError(f"segments must be (L|S|R, finite length), got {segments!r}")
        end = q0
        for seg_type, seg_len in segments:
            end = advance(end, seg_type, seg_len, radius)
        err_pos = math.hypot(end[0] - q1[0], end[1] - q1[1])
        err_yaw = abs(wrap_angle(end[2] - q1[2]))
        if err_pos > ENDPOINT_TOL_M or err_yaw > ENDPOINT_TOL_RAD:
            raise ValueError(
                f"segments {segments!r} from q0 {q0!r} end at {end!r}, not at q1 {q1!r}"
            )
        object.__setattr__(self, "q0", (q0[0], q0[1], wrap_angle(q0[2])))
        object.__setattr__(self, "q1", (q1[0], q1[1], wrap_angle(q1[2])))
        object.__setattr__(self, "radius_m", radius)
        object.__setattr__(self, "segments", segments)
        object.__setattr__(self, "length", float(sum(abs(s) for _, s in segments)))

    # ------------------------------------------------------------------ views

    @property
    def segment_types(self) -> tuple[str, ...]:
        """Segment letters, e.g. ``('L', 'S', 'R')``."""
        return tuple(t for t, _ in self.segments)

    @property
    def segment_lengths(self) -> tuple[float, ...]:
        """Signed segment lengths (m); negative = reverse."""
        return tuple(s for _, s in self.segments)

    @property
    def directions(self) -> tuple[int, ...]:
        """Motion direction per segment: +1 forward (along the heading), -1 reverse.

        Read from the word (``"L+S-R+"``), so a zero-length segment keeps its nominal
        direction; a word without signs (Dubins) is all forward.
        """
        signs = [c for c in self.word if c in "+-"]
        if len(signs) == len(self.segments):
            return tuple(1 if c == "+" else -1 for c in signs)
        return tuple(-1 if s < 0.0 else 1 for _, s in self.segments)

    @property
    def n_cusps(self) -> int:
        """Number of direction reversals along the path (0 for Dubins)."""
        moving = [
            d for d, (_, s) in zip(self.directions, self.segments, strict=True) if abs(s) > 0.0
        ]
        return sum(1 for a, b in zip(moving, moving[1:], strict=False) if a != b)

    @cached_property
    def _segment_table(
        self,
    ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.int_]]:
        """(start poses (m, 3), |length| (m,), signed curvature (m,), direction (m,))."""
        starts = np.empty((len(self.segments), 3))
        pose = self.q0
        for i, (seg_type, seg_len) in enumerate(self.segments):
            starts[i] = pose
            pose = advance(pose, seg_type, seg_len, self.radius_m)
        lengths = np.array([abs(s) for _, s in self.segments], dtype=np.float64)
        curvature = np.array(
            [_CURVATURE_SIGN[t] / self.radius_m for t, _ in self.segments], dtype=np.float64
        )
        direction = np.array(self.directions, dtype=np.int_)
        return starts, lengths, curvature, direction

    # ------------------------------------------------------------------ sampling

    def sample(self, step: float) -> NDArray[np.float64]:
        """Poses ``(k, 3)`` from ``q0`` to ``q1`` inclusive, at most ``step`` m of arc apart.

        Every segment is split evenly (segment ends are samples, so cusps are hit exactly);
        the first sample is ``q0`` and the last is ``q1``, exactly.  Yaw is wrapped to
        ``(-pi, pi]``.  A zero-length path gives the single pose ``q0``.
        """
        return self.sample_with_direction(step)[0]

    def sample_with_direction(self, step: float) -> tuple[NDArray[np.float64], NDArray[np.int_]]:
        """``(poses (k, 3), direction (k,))``: ``sample(step)`` and the motion sign per pose.

        ``direction[i]`` is +1 (forward) or -1 (reverse) for the motion leaving pose ``i``;
        at a cusp it is the direction of the next segment; the last pose repeats the
        direction of the last segment.
        """
        step = check_step(step)
        starts, lengths, curvature, direction = self._segment_table
        moving = lengths > ZERO_LENGTH_M
        if not moving.any():
            pose0 = np.array([self.q0], dtype=np.float64)
            dir0 = direction[:1] if direction.size else np.ones(1, dtype=np.int_)
            return pose0, dir0.copy()
        counts = np.where(moving, np.ceil(lengths / step), 0.0)
        total = float(counts.sum()) + 1.0
        if total > MAX_SAMPLES:
            raise ValueError(f"step {step!r} m gives {total:.0f} samples (max {MAX_SAMPLES})")
        counts_i = counts.astype(np.int_)
        n = int(counts_i.sum())
        seg = np.repeat(np.arange(lengths.size), counts_i)
        first = np.cumsum(counts_i) - counts_i
        k_in_seg = np.arange(n) - first[seg]
        spacing = np.divide(lengths, counts, out=np.zeros_like(lengths), where=moving)
        signed_arc = k_in_seg * spacing[seg] * direction[seg]
        poses = np.empty((n + 1, 3))
        poses[:n] = _poses_on_segments(starts[seg], curvature[seg], signed_arc)
        poses[:n, 2] = wrap_angles(poses[:n, 2])
        poses[0] = self.q0
        poses[n] = self.q1
        dirs = np.empty(n + 1, dtype=np.int_)
        dirs[:n] = direction[seg]
        dirs[n] = direction[moving][-1]
        return poses, dirs

    def pose_at(self, s: ArrayLike) -> NDArray[np.float64]:
        """Poses ``(..., 3)`` at arc lengths ``s`` (m, any shape) from ``q0``, clipped to
        ``[0, length]``; ``s = length`` gives ``q1`` exactly."""
        s_arr = np.clip(np.asarray(s, dtype=np.float64), 0.0, self.length)
        flat = s_arr.reshape(-1)
        starts, lengths, curvature, direction = self._segment_table
        if lengths.size == 0:
            out = np.tile(np.asarray(self.q0, dtype=np.float64), (flat.size, 1))
            return out.reshape(s_arr.shape + (3,))
        bounds = np.cumsum(lengths) - lengths
        seg = np.clip(np.searchsorted(bounds, flat, side="right") - 1, 0, lengths.size - 1)
        signed_arc = np.minimum(flat - bounds[seg], lengths[seg]) * direction[seg]
        out = _poses_on_segments(starts[seg], curvature[seg], signed_arc)
        out[:, 2] = wrap_angles(out[:, 2])
        out[flat >= self.length] = self.q1
        return out.reshape(s_arr.shape + (3,))

    def end_pose(self) -> Pose:
        """Pose reached by driving the segments from ``q0`` (≈ ``q1``; yaw wrapped)."""
        pose = self.q0
        for seg_type, seg_len in self.segments:
            pose = advance(pose, seg_type, seg_len, self.radius_m)
        return (pose[0], pose[1], wrap_angle(pose[2]))


def dedupe_and_sort(paths: list[Path], order: dict[str, int]) -> list[Path]:
    """Sort paths shortest first (ties by ``order`` of their word) and drop geometric
    duplicates (same non-zero segments within 1e-9 m), keeping the first."""
    ranked = sorted(paths, key=lambda p: (p.length, order.get(p.word, len(order))))
    kept: list[Path] = []
    seen: list[tuple[tuple[str, float], ...]] = []
    for p in ranked:
        key = tuple((t, s) for t, s in p.segments if abs(s) > 1e-9)
        if any(
            len(k) == len(key)
            and all(a[0] == b[0] and abs(a[1] - b[1]) <= 1e-9 for a, b in zip(k, key, strict=True))
            for k in seen
        ):
            continue
        seen.append(key)
        kept.append(p)
    return kept
