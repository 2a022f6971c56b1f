"""The task family: four ids, drawn starts, options, shaped rewards, collisions, the expert."""

from __future__ import annotations

import copy
import math
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import forklift_env
from forklift_env.agents import PlannerAgent
from forklift_env.env import DT_S, ForkliftPalletEnv, action_from_commands
from forklift_env.expert import scene_tasks
from forklift_env.models import FORKLIFT
from forklift_env.tasks import TASK_SPECS

IDS = [spec.env_id for spec in TASK_SPECS.values()]
SUB_TASKS = ["ForkliftApproach-v0", "ForkliftPick-v0", "ForkliftDeliver-v0"]


def run_expert(env: gym.Env[Any, Any], obs: Any) -> tuple[float, dict[str, Any], int]:
    """Run ``PlannerAgent.for_env`` to the end of the episode: (return, last info, steps)."""
    agent = PlannerAgent.for_env(env)
    total, steps = 0.0, 0
    while True:
        obs, reward, terminated, truncated, info = env.step(agent.act(obs))
        total += float(reward)
        steps += 1
        if terminated or truncated:
            return total, info, steps


def test_the_four_ids_are_registered_with_their_task_and_horizon() -> None:
    assert [i for i, _, _ in forklift_env.ENV_IDS] == IDS
    for env_id, task, steps in forklift_env.ENV_IDS:
        spec = gym.spec(env_id)
        assert spec.entry_point == "forklift_env.env:ForkliftPalletEnv"
        assert spec.kwargs["task"] == task
        assert spec.max_episode_steps == steps == TASK_SPECS[task].max_episode_steps


@pytest.mark.parametrize("env_id", IDS)
def test_check_env_on_a_built_in_scene(env_id: str) -> None:
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(env_id, scene="thesis")
    check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped, warn=True)
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_check_env_on_a_random_scene(env_id: str) -> None:
    # (a new random scene at every reset: tests/test_env.py, the pallet task)
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = gym.make(env_id, scene="random:7")
    check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped, warn=True)
    env.close()


@pytest.mark.parametrize("env_id", SUB_TASKS)
def test_seeded_starts_are_free_repeatable_and_varied(env_id: str) -> None:
    env = gym.make(env_id, scene="thesis")
    raw = env.unwrapped
    assert isinstance(raw, ForkliftPalletEnv)
    starts = []
    for seed in (0, 1, 2, 0):
        obs, info = env.reset(seed=seed)
        assert info["collision"] is None and not info["is_success"]
        starts.append(raw.truck.pose)
        assert scene_tasks(raw.scene).start_free(raw.task, raw.truck.pose)  # type: ignore[arg-type]
    assert starts[0] == starts[3]
    assert len({starts[0], starts[1], starts[2]}) == 3
    env.close()


def _start_geometry(
    raw: ForkliftPalletEnv, target: tuple[float, float, float]
) -> tuple[float, float, float]:
    """(distance, bearing from straight behind ``target``, yaw off ``target``) of the start."""
    x, y, yaw = raw.truck.pose
    behind = target[2] + math.pi
    bearing = math.atan2(y - target[1], x - target[0]) - behind
    wrap = lambda a: (a + math.pi) % (2 * math.pi) - math.pi  # noqa: E731
    return math.hypot(x - target[0], y - target[1]), abs(wrap(bearing)), abs(wrap(yaw - target[2]))


def test_approach_starts_lie_behind_the_pregrasp_pose_unless_asked_otherwise() -> None:
    spec = TASK_SPECS["approach"]
    assert spec.start_radius_m is not None
    env = gym.make("ForkliftApproach-v0", scene="thesis")
    raw = env.unwrapped
    assert isinstance(raw, ForkliftPalletEnv)
    anywhere = ForkliftPalletEnv(
        scene="thesis",
        task="approach",
        start_radius_m=(1.0, 3.0),
        start_yaw_spread_rad=math.pi,
        start_bearing_spread_rad=math.pi,
    )
    spread = []
    for seed in range(12):
        env.reset(seed=seed)
        target = scene_tasks(raw.scene).reference.pregrasp_pose  # type: ignore[arg-type]
        r, bearing, yaw = _start_geometry(raw, target)
        assert spec.start_radius_m[0] - 1e-9 <= r <= spec.start_radius_m[1] + 1e-9
        assert bearing <= spec.start_bearing_spread_rad + 1e-9
        assert yaw <= spec.start_yaw_spread_rad + 1e-9
        anywhere.reset(seed=seed)
        spread.append(_start_geometry(anywhere, target))
    assert max(b for _, b, _ in spread) > spec.start_bearing_spread_rad
    assert max(y for _, _, y in spread) > spec.start_yaw_spread_rad
    assert all(1.0 - 1e-9 <= r <= 3.0 + 1e-9 for r, _, _ in spread)
    anywhere.close()
    env.close()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"start_radius_m": (3.0, 1.0)}, "start_radius_m"),
        ({"start_radius_m": "far"}, "start_radius_m"),
        ({"start_yaw_spread_rad": 4.0}, "start_yaw_spread_rad"),
        ({"start_bearing_spread_rad": float("nan")}, "start_bearing_spread_rad"),
        ({"start_bearing_spread_rad": True}, "start_bearing_spread_rad"),
        ({"task": "pallet", "start_radius_m": (1.0, 2.0)}, "drawn starts"),
    ],
)
def test_bad_start_distribution_arguments_are_errors(kwargs: dict[str, Any], match: str) -> None:
    kwargs = {"task": "approach", **kwargs}
    with pytest.raises(ValueError, match=match):
        ForkliftPalletEnv(scene="thesis", **kwargs)


