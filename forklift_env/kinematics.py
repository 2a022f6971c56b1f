"""Kinematic model of the forklift: rear-wheel steering, exact arcs, bounded joint rates.

The reference point is the centre of the front (drive) axle, the thesis's frame: x along
the forks, y to the left, yaw counter-clockwise from the world x axis. The front wheels
are not steered, so the reference point always moves along the truck's heading; the rear
wheels turn by the steering angle ``steer_rad`` about the vertical axis (positive =
counter-clockwise, the sign of the URDF's steering joints). With wheelbase ``L`` the path
curvature of the reference point is

    kappa = -tan(steer_rad) / L        [1/m, positive = turning left]

(rear wheels turned left swing the tail left, so the forks turn right when driving
forwards). The minimum turning radius of the reference point is ``L / tan(max_steer_rad)``,
the planner's radius.

One step of ``dt_s`` seconds holds the commands constant (zero-order hold): the steering
first moves towards its target by at most ``steer_rate_radps * dt_s``, then the truck
drives ``speed * dt_s`` metres along the exact circular arc (or straight line) of that
steering, so a step is exact however long it is; the lift and the fork spread move at
their commanded rates and stop at their joint limits. Speed is set directly (a kinematic
truck has no inertia) within ``[-max_reverse_speed_mps, max_speed_mps]``.

Everything here is plain Python floats and ``math``: no numpy, no simulator, so the model
is fast, exact and testable alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from forklift_env.models import ForkliftSpec
from planners.poses import wrap_angle

#: Below this |curvature * distance| (rad) an arc is integrated with a series expansion.
SMALL_TURN_RAD = 1e-6


def curvature_from_steer(steer_rad: float, wheelbase_m: float) -> float:
    """Path curvature (1/m, positive = left) of the front-axle centre for a rear steering angle."""
    return -math.tan(steer_rad) / wheelbase_m


def steer_from_curvature(curvature_per_m: float, wheelbase_m: float) -> float:
    """Rear steering angle (rad) giving the front-axle centre the curvature ``curvature_per_m``."""
    return -math.atan(curvature_per_m * wheelbase_m)


def arc_end(
    x_m: float, y_m: float, yaw_rad: float, distance_m: float, curvature_per_m: float
) -> tuple[float, float, float]:
    """The pose reached after driving ``distance_m`` (negative = reversing) along an arc.

    Exact for any length: the chord of the arc, ``2 sin(k s / 2) / k``, is taken along the
    mean heading ``yaw + k s / 2``; for ``|k s|`` below ``SMALL_TURN_RAD`` the chord
    factor ``sin(h) / h`` uses its series, so a straight line is the limit ``k -> 0``.
    Returns ``(x_m, y_m, yaw_rad)`` with the yaw wrapped to (-pi, pi].
    """
    turn = curvature_per_m * distance_m
    half = 0.5 * turn
    if abs(half) < SMALL_TURN_RAD:
        chord = distance_m * (1.0 - half * half / 6.0)
    else:
        chord = distance_m * math.sin(half) / half
    heading = yaw_rad + half
    return (
        x_m + chord * math.cos(heading),
        y_m + chord * math.sin(heading),
        wrap_angle(yaw_rad + turn),
    )


@dataclass(frozen=True)
class TruckLimits:
    """Limits of the kinematic truck (SI units), taken from a ``ForkliftSpec``.

    ``max_steer_rad`` follows from the minimum turning radius of the front-axle centre,
    ``atan(wheelbase_m / min_turn_radius_m)``; a scene may set its own radius.
    """

    wheelbase_m: float
    max_steer_rad: float
    steer_rate_radps: float
    max_speed_mps: float
    max_reverse_speed_mps: float
    lift_min_m: float
    lift_max_m: float
    lift_rate_mps: float
    spread_min_m: float
    spread_max_m: float
    spread_rate_mps: float
    front_wheel_radius_m: float

    @classmethod
    def from_spec(cls, spec: ForkliftSpec, min_turn_radius_m: float | None = None) -> TruckLimits:
        """Limits of ``spec``; ``min_turn_radius_m`` (m, > 0) overrides the spec's radius."""
        radius = spec.min_turn_radius_m if min_turn_radius_m is None else float(min_turn_radius_m)
        if not (math.isfinite(radius) and radius > 0.0):
            raise ValueError(f"min_turn_radius_m must be a finite number > 0, got {radius!r}")
        return cls(
            wheelbase_m=spec.wheelbase_m,
            max_steer_rad=math.atan(spec.wheelbase_m / radius),
            steer_rate_radps=spec.steer_rate_radps,
            max_speed_mps=spec.max_speed_mps,
            max_reverse_speed_mps=spec.max_reverse_speed_mps,
            lift_min_m=spec.lift_min_m,
            lift_max_m=spec.lift_max_m,
            lift_rate_mps=spec.lift_rate_mps,
            spread_min_m=spec.spread_min_m,
            spread_max_m=spec.spread_max_m,
            spread_rate_mps=spec.spread_rate_mps,
            front_wheel_radius_m=spec.front_wheel_radius_m,
        )

    @property
    def min_turn_radius_m(self) -> float:
        """Minimum turning radius (m) of the front-axle centre."""
        return self.wheelbase_m / math.tan(self.max_steer_rad)

    @property
    def max_curvature_per_m(self) -> float:
        """Largest path curvature (1/m) of the front-axle centre."""
        return math.tan(self.max_steer_rad) / self.wheelbase_m


