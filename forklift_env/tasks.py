"""The task family: goals, success tests and rewards of Approach, Pick, Deliver and Pallet.

Pure numpy on goal vectors, no simulator: the env (``forklift_env.env``) builds the goal
vectors and the ``info`` of each step, and ``compute_reward`` here turns them into rewards,
vectorised over any leading shape so hindsight relabelling works.

Goal vectors (float32; m, rad):

| task | achieved / desired goal |
|---|---|
| ``approach`` | x, y, cos yaw, sin yaw of the truck (front-axle centre), fork spread |
| ``pick`` | the same, then the height of the task pallet's underside |
| ``deliver``, ``pallet`` | x, y, cos 2 yaw, sin 2 yaw of the task pallet, ``placed`` (0/1) |

Dense reward (both reward types add ``collision_penalty`` on the step of a collision):

    r = clip(-1/2 - (D(s', g) - D(s, g)) / (2 B), -1, 0),   0 on success,

with the distance-to-go ``D`` (m) of the state to the goal ``g`` and ``B`` the largest
change of ``D`` one step can make (``step_bound_m``). ``-D / (2 B)`` is a potential in the
sense of Ng, Harada and Russell (1999), so the shaping leaves the optimal policy of the
constant step cost unchanged, moving towards the goal pays from the first step (towards 0),
standing still costs -1/2 and moving away -1. ``D`` is a goal term plus a goal-independent
*stage* term: ``D(s, g) = goal_distance(a(s), g) + stage_distance(s)``; the env reports the
previous achieved goal and both stage distances in ``info``, so relabelled goals get the
exact shaped reward. Sparse: 0 on success, else -1.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

TASKS = ("approach", "pick", "deliver", "pallet")
REWARD_TYPES = ("dense", "sparse")

#: Goal-distance weight of the yaw error (m per rad): the truck's full yaw (approach, pick).
TRUCK_YAW_WEIGHT_M_PER_RAD = 1.0
#: Goal-distance weight of the pallet's yaw error modulo pi (m per rad): half its length.
PALLET_YAW_WEIGHT_M_PER_RAD = 0.6
#: Goal-distance weight of the spread error (m per m).
SPREAD_WEIGHT = 1.0
#: Goal-distance weight of the missing lift of the pallet (pick; m per m).
LIFT_WEIGHT = 2.0
#: Goal-distance of a pallet that is not ``placed`` while the goal wants it placed (m).
PLACED_WEIGHT_M = 1.0
#: Stage distance (m) still to go at the pick-up itself (pallet task): fork insertion and
#: lift, counted until the pallet rides on the forks.
PICKUP_STAGE_M = 1.0
#: Lift (m) of the pallet's underside above the floor that makes a pick a success.
PICK_LIFT_M = 0.10
#: Slack on the yaw tolerance (rad) for float32 goals.
_YAW_SLACK_RAD = 1e-6

#: Keys of ``info`` that the dense reward reads.
PREVIOUS_GOAL_KEY = "previous_achieved_goal"
STAGE_KEY = "stage_distance_m"
PREVIOUS_STAGE_KEY = "previous_stage_distance_m"


@dataclass(frozen=True)
class TaskSpec:
    """What a task is: its id, goal fields, horizon, success tolerances and starts.

    ``max_episode_steps``: the registered time limit (a few times the expert's steps).
    ``tolerance_position_m`` / ``tolerance_yaw_rad``: success tolerances (None: the
    scene's task tolerances); ``tolerance_spread_m``: approach only. ``start_radius_m``:
    (min, max) distance of a drawn start from the task's reference pose, None for the
    scene's start; ``start_yaw_spread_rad``: drawn starts face the reference yaw within
    this (pi: any yaw); ``start_bearing_spread_rad``: drawn starts lie within this of the
    bearing straight behind the reference pose (opposite its heading; pi: any bearing).
    """

    name: str
    env_id: str
    goal_fields: tuple[str, ...]
    max_episode_steps: int
    tolerance_position_m: float | None
    tolerance_yaw_rad: float | None
    tolerance_spread_m: float | None
    start_radius_m: tuple[float, float] | None
    start_yaw_spread_rad: float
    start_bearing_spread_rad: float = math.pi

    @property
    def goal_size(self) -> int:
        return len(self.goal_fields)


_TRUCK_GOAL = ("x_m", "y_m", "cos_yaw", "sin_yaw", "spread_m")
_PALLET_GOAL = ("x_m", "y_m", "cos_2yaw", "sin_2yaw", "placed")

TASK_SPECS: dict[str, TaskSpec] = {
    "approach": TaskSpec(
        name="approach",
        env_id="ForkliftApproach-v0",
        goal_fields=_TRUCK_GOAL,
        max_episode_steps=300,
        tolerance_position_m=0.15,
        tolerance_yaw_rad=0.10,
        tolerance_spread_m=0.03,
        start_radius_m=(1.0, 3.0),
        start_yaw_spread_rad=math.pi / 6,
        start_bearing_spread_rad=math.pi / 6,
    ),
    "pick": TaskSpec(
        name="pick",
        env_id="ForkliftPick-v0",
        goal_fields=(*_TRUCK_GOAL, "pallet_z_m"),
        max_episode_steps=600,
        tolerance_position_m=0.30,
        tolerance_yaw_rad=0.15,
        tolerance_spread_m=None,
        start_radius_m=(0.5, 2.5),
        start_yaw_spread_rad=0.25 * math.pi,
    ),
    "deliver": TaskSpec(
        name="deliver",
        env_id="ForkliftDeliver-v0",
        goal_fields=_PALLET_GOAL,
        max_episode_steps=600,
        tolerance_position_m=None,
        tolerance_yaw_rad=None,
        tolerance_spread_m=None,
        start_radius_m=(1.0, 4.0),
        start_yaw_spread_rad=math.pi,
    ),
    "pallet": TaskSpec(
        name="pallet",
        env_id="ForkliftPallet-v0",
        goal_fields=_PALLET_GOAL,
        max_episode_steps=2000,
        tolerance_position_m=None,
        tolerance_yaw_rad=None,
        tolerance_spread_m=None,
        start_radius_m=None,
        start_yaw_spread_rad=0.0,
    ),
}


def task_spec(task: str) -> TaskSpec:
    """The ``TaskSpec`` of a task name (``ValueError`` naming the choices otherwise)."""
    if task not in TASK_SPECS:
        raise ValueError(f"task must be one of {', '.join(TASKS)}, got {task!r}")
    return TASK_SPECS[task]


# --------------------------------------------------------------------------- goal vectors


def truck_goal(x: float, y: float, yaw: float, spread_m: float) -> NDArray[np.float32]:
    """(5,) approach goal of a truck pose and spread."""
    return np.array((x, y, math.cos(yaw), math.sin(yaw), spread_m), dtype=np.float32)


def pick_goal(
    x: float, y: float, yaw: float, spread_m: float, pallet_z_m: float
) -> NDArray[np.float32]:
    """(6,) pick goal: a truck pose and spread, and the pallet's underside height."""
    return np.array((x, y, math.cos(yaw), math.sin(yaw), spread_m, pallet_z_m), dtype=np.float32)


def pallet_goal(x: float, y: float, yaw: float, placed: bool) -> NDArray[np.float32]:
    """(5,) deliver / pallet goal: a pallet pose (yaw modulo pi) and ``placed``."""
    return np.array(
        (x, y, math.cos(2.0 * yaw), math.sin(2.0 * yaw), 1.0 if placed else 0.0),
        dtype=np.float32,
    )


@dataclass(frozen=True)
class GoalErrors:
    """Errors between achieved and desired goals, each of the goals' leading shape:
    position (m), yaw (rad; modulo pi for pallets), spread (m), missing lift (m) and
    ``placed`` mismatch (0/1)."""

    position_m: FloatArray
    yaw_rad: FloatArray
    spread_m: FloatArray
    missing_lift_m: FloatArray
    placed: FloatArray


def goal_errors(task: str, achieved: Any, desired: Any) -> GoalErrors:
    """The ``GoalErrors`` of goal vectors (..., n) of ``task``; ``ValueError`` on a wrong shape."""
    spec = task_spec(task)
    n = spec.goal_size
    a = np.asarray(achieved, dtype=np.float64)
    d = np.asarray(desired, dtype=np.float64)
    if a.ndim == 0 or a.shape[-1] != n or d.ndim == 0 or d.shape[-1] != n:
        raise ValueError(
            f"achieved_goal and desired_goal must have shape (..., {n}), "
            f"got {a.shape} and {d.shape}"
        )
    position = np.hypot(a[..., 0] - d[..., 0], a[..., 1] - d[..., 1])
    dot = a[..., 2] * d[..., 2] + a[..., 3] * d[..., 3]
    cross = a[..., 2] * d[..., 3] - a[..., 3] * d[..., 2]
    angle = np.arctan2(np.abs(cross), dot)
    zero = np.zeros_like(position)
    if spec.goal_fields[2] == "cos_2yaw":
        return GoalErrors(position, 0.5 * angle, zero, zero, np.abs(a[..., 4] - d[..., 4]))
    spread = np.abs(a[..., 4] - d[..., 4])
    lift = np.maximum(0.0, d[..., 5] - a[..., 5]) if n > 5 else zero
    return GoalErrors(position, angle, spread, lift, zero)


def goal_distance_m(task: str, errors: GoalErrors) -> FloatArray:
    """The goal term of the distance-to-go ``D`` (m) from ``GoalErrors``."""
    if task in ("deliver", "pallet"):
        return (
            errors.position_m
            + PALLET_YAW_WEIGHT_M_PER_RAD * errors.yaw_rad
            + PLACED_WEIGHT_M * errors.placed
        )
    return (
        errors.position_m
        + TRUCK_YAW_WEIGHT_M_PER_RAD * errors.yaw_rad
        + SPREAD_WEIGHT * errors.spread_m
        + LIFT_WEIGHT * errors.missing_lift_m
    )


@dataclass(frozen=True)
class Tolerances:
    """Success tolerances of one episode: position (m), yaw (rad), spread (m, approach)."""

    position_m: float
    yaw_rad: float
    spread_m: float = math.inf


def is_success(task: str, errors: GoalErrors, tol: Tolerances) -> NDArray[np.bool_]:
    """Success of each goal pair: within the tolerances (and, for pick, lifted enough;
    for deliver and pallet, ``placed`` as the goal wants)."""
    ok = (errors.position_m <= tol.position_m) & (errors.yaw_rad <= tol.yaw_rad + _YAW_SLACK_RAD)
    if task == "approach":
        ok &= errors.spread_m <= tol.spread_m
    elif task == "pick":
        ok &= errors.missing_lift_m <= 1e-6
    else:
        ok &= errors.placed < 0.5
    return np.asarray(ok, dtype=bool)


def step_bound_m(
    task: str,
    max_speed_mps: float,
    max_curvature_per_m: float,
    lift_rate_mps: float,
    spread_rate_mps: float,
    dt_s: float,
    pallet_reach_m: float,
) -> float:
    """``B``: the largest change of the distance-to-go ``D`` in one step (m).

    The truck's reference point moves at most ``v dt`` and turns by at most ``v dt k_max``;
    a carried pallet's centre (at most ``pallet_reach_m`` from it) moves by at most
    ``v dt (1 + reach k_max)``; spread and lift move at their rates.
    """
    ds = max_speed_mps * dt_s
    dyaw = ds * max_curvature_per_m
    truck = ds + TRUCK_YAW_WEIGHT_M_PER_RAD * dyaw
    truck += dt_s * (SPREAD_WEIGHT * spread_rate_mps + LIFT_WEIGHT * lift_rate_mps)
    if task in ("approach", "pick"):
        return truck
    pallet = ds + pallet_reach_m * dyaw + PALLET_YAW_WEIGHT_M_PER_RAD * dyaw
    return max(truck, pallet)


# --------------------------------------------------------------------------- rewards


def _info_array(info: Any, key: str, shape: tuple[int, ...], default: float) -> FloatArray:
    """``info[key]`` as floats broadcast to ``shape`` (one dict, or one per goal pair)."""
    if isinstance(info, Mapping):
        return np.full(shape, float(info.get(key, default)))
    values = [
        float(i.get(key, default)) if isinstance(i, Mapping) else default for i in _flat(info)
    ]
    return _shaped(np.asarray(values, dtype=np.float64), shape)


def _flat(info: Any) -> list[Any]:
    """The info dicts of a sequence or object array of them, flattened."""
    return list(np.ravel(np.asarray(info, dtype=object)))


def _shaped(values: FloatArray, shape: tuple[int, ...]) -> FloatArray:
    if values.size == int(np.prod(shape)):
        return values.reshape(shape)
    return np.broadcast_to(values, shape).copy()


def collided(info: Any, shape: tuple[int, ...]) -> FloatArray:
    """1.0 where an info dict reports a collision (``info["collision"]`` not None)."""
    if info is None:
        return np.zeros(shape)
    if isinstance(info, Mapping):
        return np.full(shape, 1.0 if info.get("collision") is not None else 0.0)
    flags = np.array(
        [
            1.0 if (isinstance(i, Mapping) and i.get("collision") is not None) else 0.0
            for i in _flat(info)
        ]
    )
    return _shaped(flags, shape)


_MISSING_INFO = (
    "the dense reward needs each step's info with its 'previous_achieved_goal' and stage "
    "distances (stable-baselines3's HerReplayBuffer: replay_buffer_kwargs="
    "{'copy_info_dict': True}); or use reward_type='sparse'"
)


def _previous_goals(info: Any, shape: tuple[int, ...], n: int) -> FloatArray:
    infos = [info] if isinstance(info, Mapping) else _flat(info)
    if not all(isinstance(i, Mapping) and PREVIOUS_GOAL_KEY in i for i in infos):
        raise ValueError(_MISSING_INFO)
    if isinstance(info, Mapping):
        prev = np.asarray(info[PREVIOUS_GOAL_KEY], dtype=np.float64)
        return np.broadcast_to(prev, (*shape, n))
    rows = [np.asarray(i[PREVIOUS_GOAL_KEY], dtype=np.float64) for i in infos]
    stacked = np.stack(rows) if rows else np.zeros((0, n))
    if stacked.shape[0] == int(np.prod(shape)):
        return stacked.reshape((*shape, n))
    return np.broadcast_to(stacked, (*shape, n))


def compute_reward(
    task: str,
    reward_type: str,
    achieved_goal: Any,
    desired_goal: Any,
    info: Any,
    tolerances: Tolerances,
    bound_m: float,
    collision_penalty: float,
) -> FloatArray:
    """Rewards (goals' leading shape) of achieved vs desired goals (see the module docstring).

    ``info``: one info dict of the env, or a sequence / object array of them (one per
    goal pair); ``None`` only for the sparse reward without collisions. The dense reward
    needs each step's ``info`` (its ``previous_achieved_goal`` and stage distances):
    ``ValueError`` without it.
    """
    errors = goal_errors(task, achieved_goal, desired_goal)
    shape = errors.position_m.shape
    success = is_success(task, errors, tolerances)
    if reward_type == "sparse":
        reward = np.where(success, 0.0, -1.0)
    else:
        if info is None:
            raise ValueError(_MISSING_INFO)
        n = task_spec(task).goal_size
        before = goal_errors(task, _previous_goals(info, shape, n), desired_goal)
        d_now = goal_distance_m(task, errors) + _info_array(info, STAGE_KEY, shape, 0.0)
        d_before = goal_distance_m(task, before) + _info_array(info, PREVIOUS_STAGE_KEY, shape, 0.0)
        shaped = -0.5 - 0.5 * (d_now - d_before) / bound_m
        reward = np.where(success, 0.0, np.clip(shaped, -1.0, 0.0))
    return np.asarray(reward + collision_penalty * collided(info, shape), dtype=np.float64)