def test_the_pallet_task_keeps_the_scenes_start() -> None:
    env = gym.make("ForkliftPallet-v0", scene="thesis")
    raw = env.unwrapped
    assert isinstance(raw, ForkliftPalletEnv)
    for seed in (0, 5):
        env.reset(seed=seed)
        assert raw.truck.pose == pytest.approx(raw.scene.forklift.pose)  # type: ignore[union-attr]
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_reset_options_start_and_goal(env_id: str) -> None:
    env = gym.make(env_id, scene="thesis")
    raw = env.unwrapped
    assert isinstance(raw, ForkliftPalletEnv)
    env.reset(seed=0)
    start = raw.truck.pose
    env.reset(seed=1, options={"start": list(start)})
    assert raw.truck.pose == pytest.approx(start)
    with pytest.raises(ValueError, match="unknown reset option.*'strat'"):
        env.reset(options={"strat": [0, 0, 0]})
    with pytest.raises(ValueError, match=r"options\['start'\].*collision"):
        env.reset(options={"start": [2.5, -5.3, 0.0]})  # in a column of the thesis scene
    with pytest.raises(ValueError, match=r"options\['start'\]"):
        env.reset(options={"start": [1.0, float("nan"), 0.0]})
    if raw.task in ("approach", "pick"):
        goal = [*raw.goal_pose[:2], raw.goal_pose[2], 0.45]
        obs, _ = env.reset(seed=0, options={"goal": goal})
        assert obs["desired_goal"][4] == pytest.approx(0.45)
        assert obs["desired_goal"][:2] == pytest.approx(goal[:2])
    else:
        goal = [6.0, 2.6, math.pi / 2]
        obs, _ = env.reset(seed=0, options={"goal": goal})
        assert obs["desired_goal"][:2] == pytest.approx(goal[:2])
        with pytest.raises(ValueError, match=r"options\['goal'\] must be 3"):
            env.reset(options={"goal": [1.0, 2.0]})
    env.close()


def test_the_expert_solves_every_task_from_drawn_and_given_starts() -> None:
    for env_id in IDS:
        env = gym.make(env_id, scene="thesis")
        obs, _ = env.reset(seed=3)
        _, info, steps = run_expert(env, obs)
        assert info["is_success"] and info["collision"] is None, env_id
        assert steps < TASK_SPECS[env.unwrapped.task].max_episode_steps / 2  # type: ignore[attr-defined]
        env.close()
    env = gym.make("ForkliftApproach-v0", scene="thesis")
    raw = env.unwrapped
    assert isinstance(raw, ForkliftPalletEnv)
    obs, _ = env.reset(options={"start": [-8.0, -8.0, math.pi / 2]})  # the scene's far start
    _, info, _ = run_expert(env, obs)
    assert info["is_success"]
    env.close()


@pytest.mark.parametrize("seed", [21, 22])
def test_the_expert_delivers_every_task_on_unseen_random_scenes(seed: int) -> None:
    for env_id in IDS:
        env = gym.make(env_id, scene=f"random:{seed}")
        obs, _ = env.reset(seed=seed)
        _, info, _ = run_expert(env, obs)
        assert info["is_success"] and info["collision"] is None, (env_id, seed)
        env.close()


@pytest.mark.parametrize("env_id", ["ForkliftApproach-v0", "ForkliftDeliver-v0"])
def test_random_actions_move_the_achieved_goal_in_every_episode(env_id: str) -> None:
    env = gym.make(env_id, scene="thesis")
    env.action_space.seed(0)
    for seed in range(5):
        obs, _ = env.reset(seed=seed)
        first = obs["achieved_goal"].copy()
        moved = False
        for _ in range(30):
            obs, _, terminated, truncated, _ = env.step(env.action_space.sample())
            moved |= not np.array_equal(obs["achieved_goal"], first)
            if terminated or truncated:
                break
        assert moved, seed
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_driving_into_a_wall_returns_less_than_standing_still(env_id: str) -> None:
    env = gym.make(env_id, scene="thesis")
    assert env.spec is not None and env.spec.max_episode_steps is not None
    horizon = env.spec.max_episode_steps
    returns = {}
    for name, action in (("still", [0.0, 0.0, 0.0, 0.0]), ("crash", [1.0, 0.0, 0.0, 0.0])):
        env.reset(seed=0)
        total, steps = 0.0, 0
        while True:
            _, reward, terminated, truncated, info = env.step(np.array(action, np.float32))
            assert -1.0 - (horizon + 1) - 1e-9 <= float(reward) <= 0.0
            total += float(reward)
            steps += 1
            if terminated or truncated:
                break
        returns[name] = (total, steps, info["collision"])
    assert returns["still"][1] == horizon and returns["still"][2] is None
    assert returns["crash"][2] is not None and returns["crash"][1] < horizon
    assert returns["crash"][0] < returns["still"][0]
    assert returns["crash"][0] <= -horizon - 1  # below any collision-free episode
    env.close()


