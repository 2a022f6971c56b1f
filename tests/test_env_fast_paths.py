"""The env's fast step equals the slow, generic computation, number for number.

Each step of a fixed action sequence (random actions with collisions, a planner-agent
delivery, every task, lidar on) is recomputed from the env's state the slow way:
``placed`` and ``forks_in_pockets`` by the pocket edge tests alone, the goals by the goal
functions, the stage distance by numpy over every grasp, the lidar with the pybullet bodies
synced and no body skipped, the info by ``goal_errors`` / ``is_success`` and the reward by
the vectorised ``compute_reward``. Observations, rewards, flags and infos must be equal
bit for bit. The broad-phase shortcuts have their own exact checks below.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import forklift_env  # noqa: F401  (registers the ids)
from forklift_env.agents import PlannerAgent
from forklift_env.contacts import Box, ContactMonitor, MovingState
from forklift_env.env import LIDAR_RANGE_M, RESTING_TOLERANCE_M, ForkliftPalletEnv
from forklift_env.models import EPAL, FORKLIFT
from forklift_env.pockets import PocketGeometry
from forklift_env.scene import load_scene
from forklift_env.tasks import (
    PICKUP_STAGE_M,
    PREVIOUS_GOAL_KEY,
    PREVIOUS_STAGE_KEY,
    STAGE_KEY,
    TRUCK_YAW_WEIGHT_M_PER_RAD,
    GoalErrors,
    goal_errors,
    is_success,
    pallet_goal,
    pick_goal,
    truck_goal,
)
from forklift_env.world import FORKLIFT_NAME, Contact, World
from planners.poses import relative


class SlowMonitor(ContactMonitor):
    """The contact check with the plain broad phase (every body's box, every step) and
    the narrow phase asked with every other body as an ignored pair."""

    def swept_candidates(self, swept: Box) -> tuple[str, ...]:
        return self.candidates((swept,))

    def query(self, state: MovingState, names: tuple[str, ...]) -> tuple[float, Contact | None]:
        self.sync(state)
        moving = (FORKLIFT_NAME, self.task_body) if state.carried is not None else (FORKLIFT_NAME,)
        ignore = [(a, b) for a in moving for b in self.world.body_names if b not in names]
        clearance, worst = self.margin_m, None
        for c in self.world.contacts(moving, ignore_pairs=ignore, distance_m=self.margin_m):
            if self.counts(c, state):
                clearance = min(clearance, max(c.distance_m, 0.0))
                if c.distance_m < -1e-4 and (worst is None or c.distance_m < worst.distance_m):
                    worst = c
        return clearance, worst


def reference_stage_m(env: ForkliftPalletEnv) -> float:
    """The stage distance over every grasp with numpy arrays."""
    if env.task != "pallet" or env.carried is not None or not len(env._grasps_in_pallet):
        return 0.0
    position, yaw = env._errors()
    if position <= env.tolerance_position_m and yaw <= env.tolerance_yaw_rad:
        return 0.0
    px, py, pyaw = env.pallet_pose
    g = env._grasps_in_pallet
    c, s = math.cos(pyaw), math.sin(pyaw)
    gx = px + c * g[:, 0] - s * g[:, 1]
    gy = py + s * g[:, 0] + c * g[:, 1]
    t = env.truck
    dyaw = np.abs(np.angle(np.exp(1j * (t.yaw_rad - (pyaw + g[:, 2])))))
    d = np.hypot(gx - t.x_m, gy - t.y_m) + TRUCK_YAW_WEIGHT_M_PER_RAD * dyaw
    return float(d.min()) + PICKUP_STAGE_M


def reference_step(env: ForkliftPalletEnv, previous: dict[str, Any]) -> tuple[Any, ...]:
    """(observation, reward, terminated, info) of the env's state, the slow way;
    ``previous`` holds the last step's achieved goal and stage distance."""
    assert env.pockets is not None and env.world is not None and env._monitor is not None
    t = env.truck
    pose = (t.x_m, t.y_m, t.yaw_rad)
    placed = (
        env.carried is None
        and env.pallet_z_m <= RESTING_TOLERANCE_M
        and env.pockets._edges_clear_of(pose, t.spread_m, env.pallet_pose)
    )
    if env.carried is None:  # the flag follows the pockets until the pallet is lifted
        assert env.forks_in_pockets == env.pockets._edges_in_pockets(
            pose, t.lift_m, t.spread_m, env.pallet_pose
        )
    if env.task == "approach":
        achieved = truck_goal(*pose, t.spread_m)
    elif env.task == "pick":
        achieved = pick_goal(*pose, t.spread_m, env.pallet_z_m)
    else:
        achieved = pallet_goal(*env.pallet_pose, placed)
    rel = relative(pose, env.pallet_pose)
    values = [
        t.x_m,
        t.y_m,
        math.cos(t.yaw_rad),
        math.sin(t.yaw_rad),
        t.speed_mps,
        t.steer_rad,
        t.lift_m,
        t.spread_m,
        1.0 if env.carried is not None else 0.0,
        rel[0],
        rel[1],
        math.cos(2.0 * rel[2]),
        math.sin(2.0 * rel[2]),
        env.pallet_z_m,
    ]
    obs = np.array(values, dtype=np.float32)
    if env.lidar_rays:
        origins, ends = env._lidar_rays()
        env._monitor.sync(env._moving_state())  # every body where the state says
        lidar = env.world.ray_test_batch(origins, ends) * LIDAR_RANGE_M
        obs = np.concatenate([obs, lidar.astype(np.float32)])
    observation = {"observation": obs, "achieved_goal": achieved, "desired_goal": env._goal}
    stage = reference_stage_m(env)
    position_error, yaw_error = env._errors()
    errors = goal_errors(env.task, achieved.astype(np.float64), env._goal)
    if env.task in ("deliver", "pallet"):
        errors = GoalErrors(
            np.asarray(position_error),
            np.asarray(yaw_error),
            errors.spread_m,
            errors.missing_lift_m,
            errors.placed,
        )
    collision = previous["collision"]  # of the env with the slow contact check
    info = {
        "is_success": collision is None and bool(is_success(env.task, errors, env._tolerances)),
        "collision": collision,
        "attached": env.carried is not None,
        "placed": placed,
        "position_error_m": position_error,
        "yaw_error_rad": yaw_error,
        "pallet_pose": (*env.pallet_pose, env.pallet_z_m),
        PREVIOUS_GOAL_KEY: previous["achieved"],
        STAGE_KEY: stage,
        PREVIOUS_STAGE_KEY: previous["stage"],
    }
    reward = float(env.compute_reward(achieved, env._goal, info))
    terminated = bool(info["is_success"] or collision is not None)
    previous.update(achieved=achieved, stage=stage)
    return observation, reward, terminated, info


def assert_equal(a: Any, b: Any, where: str) -> None:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        assert isinstance(a, np.ndarray) and isinstance(b, np.ndarray), where
        assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), (
            where,
            a,
            b,
        )
    else:
        assert type(a) is type(b) and repr(a) == repr(b), (where, a, b)


