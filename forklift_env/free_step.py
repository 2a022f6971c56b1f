"""The env's step in free space, compiled (numba): one call per step.

A step of ``ForkliftPalletEnv`` whose truck moves in free space, far from the task pallet
and not carrying it, is pure arithmetic: the action's commands, the truck's kinematics
(``forklift_env.kinematics``), the far-blades test of ``forklift_env.pockets``, the swept
box inside the contact monitor's free box (``forklift_env.contacts``: nothing within its
margin, no pybullet query), the floor's bounds, the observation values and the terms of the
stage distance. ``free_step`` does all of it in one compiled call, with the same float64
operations in the same order as the Python code, and answers ``FALLBACK`` (having changed
nothing) wherever the step is not such a step; the env then takes its Python path.

Bit for bit: the functions called here (``sin``, ``cos``, ``tan``, ``atan``, C's ``hypot``,
``fmod``) are the C library's, as those of Python's ``math`` module (``math.hypot`` is
CPython's own: where it is used, a bound two units in the last place wide decides, and a
step inside the bound falls back; ``math.remainder`` is CPython's algorithm, written out
here). numpy's ``arctan2`` may round differently from the C library's: the one term that
needs it is returned for the caller to finish with numpy.

The parameters live in one float64 vector (``P_*`` indices; ``parameters`` builds it);
the truck's state comes in and goes out as floats.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numba
import numpy as np
from numpy.typing import NDArray

#: ``free_step`` answers: the step is not a free step (nothing computed, nothing changed).
FALLBACK = -1
#: A free step with no stage distance (0 m).
NO_STAGE = 0
#: A free step whose stage distance is ``r + w |arctan2(s, c)| + pickup`` (numpy's arctan2).
STAGE_TERM = 1

# indices into the parameter vector
P_WHEELBASE = 0  # m
P_MAX_STEER = 1  # rad
P_MAX_TURN = 2  # rad per step: steer_rate_radps * dt_s
P_MAX_SPEED = 3  # m/s
P_MAX_REVERSE = 4  # m/s
P_LIFT_MIN = 5  # m
P_LIFT_MAX = 6  # m
P_LIFT_RATE = 7  # m/s
P_SPREAD_MIN = 8  # m
P_SPREAD_MAX = 9  # m
P_SPREAD_RATE = 10  # m/s
P_WHEEL_RADIUS = 11  # m
P_DT = 12  # s
P_CMD_MAX_SPEED = 13  # m/s, the action's scale (the env's limits)
P_CMD_MAX_REVERSE = 14  # m/s
P_CMD_MAX_STEER = 15  # rad
P_CMD_LIFT_RATE = 16  # m/s
P_CMD_SPREAD_RATE = 17  # m/s
P_RECT = 18  # truck-frame rectangle's centre x, y and half sizes x, y (m), 4 values
P_FREE_BOX = 22  # xmin, ymin, xmax, ymax (m): nothing within the monitor's margin
P_BOUNDS = 26  # the floor's xmin, ymin, xmax, ymax (m)
P_PALLET = 30  # the task pallet's x, y (m), yaw (rad), underside height (m)
P_BLADE_CENTRE_X = 34  # m, truck frame
P_BLADE_HALF_LENGTH = 35  # m
P_BLADE_HALF_WIDTH = 36  # m
P_PALLET_RADIUS = 37  # m
P_FAR_SLACK = 38  # m
P_STAGE = 39  # 1.0: the stage distance's terms are computed, 0.0: it is 0
P_YAW_WEIGHT = 40  # m/rad
P_ROUNDING_SLACK = 41  # m
P_GRASPS = 42  # then x, y (m), yaw (rad) of each grasp in the world
#: Length of the parameter vector without its grasps.
P_SIZE = P_GRASPS

_PI = math.pi
_TAU = 2.0 * math.pi


@numba.njit(cache=True, nogil=True)
def wrap_angle(a: float) -> float:
    """``planners.poses.wrap_angle``: ``a`` (rad) wrapped to (-pi, pi]."""
    if -_PI < a <= _PI:
        return a
    w = _PI - np.fmod(_PI - a, _TAU)
    if w > _PI:
        w -= _TAU
    elif w <= -_PI:
        w += _TAU
    return w


@numba.njit(cache=True, nogil=True)
def remainder(x: float, y: float) -> float:
    """``math.remainder(x, y)`` for finite ``x`` and ``y != 0`` (CPython's algorithm)."""
    absx = abs(x)
    absy = abs(y)
    m = np.fmod(absx, absy)
    c = absy - m
    if m < c:
        r = m
    elif m > c:
        r = -c
    else:
        r = m - 2.0 * np.fmod(0.5 * (absx - m), absy)
    return math.copysign(1.0, x) * r


@numba.njit(cache=True, nogil=True)
def _clip(value: float, low: float, high: float) -> float:
    return low if value < low else high if value > high else value


@numba.njit(cache=True, nogil=True)
def _unit(value: float) -> float:
    """``min(1.0, max(-1.0, value))`` as Python's builtins give it."""
    v = value if value > -1.0 else -1.0
    return v if v < 1.0 else 1.0


@numba.njit(cache=True, nogil=True)
def free_step(
    p: NDArray[np.float64],
    out: NDArray[np.float32],
    a0: float,
    a1: float,
    a2: float,
    a3: float,
    x: float,
    y: float,
    yaw: float,
    steer: float,
    lift: float,
    spread: float,
    wheel: float,
    odometer: float,
) -> tuple[int, float, float, float, float, float, float, float, float, float, float, float, float]:
    """One env step of the truck at (``x``, ``y``, ``yaw``; m, rad) with ``steer`` (rad),
    ``lift``, ``spread`` (m), ``wheel`` (rad) and ``odometer`` (m) under the action
    ``a0..a3`` (unclipped), with the parameters ``p``.

    Returns (code, x, y, yaw, speed, steer, lift, spread, wheel, odometer, r, s, c): the
    truck's state after the step and, for ``STAGE_TERM``, the nearest grasp's position
    term ``r`` (m) and the sine and cosine of its yaw difference; ``out`` (14,) holds the
    observation. ``FALLBACK`` (the rest unspecified, ``out`` untouched) when an action
    value is not finite, the blades may come near the pallet, the swept box leaves the
    free box, the truck leaves the floor, or two grasps are (nearly) as near.
    """
    nan = math.nan
    fallback = (FALLBACK, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan)
    if not (math.isfinite(a0) and math.isfinite(a1) and math.isfinite(a2) and math.isfinite(a3)):
        return fallback
    # commands_from_action
    u0, u1, u2, u3 = _unit(a0), _unit(a1), _unit(a2), _unit(a3)
    speed_cmd = u0 * (p[P_CMD_MAX_SPEED] if u0 >= 0.0 else p[P_CMD_MAX_REVERSE])
    steer_cmd = -u1 * p[P_CMD_MAX_STEER]
    lift_cmd = u2 * p[P_CMD_LIFT_RATE]
    spread_cmd = u3 * p[P_CMD_SPREAD_RATE]
    # Truck.step
    dt = p[P_DT]
    speed = _clip(speed_cmd, -p[P_MAX_REVERSE], p[P_MAX_SPEED])
    target = _clip(steer_cmd, -p[P_MAX_STEER], p[P_MAX_STEER])
    max_turn = p[P_MAX_TURN]
    steer2 = steer + _clip(target - steer, -max_turn, max_turn)
    distance = speed * dt
    x2, y2, yaw2, wheel2, odometer2 = x, y, yaw, wheel, odometer
    if distance != 0.0:
        curvature = -math.tan(steer2) / p[P_WHEELBASE]
        turn = curvature * distance  # arc_end
        half = 0.5 * turn
        if abs(half) < 1e-6:
            chord = distance * (1.0 - half * half / 6.0)
        else:
            chord = distance * math.sin(half) / half
        heading = yaw + half
        x2 = x + chord * math.cos(heading)
        y2 = y + chord * math.sin(heading)
        yaw2 = wrap_angle(yaw + turn)
        wheel2 = wrap_angle(wheel + distance / p[P_WHEEL_RADIUS])
        odometer2 = odometer + abs(distance)
    lift_rate = _clip(lift_cmd, -p[P_LIFT_RATE], p[P_LIFT_RATE])
    lift2 = _clip(lift + lift_rate * dt, p[P_LIFT_MIN], p[P_LIFT_MAX])
    spread_rate = _clip(spread_cmd, -p[P_SPREAD_RATE], p[P_SPREAD_RATE])
    spread2 = _clip(spread + spread_rate * dt, p[P_SPREAD_MIN], p[P_SPREAD_MAX])
    # PocketGeometry.blades_far, with C's hypot two units in the last place above
    c2, s2 = math.cos(yaw2), math.sin(yaw2)
    px, py, pyaw = p[P_PALLET], p[P_PALLET + 1], p[P_PALLET + 2]
    bx = p[P_BLADE_CENTRE_X]
    dx = x2 + c2 * bx - px
    dy = y2 + s2 * bx - py
    h = math.hypot(p[P_BLADE_HALF_LENGTH], 0.5 * spread2 + p[P_BLADE_HALF_WIDTH])
    h = np.nextafter(np.nextafter(h, math.inf), math.inf)
    reach = h + p[P_PALLET_RADIUS] + p[P_FAR_SLACK]
    if not dx * dx + dy * dy > reach * reach:
        return fallback
    # ContactMonitor.check_step's broad phase: the swept box inside the free box
    cx, cy, hx, hy = p[P_RECT], p[P_RECT + 1], p[P_RECT + 2], p[P_RECT + 3]
    c1, s1 = math.cos(yaw), math.sin(yaw)
    wx, wy = x + c1 * cx - s1 * cy, y + s1 * cx + c1 * cy
    ex, ey = abs(c1) * hx + abs(s1) * hy, abs(s1) * hx + abs(c1) * hy
    wx2, wy2 = x2 + c2 * cx - s2 * cy, y2 + s2 * cx + c2 * cy
    ex2, ey2 = abs(c2) * hx + abs(s2) * hy, abs(s2) * hx + abs(c2) * hy
    lo_x, lo_y, hi_x, hi_y = wx2 - ex2, wy2 - ey2, wx2 + ex2, wy2 + ey2
    if not (
        p[P_FREE_BOX] <= min(lo_x, wx - ex)
        and p[P_FREE_BOX + 1] <= min(lo_y, wy - ey)
        and max(hi_x, wx + ex) <= p[P_FREE_BOX + 2]
        and max(hi_y, wy + ey) <= p[P_FREE_BOX + 3]
    ):
        return fallback
    # the floor's bounds (a collision with them is the Python path's)
    if (
        lo_x < p[P_BOUNDS]
        or lo_y < p[P_BOUNDS + 1]
        or hi_x > p[P_BOUNDS + 2]
        or hi_y > p[P_BOUNDS + 3]
    ):
        return fallback
    # the stage distance's terms (ForkliftPalletEnv._stage_distance)
    code = NO_STAGE
    r_best, s_best, c_best = nan, nan, nan
    if p[P_STAGE] != 0.0:
        w = p[P_YAW_WEIGHT]
        n = (p.size - P_GRASPS) // 3
        bound = math.inf
        for i in range(n):
            k = P_GRASPS + 3 * i
            r = math.hypot(p[k] - x2, p[k + 1] - y2)
            q = r + w * abs(remainder(yaw2 - p[k + 2], _TAU))
            if q < bound:
                bound = q
        bound = bound + p[P_ROUNDING_SLACK]
        found = 0
        for i in range(n):
            k = P_GRASPS + 3 * i
            r = math.hypot(p[k] - x2, p[k + 1] - y2)
            q = r + w * abs(remainder(yaw2 - p[k + 2], _TAU))
            if q <= bound:
                found += 1
                v = yaw2 - p[k + 2]
                r_best, s_best, c_best = r, math.sin(v), math.cos(v)
        if found != 1:
            return fallback
        code = STAGE_TERM
    # the observation (ForkliftPalletEnv._observation_values)
    pdx, pdy = px - x2, py - y2
    rel_yaw = 2.0 * wrap_angle(pyaw - yaw2)
    out[0] = x2
    out[1] = y2
    out[2] = c2
    out[3] = s2
    out[4] = speed
    out[5] = steer2
    out[6] = lift2
    out[7] = spread2
    out[8] = 0.0
    out[9] = c2 * pdx + s2 * pdy
    out[10] = -s2 * pdx + c2 * pdy
    out[11] = math.cos(rel_yaw)
    out[12] = math.sin(rel_yaw)
    out[13] = p[P_PALLET + 3]
    return (
        code,
        x2,
        y2,
        yaw2,
        speed,
        steer2,
        lift2,
        spread2,
        wheel2,
        odometer2,
        r_best,
        s_best,
        c_best,
    )


@numba.njit(cache=True, nogil=True)
def free_steps(
    params: NDArray[np.float64],
    sizes: NDArray[np.int64],
    rows: NDArray[np.int64],
    actions: NDArray[np.float64],
    state: NDArray[np.float64],
    obs: NDArray[np.float32],
    out: NDArray[np.float64],
) -> None:
    """``free_step`` of several trucks, each state updated in place where its step is free.

    For each j, truck ``i = rows[j]`` with the parameters ``params[i, :sizes[i]]`` and the
    state ``state[i]`` (x, y, yaw, speed, steer, lift, spread, wheel, odometer; m, rad,
    m/s) under the action ``actions[j]`` (4,): ``obs[j]`` (14,) its observation, ``out[j]``
    (code, r, s, c) as ``free_step`` answers them; ``state[i]`` is the state after the
    step unless the code is ``FALLBACK`` (then nothing of row i changed)."""
    for j in range(rows.shape[0]):
        i = rows[j]
        a = actions[j]
        st = state[i]
        res = free_step(
            params[i, : sizes[i]],
            obs[j],
            a[0],
            a[1],
            a[2],
            a[3],
            st[0],
            st[1],
            st[2],
            st[4],
            st[5],
            st[6],
            st[7],
            st[8],
        )
        o = out[j]
        o[0] = res[0]
        if res[0] == FALLBACK:
            continue
        st[0] = res[1]
        st[1] = res[2]
        st[2] = res[3]
        st[3] = res[4]
        st[4] = res[5]
        st[5] = res[6]
        st[6] = res[7]
        st[7] = res[8]
        st[8] = res[9]
        o[1] = res[10]
        o[2] = res[11]
        o[3] = res[12]


def parameters(
    values: Sequence[float], grasps: Sequence[tuple[float, float, float]]
) -> NDArray[np.float64]:
    """The parameter vector: ``values`` (``P_SIZE`` of them, in ``P_*`` order) and the
    grasps' world poses (x, y in m, yaw in rad)."""
    if len(values) != P_SIZE:
        raise ValueError(f"{P_SIZE} parameters expected, got {len(values)}")
    flat = [v for g in grasps for v in g]
    return np.array([*values, *flat], dtype=np.float64)


@numba.njit(cache=True, nogil=True)
def run_results(
    rows: NDArray[np.int64],
    places: NDArray[np.int64],
    out: NDArray[np.float64],
    angles: NDArray[np.float64],
    weights: NDArray[np.float64],
    runs: tuple[NDArray[Any], ...],
    results: tuple[NDArray[Any], ...],
) -> int:
    """The stage distance, reward and episode end of the free steps ``free_steps`` made,
    as ``ForkliftPalletEnv._free_step`` and ``_step_reward`` compute them (the same
    float64 operations in the same order), the runs' arrays updated and the results
    written; the number of envs whose episode ended.

    For each j, env ``i = rows[j]`` with ``out[j]`` (code, r, s, c) its free step's
    answer and ``angles[j]`` numpy's ``arctan2(s, c)`` (rad: numpy's rounding, as the
    env's step takes it), answering at ``places[j]`` of the results. ``weights``: (the truck's yaw
    weight in the stage distance (m/rad), the pickup stage's offset (m)). ``runs``: the
    arrays of ``FreeRuns`` by env: stage, previous stage, distance (m; float64 (n,)),
    bound (float64 (n,)), sparse, goal success (bool (n,)), collision value (float64
    (n,)), steps, max steps (int64 (n,); -1: no limit), success, moved (bool (n,)),
    achieved, desired (float32 (n, g)). ``results``: achieved, desired (float32 (m, g)),
    rewards (float64 (m,)), terminated, truncated, ended (bool (m,))."""
    (
        stage,
        previous_stage,
        distance,
        bound,
        sparse,
        goal_success,
        collision_value,
        steps,
        max_steps,
        success,
        moved,
        achieved,
        desired,
    ) = runs
    achieved_out, desired_out, rewards, terminated, truncated, ended = results
    yaw_weight, pickup = weights[0], weights[1]
    count = 0
    for j in range(rows.shape[0]):
        i = rows[j]
        p = places[j]
        o = out[j]
        if o[0] == 0.0:
            now = 0.0
        else:
            now = o[1] + yaw_weight * abs(angles[j]) + pickup
        before = stage[i]
        previous_stage[i] = before
        stage[i] = now
        d_now = distance[i] + now
        d_before = distance[i] + before
        shaped = -0.5 - 0.5 * (d_now - d_before) / bound[i]
        if -1.0 > shaped:  # max(shaped, -1.0)
            shaped = -1.0
        if 0.0 < shaped:  # min(..., 0.0)
            shaped = 0.0
        if goal_success[i]:
            reward = 0.0
        elif sparse[i]:
            reward = -1.0
        else:
            reward = shaped
        rewards[p] = reward + collision_value[i] * 0.0
        count_i = steps[i] + 1
        steps[i] = count_i
        limit = max_steps[i]
        limited = not success[i] and limit >= 0 and count_i >= limit
        moved[i] = True
        achieved_out[p] = achieved[i]
        desired_out[p] = desired[i]
        terminated[p] = success[i]
        truncated[p] = limited
        ended[j] = success[i] or limited
        count += ended[j]
    return count
