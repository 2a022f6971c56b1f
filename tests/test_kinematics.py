"""The kinematic truck alone: exact arcs, turning radius, limits and rates."""

from __future__ import annotations

import math

import pytest

from forklift_env.kinematics import (
    Truck,
    TruckLimits,
    arc_end,
    curvature_from_steer,
    steer_from_curvature,
    wrap_angle,
)
from forklift_env.models import FORKLIFT

LIMITS = TruckLimits.from_spec(FORKLIFT)


def test_straight_line_like_a_bicycle_model() -> None:
    truck = Truck(LIMITS, pose=(0.0, 0.0, 0.0))
    for _ in range(40):
        truck.step(2.0, 0.0, 0.0, 0.0, 0.05)
    assert truck.x_m == pytest.approx(4.0, abs=1e-12)
    assert truck.y_m == pytest.approx(0.0, abs=1e-12)
    assert truck.speed_mps == 2.0
    assert truck.odometer_m == pytest.approx(4.0)


def test_minimum_turning_radius_is_the_planners() -> None:
    assert LIMITS.min_turn_radius_m == pytest.approx(FORKLIFT.min_turn_radius_m)
    assert LIMITS.max_steer_rad == pytest.approx(FORKLIFT.max_steer_rad)
    custom = TruckLimits.from_spec(FORKLIFT, min_turn_radius_m=3.0)
    assert custom.min_turn_radius_m == pytest.approx(3.0)
    with pytest.raises(ValueError, match="min_turn_radius_m"):
        TruckLimits.from_spec(FORKLIFT, min_turn_radius_m=-1.0)


def test_rear_steering_sign_and_full_circle() -> None:
    # rear wheels turned clockwise (negative) turn the truck left when driving forwards
    truck = Truck(LIMITS, pose=(0.0, 0.0, 0.0), steer_rad=-LIMITS.max_steer_rad)
    radius = LIMITS.min_turn_radius_m
    quarter = 0.5 * math.pi * radius
    truck.step(1.0, -LIMITS.max_steer_rad, 0.0, 0.0, quarter)
    assert truck.x_m == pytest.approx(radius, abs=1e-12)
    assert truck.y_m == pytest.approx(radius, abs=1e-12)
    assert truck.yaw_rad == pytest.approx(0.5 * math.pi, abs=1e-12)
    for _ in range(3):
        truck.step(1.0, -LIMITS.max_steer_rad, 0.0, 0.0, quarter)
    assert truck.pose == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)


def test_one_long_step_equals_many_short_steps() -> None:
    steer = 0.4
    a = Truck(LIMITS, pose=(1.0, -2.0, 0.7), steer_rad=steer)
    b = Truck(LIMITS, pose=(1.0, -2.0, 0.7), steer_rad=steer)
    a.step(-1.5, steer, 0.0, 0.0, 2.0)
    for _ in range(2000):
        b.step(-1.5, steer, 0.0, 0.0, 0.001)
    assert a.pose == pytest.approx(b.pose, abs=1e-9)


def test_reverse_retraces_the_arc() -> None:
    truck = Truck(LIMITS, pose=(3.0, 4.0, -2.0), steer_rad=0.3)
    truck.step(1.2, 0.3, 0.0, 0.0, 1.7)
    truck.step(-1.2, 0.3, 0.0, 0.0, 1.7)
    assert truck.pose == pytest.approx((3.0, 4.0, -2.0), abs=1e-12)


def test_arc_end_straight_limit_is_continuous() -> None:
    straight = arc_end(0.0, 0.0, 0.3, 5.0, 0.0)
    tiny = arc_end(0.0, 0.0, 0.3, 5.0, 1e-9)
    assert straight == pytest.approx(tiny, abs=1e-7)
    assert straight[0] == pytest.approx(5.0 * math.cos(0.3))