def replay(env: gym.Env[Any, Any], slow: gym.Env[Any, Any], actions: Any, seed: int) -> int:
    """Step ``actions`` (resetting after each episode end) in ``env`` and in ``slow`` (the
    same env with ``SlowMonitor``), comparing every step with ``reference_step``; returns
    the number of episode ends."""
    fast: ForkliftPalletEnv = env.unwrapped  # type: ignore[assignment]
    obs, _ = env.reset(seed=seed)
    slow.reset(seed=seed)
    monitor = slow.unwrapped._monitor  # type: ignore[attr-defined]
    monitor.__class__ = SlowMonitor
    previous = {"achieved": obs["achieved_goal"], "stage": fast._stage_m}
    ends = 0
    for k, action in enumerate(actions):
        obs, reward, terminated, truncated, info = env.step(action)
        slow_info = slow.step(action)[4]
        assert info["collision_links"] == slow_info["collision_links"], k
        previous["collision"] = slow_info["collision"]
        ref_obs, ref_reward, ref_terminated, ref_info = reference_step(fast, previous)
        for key in ref_obs:
            assert_equal(obs[key], ref_obs[key], f"step {k} {key}")
        assert_equal(reward, ref_reward, f"step {k} reward")
        assert terminated == ref_terminated, k
        for key, value in ref_info.items():
            assert_equal(info[key], value, f"step {k} info {key}")
        if terminated or truncated:
            ends += 1
            obs, _ = env.reset()
            slow.reset()
            previous = {"achieved": obs["achieved_goal"], "stage": fast._stage_m}
    return ends