def _clip(value: float, low: float, high: float) -> float:
    return low if value < low else high if value > high else value


#: The truck's state attributes (see ``Truck``), in this order wherever they travel together.
TRUCK_STATE = (
    "x_m",
    "y_m",
    "yaw_rad",
    "speed_mps",
    "steer_rad",
    "lift_m",
    "spread_m",
    "wheel_angle_rad",
    "odometer_m",
)


class Truck:
    """The kinematic forklift: its state and ``step(...)``, nothing else.

    State (public attributes, SI units): ``x_m``, ``y_m``, ``yaw_rad`` (front-axle centre),
    ``speed_mps`` (signed, along the heading), ``steer_rad`` (rear wheels), ``lift_m``
    (blade underside above the floor), ``spread_m`` (fork centre to fork centre),
    ``wheel_angle_rad`` (rolling angle of the front wheels, for drawing) and ``odometer_m``
    (distance driven, always increasing).
    """

    __slots__ = ("limits", *TRUCK_STATE)

    def __init__(
        self,
        limits: TruckLimits,
        pose: tuple[float, float, float] = (0.0, 0.0, 0.0),
        lift_m: float | None = None,
        spread_m: float | None = None,
        steer_rad: float = 0.0,
        speed_mps: float = 0.0,
    ) -> None:
        self.limits = limits
        self.reset(pose, lift_m, spread_m, steer_rad, speed_mps)

    def reset(
        self,
        pose: tuple[float, float, float],
        lift_m: float | None = None,
        spread_m: float | None = None,
        steer_rad: float = 0.0,
        speed_mps: float = 0.0,
    ) -> None:
        """Put the truck at ``pose`` = (x_m, y_m, yaw_rad); joints are clipped to their limits."""
        lim = self.limits
        self.x_m, self.y_m = float(pose[0]), float(pose[1])
        self.yaw_rad = wrap_angle(float(pose[2]))
        self.speed_mps = _clip(float(speed_mps), -lim.max_reverse_speed_mps, lim.max_speed_mps)
        self.steer_rad = _clip(float(steer_rad), -lim.max_steer_rad, lim.max_steer_rad)
        lift = lim.lift_min_m if lift_m is None else float(lift_m)
        spread = lim.spread_min_m if spread_m is None else float(spread_m)
        self.lift_m = _clip(lift, lim.lift_min_m, lim.lift_max_m)
        self.spread_m = _clip(spread, lim.spread_min_m, lim.spread_max_m)
        self.wheel_angle_rad = 0.0
        self.odometer_m = 0.0

    @property
    def pose(self) -> tuple[float, float, float]:
        """(x_m, y_m, yaw_rad) of the front-axle centre."""
        return (self.x_m, self.y_m, self.yaw_rad)

    @property
    def curvature_per_m(self) -> float:
        """Current path curvature (1/m, positive = left) of the front-axle centre."""
        return curvature_from_steer(self.steer_rad, self.limits.wheelbase_m)

    def step(
        self,
        speed_mps: float,
        steer_target_rad: float,
        lift_rate_mps: float,
        spread_rate_mps: float,
        dt_s: float,
    ) -> None:
        """Advance ``dt_s`` seconds under the commands (each clipped to its limit).

        ``speed_mps`` in [-max_reverse, max] (m/s), ``steer_target_rad`` in
        [-max_steer, max_steer] (rad, reached at ``steer_rate_radps``), ``lift_rate_mps`` in
        [-lift_rate, lift_rate] (m/s), ``spread_rate_mps`` in [-spread_rate, spread_rate]
        (m/s). The lift and spread stop at their joint limits.
        """
        lim = self.limits
        speed = _clip(speed_mps, -lim.max_reverse_speed_mps, lim.max_speed_mps)
        target = _clip(steer_target_rad, -lim.max_steer_rad, lim.max_steer_rad)
        max_turn = lim.steer_rate_radps * dt_s
        self.steer_rad += _clip(target - self.steer_rad, -max_turn, max_turn)
        distance = speed * dt_s
        if distance != 0.0:
            curvature = -math.tan(self.steer_rad) / lim.wheelbase_m
            self.x_m, self.y_m, self.yaw_rad = arc_end(
                self.x_m, self.y_m, self.yaw_rad, distance, curvature
            )
            self.wheel_angle_rad = wrap_angle(
                self.wheel_angle_rad + distance / lim.front_wheel_radius_m
            )
            self.odometer_m += abs(distance)
        self.speed_mps = speed
        lift_rate = _clip(lift_rate_mps, -lim.lift_rate_mps, lim.lift_rate_mps)
        self.lift_m = _clip(self.lift_m + lift_rate * dt_s, lim.lift_min_m, lim.lift_max_m)
        spread_rate = _clip(spread_rate_mps, -lim.spread_rate_mps, lim.spread_rate_mps)
        self.spread_m = _clip(
            self.spread_m + spread_rate * dt_s, lim.spread_min_m, lim.spread_max_m
        )