@pytest.mark.parametrize("env_id", IDS)
def test_dense_reward_has_a_gradient_from_the_first_step_and_stays_in_bounds(env_id: str) -> None:
    env = gym.make(env_id, scene="thesis")
    raw = env.unwrapped
    assert isinstance(raw, ForkliftPalletEnv)
    obs, _ = env.reset(seed=1)
    agent = PlannerAgent.for_env(env)
    still = env.step(np.zeros(4, np.float32))[1]
    assert still == pytest.approx(-0.5)
    rewards = []
    for _ in range(40):
        obs, reward, *_ = env.step(agent.act(obs))
        rewards.append(float(reward))
    assert max(rewards) > -0.5  # the expert's first steps already pay
    assert all(-1.0 <= r <= 0.0 for r in rewards)
    env.close()


@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.parametrize("reward_type", ["dense", "sparse"])
def test_relabelled_rewards_match_step_rewards(env_id: str, reward_type: str) -> None:
    env = gym.make(env_id, scene="thesis", reward_type=reward_type)
    raw = env.unwrapped
    assert isinstance(raw, ForkliftPalletEnv)
    obs, _ = env.reset(seed=2)
    rng = np.random.default_rng(0)
    achieved, desired, infos, rewards = [], [], [], []
    for _ in range(25):
        obs, reward, terminated, truncated, info = env.step(
            rng.uniform(-1, 1, 4).astype(np.float32)
        )
        achieved.append(obs["achieved_goal"])
        desired.append(obs["desired_goal"])
        infos.append(info)
        rewards.append(reward)
        if terminated or truncated:
            break
    batch = raw.compute_reward(np.stack(achieved), np.stack(desired), np.array(infos))
    assert np.array_equal(batch, np.array(rewards))
    relabel = np.asarray(raw.compute_reward(np.stack(achieved), np.stack(achieved), infos))
    collided = np.array([i["collision"] is not None for i in infos])
    assert np.all(relabel[~collided] == 0.0)  # the achieved goal is a success
    env.close()


def test_dense_reward_without_info_is_an_error() -> None:
    env = ForkliftPalletEnv(scene="thesis", task="approach")
    g = np.zeros(5)
    with pytest.raises(ValueError, match="needs each step's info"):
        env.compute_reward(g, g + 1.0, None)
    with pytest.raises(ValueError, match="copy_info_dict"):
        env.compute_reward(np.stack([g, g]), np.stack([g, g]), [{}, {}])
    with pytest.raises(ValueError, match="task must be one of"):
        ForkliftPalletEnv(scene="thesis", task="lift")
    env.close()


def test_deepcopy_gives_an_env_that_steps() -> None:
    env = gym.make("ForkliftApproach-v0", scene="thesis")
    env.reset(seed=0)
    clone = copy.deepcopy(env)
    obs, _ = clone.reset(seed=0)
    first, _ = env.reset(seed=0)
    assert np.array_equal(obs["observation"], first["observation"])
    a = np.array([0.5, 0.2, 0.0, 0.0], np.float32)
    assert np.array_equal(clone.step(a)[0]["observation"], env.step(a)[0]["observation"])
    assert clone.unwrapped.world is not env.unwrapped.world  # type: ignore[attr-defined]
    clone.close()
    env.step(a)  # the original still works
    env.close()


def test_pick_success_is_the_pallet_lifted_on_the_forks() -> None:
    env = gym.make("ForkliftPick-v0", scene="thesis")
    obs, _ = env.reset(seed=0)
    raw = env.unwrapped
    assert isinstance(raw, ForkliftPalletEnv)
    agent = PlannerAgent.for_env(env)
    while True:
        obs, _, terminated, truncated, info = env.step(agent.act(obs))
        if terminated or truncated:
            break
        assert info["pallet_pose"][3] < 0.1 or not info["attached"]
    assert info["is_success"] and info["attached"]
    assert info["pallet_pose"][3] >= 0.1 - 1e-9
    assert raw.truck.lift_m < FORKLIFT.carry_lift_m  # success as soon as 0.1 m is reached
    env.close()


def test_deliver_starts_with_the_pallet_on_the_forks() -> None:
    env = gym.make("ForkliftDeliver-v0", scene="thesis")
    obs, info = env.reset(seed=4)
    assert info["attached"] and obs["observation"][8] == 1.0
    assert info["pallet_pose"][3] > 0.05
    step = action_from_commands(1.0, 0.0, 0.0, 0.0, env.unwrapped.limits)  # type: ignore[attr-defined]
    before = info["pallet_pose"]
    _, _, _, _, info = env.step(step)
    assert math.hypot(info["pallet_pose"][0] - before[0], info["pallet_pose"][1] - before[1]) == (
        pytest.approx(1.0 * DT_S, rel=0.2)
    )
    env.close()