def random_actions(steps: int, seed: int, forward: float) -> Any:
    actions = np.random.default_rng(seed).uniform(-1.0, 1.0, (steps, 4)).astype(np.float32)
    actions[:, 0] = np.clip(actions[:, 0] + forward, -1.0, 1.0)
    return actions


@pytest.mark.parametrize(
    ("env_id", "kwargs", "steps", "forward"),
    [
        ("ForkliftPallet-v0", {"scene": "thesis", "lidar_rays": 16}, 600, 0.8),
        ("ForkliftPallet-v0", {"scene": "aisles", "reward_type": "sparse"}, 300, 0.6),
        ("ForkliftApproach-v0", {"scene": "thesis", "lidar_rays": 4}, 300, 0.3),
        ("ForkliftPick-v0", {"scene": "thesis"}, 200, 0.3),
        ("ForkliftDeliver-v0", {"scene": "thesis", "lidar_rays": 8}, 300, 0.3),
    ],
)
def test_random_actions_step_as_the_slow_path(
    env_id: str, kwargs: dict[str, Any], steps: int, forward: float
) -> None:
    env = gym.make(env_id, max_episode_steps=150, **kwargs)
    slow = gym.make(env_id, max_episode_steps=150, **kwargs)
    try:
        ends = replay(env, slow, random_actions(steps, 3, forward), seed=3)
    finally:
        env.close()
        slow.close()
    assert ends >= 1  # a collision (or the time limit) and the reset after it


def test_planner_delivery_steps_as_the_slow_path() -> None:
    """Near pallets and walls: pockets, lifting, carrying, placing, the swept contacts."""
    scene = load_scene("thesis")
    agent = PlannerAgent.for_scene(scene)
    env = ForkliftPalletEnv(scene=scene, max_episode_steps=4000, lidar_rays=8)
    slow = ForkliftPalletEnv(scene=scene, max_episode_steps=4000, lidar_rays=8)
    obs, _ = env.reset(seed=0)
    actions = []
    while not agent.done:
        actions.append(agent.act(obs))
        obs, _, terminated, truncated, info = env.step(actions[-1])
        if terminated or truncated:
            break
    assert info["is_success"]
    try:
        replay(env, slow, actions, seed=0)
    finally:
        env.close()
        slow.close()


def test_far_blades_shortcut_agrees_with_the_edge_tests() -> None:
    """``blades_far`` never answers where the edge tests would say "in the pockets" or
    "not clear": random truck poses around a pallet, thickest near the bound's radius."""
    geometry = PocketGeometry(FORKLIFT, EPAL)
    rng = np.random.default_rng(0)
    pallet = (0.3, -0.2, 0.4)
    far = 0
    for _ in range(20000):
        r = rng.uniform(0.0, 4.0)
        a = rng.uniform(-math.pi, math.pi)
        pose = (pallet[0] + r * math.cos(a), pallet[1] + r * math.sin(a), rng.uniform(-4, 4))
        spread = rng.uniform(FORKLIFT.spread_min_m, FORKLIFT.spread_max_m)
        lift = rng.uniform(0.0, 0.12)
        if geometry.blades_far(pose, spread, pallet):
            far += 1
            assert not geometry._edges_in_pockets(pose, lift, spread, pallet)
            assert geometry._edges_clear_of(pose, spread, pallet)
        assert geometry.in_pockets(pose, lift, spread, pallet) == geometry._edges_in_pockets(
            pose, lift, spread, pallet
        )
        assert geometry.clear_of(pose, spread, pallet) == geometry._edges_clear_of(
            pose, spread, pallet
        )
    assert 5000 < far < 19000