def test_commands_are_clipped_to_limits() -> None:
    truck = Truck(LIMITS, pose=(0.0, 0.0, 0.0))
    truck.step(100.0, 10.0, 100.0, 100.0, 0.05)
    assert truck.speed_mps == LIMITS.max_speed_mps
    assert truck.steer_rad == pytest.approx(LIMITS.steer_rate_radps * 0.05)
    assert truck.lift_m == pytest.approx(LIMITS.lift_min_m + LIMITS.lift_rate_mps * 0.05)
    assert truck.spread_m == pytest.approx(LIMITS.spread_min_m + LIMITS.spread_rate_mps * 0.05)
    truck.step(-100.0, 10.0, 0.0, 0.0, 0.05)
    assert truck.speed_mps == -LIMITS.max_reverse_speed_mps
    for _ in range(200):
        truck.step(0.0, 10.0, 1.0, 1.0, 0.05)
    assert truck.steer_rad == LIMITS.max_steer_rad
    assert truck.lift_m == LIMITS.lift_max_m
    assert truck.spread_m == LIMITS.spread_max_m
    for _ in range(200):
        truck.step(0.0, -10.0, -1.0, -1.0, 0.05)
    assert truck.steer_rad == -LIMITS.max_steer_rad
    assert truck.lift_m == LIMITS.lift_min_m
    assert truck.spread_m == LIMITS.spread_min_m


def test_steering_moves_at_its_rate() -> None:
    truck = Truck(LIMITS, pose=(0.0, 0.0, 0.0))
    steps = 0
    while truck.steer_rad < LIMITS.max_steer_rad:
        truck.step(0.0, LIMITS.max_steer_rad, 0.0, 0.0, 0.05)
        steps += 1
    assert steps == math.ceil(LIMITS.max_steer_rad / (LIMITS.steer_rate_radps * 0.05))
    assert truck.pose == (0.0, 0.0, 0.0)  # steering while standing does not move the truck


def test_wheels_roll_with_the_distance() -> None:
    truck = Truck(LIMITS, pose=(0.0, 0.0, 0.0))
    truck.step(0.5, 0.0, 0.0, 0.0, 0.1)
    assert truck.wheel_angle_rad == pytest.approx(0.05 / LIMITS.front_wheel_radius_m)


def test_reset_clips_joints() -> None:
    truck = Truck(LIMITS, pose=(0.0, 0.0, 7.0), lift_m=9.0, spread_m=0.0, steer_rad=3.0)
    assert truck.lift_m == LIMITS.lift_max_m
    assert truck.spread_m == LIMITS.spread_min_m
    assert truck.steer_rad == LIMITS.max_steer_rad
    assert truck.yaw_rad == pytest.approx(wrap_angle(7.0))


def test_angle_helpers() -> None:
    assert wrap_angle(math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    for k in (-0.5, -0.1, 0.0, 0.2, 0.58):
        steer = steer_from_curvature(k, LIMITS.wheelbase_m)
        assert curvature_from_steer(steer, LIMITS.wheelbase_m) == pytest.approx(k)


def test_one_step_steers_first_then_drives_the_arc_of_the_new_steering() -> None:
    rate_step = LIMITS.steer_rate_radps * 0.05
    truck = Truck(LIMITS, pose=(1.0, 2.0, 0.3), steer_rad=0.1)
    truck.step(1.6, 0.1 + 0.5 * rate_step, 0.0, 0.0, 0.05)
    steer = 0.1 + 0.5 * rate_step
    expected = arc_end(1.0, 2.0, 0.3, 1.6 * 0.05, curvature_from_steer(steer, LIMITS.wheelbase_m))
    assert truck.steer_rad == steer
    assert truck.pose == expected  # exactly: the new steering, one arc
    # the old steering's arc lands elsewhere: the order is observable
    old = arc_end(1.0, 2.0, 0.3, 1.6 * 0.05, curvature_from_steer(0.1, LIMITS.wheelbase_m))
    assert math.hypot(old[0] - expected[0], old[1] - expected[1]) > 1e-5
    # a target beyond one step's rate: the steering moves by the rate, then the arc
    truck = Truck(LIMITS, pose=(0.0, 0.0, 0.0))
    truck.step(-2.0, LIMITS.max_steer_rad, 0.0, 0.0, 0.05)
    assert truck.steer_rad == rate_step
    assert truck.pose == arc_end(
        0.0, 0.0, 0.0, -0.1, curvature_from_steer(rate_step, LIMITS.wheelbase_m)
    )