def test_contacts_among_candidates_equal_contacts_ignoring_the_rest() -> None:
    with World(load_scene("thesis")) as world:
        names = [n for n in world.body_names if n not in (FORKLIFT_NAME, "floor")]
        rng = np.random.default_rng(1)
        x0, y0, x1, y1 = world.scene.bounds
        hits = 0
        for _ in range(60):
            pose = (rng.uniform(x0, x1), rng.uniform(y0, y1), rng.uniform(-math.pi, math.pi))
            world.set_forklift(pose, 0.05, 0.4)
            among = [n for n in names if rng.random() < 0.6]
            ignore = [(FORKLIFT_NAME, n) for n in world.body_names if n not in among]
            ignore.remove((FORKLIFT_NAME, FORKLIFT_NAME))
            fast = world.contacts([FORKLIFT_NAME], distance_m=0.5, among=among)
            slow = world.contacts([FORKLIFT_NAME], ignore_pairs=ignore, distance_m=0.5)
            assert fast == slow
            hits += bool(fast)
        assert hits >= 5


@pytest.mark.parametrize("scene", ["thesis", "aisles", "loading"])
def test_free_box_has_nothing_near_and_no_side_can_grow(scene: str) -> None:
    """The broad phase's remembered box: it holds the swept box, no body's box comes within
    the margin, and every side stops at a body's margin or at the floor's edge."""
    env = gym.make("ForkliftPallet-v0", scene=scene)
    env.reset(seed=3)
    inner = env.unwrapped
    assert isinstance(inner, ForkliftPalletEnv)
    monitor = inner._monitor
    assert monitor is not None
    f0, g0, f1, g1 = monitor.floor_m
    rng = np.random.default_rng(4)
    boxes = 0
    for _ in range(300):
        pose = (rng.uniform(f0, f1), rng.uniform(g0, g1), rng.uniform(-math.pi, math.pi))
        swept = monitor.box(pose, monitor.truck_rect_m)
        if monitor.candidates((swept,)):
            continue
        box = monitor.free_box_around(swept)
        assert box[0] <= swept[0] and box[1] <= swept[1], (swept, box)
        assert box[2] >= swept[2] and box[3] >= swept[3], (swept, box)
        assert monitor.candidates((box,)) == ()
        step = 1e-4  # m: more than the box's gap to the margin
        for side, edge in enumerate((f0, g0, f1, g1)):
            sides = list(box)
            sides[side] += step if side >= 2 else -step
            grown: Box = (sides[0], sides[1], sides[2], sides[3])
            beyond = sides[side] > edge if side >= 2 else sides[side] < edge
            assert beyond or monitor.candidates((grown,)), (scene, swept, box, side)
        boxes += 1
    env.close()
    assert boxes >= 30


def test_rays_skip_the_truck_and_restore_its_groups() -> None:
    with World(load_scene("thesis")) as world:
        x, y, _ = world.forklift_pose()
        origins = np.array([[x - 6.0, y, 0.5]])
        ends = np.array([[x + 6.0, y, 0.5]])
        hit = world.ray_test_batch(origins, ends)[0]
        assert hit < 1.0
        through = world.ray_test_batch(origins, ends, skip=[FORKLIFT_NAME])[0]
        assert through > hit
        assert world.ray_test_batch(origins, ends)[0] == hit  # still seen without skip
        pallet = "pallet:" + world.scene.task.pallet
        world.ray_test_batch(origins, ends, skip=[pallet])  # the truck back in its group
        assert world.ray_test_batch(origins, ends, skip=[pallet])[0] == hit
        with pytest.raises(ValueError, match="movable pallets"):
            world.ray_test_batch(origins, ends, skip=["floor"])
