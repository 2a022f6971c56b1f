"""Baselines that learn on the task family: SAC + HER, and behaviour cloning of the expert.

Needs the ``rl`` extra (stable-baselines3, torch) and, for ``bc``, the ``datasets`` extra
(Minari): ``pip install -e ".[rl,datasets]"``.

    # SAC + HER (stable-baselines3) on Approach, evaluated every 5,000 env steps
    python scripts/train_baseline.py sac --env ForkliftApproach-v0 --scene thesis \\
        --steps 100000 --out out/baseline/approach
    # behaviour cloning from recorded expert episodes (forklift-env record), then evaluated
    python scripts/train_baseline.py bc --env ForkliftPick-v0 --scene thesis \\
        --dataset forklift/pick-thesis-v0 --out out/baseline/bc-pick
    # env steps per second under SB3: one env, and a 2-worker SubprocVecEnv
    python scripts/train_baseline.py speed --env ForkliftApproach-v0 --scene thesis
    # learning curves (PNG) from the CSV files the runs wrote
    python scripts/train_baseline.py plot out/baseline/approach out/baseline/pick --png docs/curves.png

SAC + HER (``sac``): stable-baselines3's SAC with its ``HerReplayBuffer`` (``future``
goals), on the registered env with three choices a goal-reaching learner needs here:

- each action is held for ``--repeat`` env steps (4: the learner decides every 0.2 s, as
  parking-v0's 5 Hz policy; the action sets the speed, so fresh random actions every
  0.05 s average out and the truck random-walks about a metre in a 300-step episode);
- ``GoalFrameExtractor`` feeds the networks the goal in the truck's frame beside the
  scaled observation (positions are metres over a whole warehouse);
- the training reward is the env's sparse one with a collision penalty of
  ``-1 / (1 - gamma)`` (-20 with the default gamma of 0.95): under the learner's discount
  a collision still costs more than never arriving, while the env's default
  ``-(horizon + 1)`` (the rule for undiscounted returns) puts one Q-target 300 times the
  step cost away, next to the goal (the pre-grasp pose is 0.30 m from the pallet), and
  the learner keeps away from it.

``--steps`` and ``--eval-every`` count env steps (``repeat`` per decision).

Evaluation: ``--eval-episodes`` episodes with deterministic actions from reset seeds
100000, 100001, ... (starts the training never drew), success = ``info["is_success"]`` on
the last step; the mean return is the env's own reward summed over the episode (with the
training's reward type and collision penalty). Each run writes ``curve.csv`` (env steps,
success rate, mean return, seconds) and prints a table; the seeds make a run repeatable
on one machine. No logger folders are written (SB3's default makes ``/tmp/SB3-*``).
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import gymnasium as gym  # noqa: E402

import forklift_env  # noqa: E402, F401  (registers the ids)

#: Reset seeds of the evaluation episodes: far from the training's (0, 1, 2, ...).
EVAL_SEED = 100_000


def make_env(
    env_id: str, scene: str | None, max_steps: int | None = None, **kwargs: Any
) -> gym.Env[Any, Any]:
    kwargs = {"scene": scene, **{k: v for k, v in kwargs.items() if v is not None}}
    if max_steps is not None:
        kwargs["max_episode_steps"] = max_steps
    return gym.make(env_id, **kwargs)


#: Length scale (m) of the goal-relative features of ``GoalFrameExtractor``.
GOAL_FRAME_SCALE_M = 2.0


def goal_frame_extractor() -> type:
    """``GoalFrameExtractor``: an SB3 features extractor for the task family's dict
    observations (imports torch and stable-baselines3 when called).

    Beside every observation, achieved- and desired-goal entry scaled to about [-1, 1]
    (positions by the observation bound), it computes what a goal-reaching policy needs
    and an MLP finds hard to compose from absolute coordinates: the desired position minus
    the achieved one in the truck's frame (``GOAL_FRAME_SCALE_M``), its distance, the
    cos and sin of the angle from the achieved to the desired goal (yaw, or twice the yaw
    for the pallet goals), and the differences of the remaining goal entries. It reads the
    goals only, so hindsight relabelling stays exact.
    """
    import torch
    from gymnasium import spaces
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor

    def bound(box: Any) -> torch.Tensor:
        b = np.maximum(np.abs(box.low), np.abs(box.high)).astype(np.float32)
        return torch.as_tensor(np.where(np.isfinite(b) & (b > 0), b, 1.0))

    class GoalFrameExtractor(BaseFeaturesExtractor):
        def __init__(self, observation_space: spaces.Dict) -> None:
            n_obs = int(np.prod(observation_space["observation"].shape or (0,)))
            n_goal = int(np.prod(observation_space["achieved_goal"].shape or (0,)))
            super().__init__(observation_space, n_obs + 2 * n_goal + 5 + (n_goal - 4))
            obs_scale = bound(observation_space["observation"])
            obs_scale[9:11] = 3.0 * GOAL_FRAME_SCALE_M  # the pallet in the truck frame
            self.register_buffer("obs_scale", obs_scale)
            goal_scale = bound(observation_space["achieved_goal"])
            self.register_buffer("goal_scale", goal_scale)

        def forward(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
            o, a, d = obs["observation"], obs["achieved_goal"], obs["desired_goal"]
            obs_scale: torch.Tensor = self.obs_scale  # type: ignore[assignment]
            goal_scale: torch.Tensor = self.goal_scale  # type: ignore[assignment]
            c, s = o[:, 2], o[:, 3]
            dx, dy = d[:, 0] - a[:, 0], d[:, 1] - a[:, 1]
            ex = (c * dx + s * dy) / GOAL_FRAME_SCALE_M
            ey = (-s * dx + c * dy) / GOAL_FRAME_SCALE_M
            cos_rel = d[:, 2] * a[:, 2] + d[:, 3] * a[:, 3]
            sin_rel = d[:, 3] * a[:, 2] - d[:, 2] * a[:, 3]
            rest = (d[:, 4:] - a[:, 4:]) / (0.2 * goal_scale[4:])
            return torch.cat(
                [
                    o / obs_scale,
                    a / goal_scale,
                    d / goal_scale,
                    torch.stack([ex, ey, torch.hypot(ex, ey), cos_rel, sin_rel], dim=1),
                    rest.clamp(-5.0, 5.0),
                ],
                dim=1,
            )

    return GoalFrameExtractor


def start_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    """The env's start-distribution arguments given on the command line."""
    return {
        "start_radius_m": None if args.start_radius is None else tuple(args.start_radius),
        "start_yaw_spread_rad": args.start_yaw_spread,
        "start_bearing_spread_rad": args.start_bearing_spread,
    }


def quiet_logger() -> Any:
    """An SB3 logger that writes nothing (the default one makes a ``/tmp/SB3-*`` folder)."""
    from stable_baselines3.common.logger import Logger

    return Logger(folder=None, output_formats=[])


def evaluate(policy: Any, env: gym.Env[Any, Any], episodes: int) -> tuple[float, float]:
    """(success rate, mean return) of ``policy(obs) -> action`` over ``episodes`` episodes
    from the evaluation seeds."""
    wins, returns = 0, []
    for i in range(episodes):
        obs, _ = env.reset(seed=EVAL_SEED + i)
        total = 0.0
        while True:
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            total += float(info.get("env_return", reward))
            if terminated or truncated:
                break
        wins += bool(info["is_success"])
        returns.append(total)
    return wins / episodes, float(np.mean(returns))


def _write_curve(out: Path, rows: list[tuple[int, float, float, float]]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "curve.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["env_steps", "success_rate", "mean_return", "seconds"])
        for row in rows:
            w.writerow([row[0], f"{row[1]:.4f}", f"{row[2]:.3f}", f"{row[3]:.1f}"])


class Frozen(dict[str, Any]):
    """An info dict the replay buffer's relabelling may share instead of deep-copying
    (``compute_reward`` only reads it)."""

    def __deepcopy__(self, memo: dict[int, Any]) -> Frozen:
        return self


class ActionRepeat(gym.Wrapper[Any, Any, Any, Any]):
    """Hold each action for ``repeat`` env steps (stopping at the episode's end): the
    learner decides every ``repeat * 0.05`` s, as parking-v0's 5 Hz policy does.

    Its reward is the task's own ``compute_reward`` of the held step (so relabelled goals
    get exactly it): sparse, 0 on success else -1; dense, the shaping of the whole held
    step, with its step bound ``repeat`` times the env's. Both add the env's collision
    reward. ``info`` is the last env step's, its ``previous_achieved_goal`` and previous
    stage distance those before the held step, plus ``env_steps`` and ``env_return`` (the
    env's own reward summed over the held step).
    """

    def __init__(self, env: gym.Env[Any, Any], repeat: int) -> None:
        super().__init__(env)
        self.repeat = int(repeat)

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        from forklift_env.tasks import PREVIOUS_GOAL_KEY, PREVIOUS_STAGE_KEY

        total, n = 0.0, 0
        first: dict[str, Any] | None = None
        for _ in range(self.repeat):
            obs, reward, terminated, truncated, info = self.env.step(action)
            if first is None:
                first = info
            total += float(reward)
            n += 1
            if terminated or truncated:
                break
        assert first is not None
        info = dict(info)
        info[PREVIOUS_GOAL_KEY] = first[PREVIOUS_GOAL_KEY]
        info[PREVIOUS_STAGE_KEY] = first[PREVIOUS_STAGE_KEY]
        info["env_steps"], info["env_return"] = n, total
        reward = float(self.compute_reward(obs["achieved_goal"], obs["desired_goal"], info))
        return obs, reward, terminated, truncated, info

    def compute_reward(self, achieved_goal: Any, desired_goal: Any, info: Any) -> Any:
        from forklift_env.tasks import compute_reward

        u: Any = self.env.unwrapped
        return compute_reward(
            u.task,
            u.reward_type,
            achieved_goal,
            desired_goal,
            info,
            u._tolerances_for_reward(),
            self.repeat * u.step_bound_m,
            u.collision_reward,
        )


def sac(args: argparse.Namespace) -> None:
    """SAC with hindsight experience replay (future strategy), each action held for
    ``--repeat`` env steps; ``--steps`` and ``--eval-every`` count env steps."""
    import torch
    from stable_baselines3 import SAC, HerReplayBuffer
    from stable_baselines3.common.callbacks import BaseCallback

    from forklift_env.tasks import PREVIOUS_GOAL_KEY, PREVIOUS_STAGE_KEY, STAGE_KEY

    class LeanInfoHer(HerReplayBuffer):
        """HER that keeps (and shares for relabelling) only the info keys the reward
        reads: the collision and the dense reward's shaping terms."""

        KEYS = ("collision", PREVIOUS_GOAL_KEY, STAGE_KEY, PREVIOUS_STAGE_KEY)

        def add(
            self, obs: Any, next_obs: Any, action: Any, reward: Any, done: Any, infos: Any
        ) -> None:
            lean: list[dict[str, Any]] = [
                Frozen({k: i[k] for k in self.KEYS if k in i}) for i in infos
            ]
            for full, small in zip(infos, lean, strict=True):
                if "TimeLimit.truncated" in full:
                    small["TimeLimit.truncated"] = full["TimeLimit.truncated"]
            super().add(obs, next_obs, action, reward, done, lean)

    torch.set_num_threads(1)
    repeat = args.repeat
    collision = args.collision_reward
    if collision is None:  # a collision costs as much as never arriving, under the discount
        collision = -round(1.0 / (1.0 - args.gamma), 6)
    env_kwargs = {"reward_type": args.reward, "collision_reward": collision, **start_kwargs(args)}
    env = ActionRepeat(make_env(args.env, args.scene, args.max_episode_steps, **env_kwargs), repeat)
    eval_env = ActionRepeat(
        make_env(args.env, args.scene, args.max_episode_steps, **env_kwargs), repeat
    )
    policy_kwargs: dict[str, Any] = {"net_arch": [args.width, args.width]}
    if args.features == "goal-frame":
        policy_kwargs["features_extractor_class"] = goal_frame_extractor()
    decisions = max(1, args.steps // repeat)
    model = SAC(
        "MultiInputPolicy",
        env,
        replay_buffer_class=LeanInfoHer,
        # the dense reward's shaping reads each step's info (previous achieved goal)
        replay_buffer_kwargs={
            "n_sampled_goal": args.her_goals,
            "goal_selection_strategy": "future",
            "copy_info_dict": True,
        },
        learning_rate=args.lr,
        buffer_size=min(1_000_000, decisions),
        learning_starts=min(args.learning_starts // repeat, max(1, decisions // 2)),
        train_freq=args.train_freq,
        gradient_steps=args.gradient_steps,
        batch_size=args.batch,
        gamma=args.gamma,
        tau=args.tau,
        policy_kwargs=policy_kwargs,
        use_sde=args.sde,
        seed=args.seed,
        verbose=0,
        device="cpu",
    )
    model.set_logger(quiet_logger())
    rows: list[tuple[int, float, float, float]] = []
    t0 = time.perf_counter()

    def policy(obs: Any) -> Any:
        return model.predict(obs, deterministic=True)[0]

    def record(env_steps: int) -> None:
        rate, ret = evaluate(policy, eval_env, args.eval_episodes)
        rows.append((env_steps, rate, ret, time.perf_counter() - t0))
        print(
            f"{env_steps:8d} env steps  success {rate:6.1%}  return {ret:9.2f}  "
            f"{time.perf_counter() - t0:7.0f} s",
            flush=True,
        )
        _write_curve(Path(args.out), rows)

    class Evaluate(BaseCallback):
        def _on_step(self) -> bool:
            if (self.num_timesteps * repeat) % args.eval_every < repeat:
                record(self.num_timesteps * repeat // args.eval_every * args.eval_every)
            return True

    model.learn(total_timesteps=decisions, callback=Evaluate())
    if not rows or rows[-1][0] != decisions * repeat:
        record(decisions * repeat)
    best = max(rows, key=lambda r: r[1])
    print(
        f"{args.env} SAC+HER: final success {rows[-1][1]:.1%} after {rows[-1][0]} env steps, "
        f"best {best[1]:.1%} at {best[0]}; {rows[-1][3]:.0f} s"
    )
    model.save(str(Path(args.out) / "model"))
    env.close()
    eval_env.close()


def _flat(obs: Any) -> np.ndarray:
    return np.concatenate(
        [
            np.asarray(obs["observation"], np.float32),
            np.asarray(obs["achieved_goal"], np.float32),
            np.asarray(obs["desired_goal"], np.float32),
        ],
        axis=-1,
    )


def bc(args: argparse.Namespace) -> None:
    """Behaviour cloning: an MLP (2 x 256) regressing the expert's actions (MSE) on the
    observation, achieved and desired goals of a Minari dataset."""
    import minari
    import torch

    torch.manual_seed(args.seed)
    torch.set_num_threads(1)
    dataset = minari.load_dataset(args.dataset)
    xs, ys = [], []
    episodes = 0
    for episode in dataset.iterate_episodes():
        obs = episode.observations
        x = _flat({k: obs[k][:-1] for k in ("observation", "achieved_goal", "desired_goal")})
        xs.append(x)
        ys.append(np.asarray(episode.actions, np.float32))
        episodes += 1
    x_all = torch.tensor(np.concatenate(xs))
    y_all = torch.tensor(np.concatenate(ys))
    mean, std = x_all.mean(0), x_all.std(0) + 1e-6
    net = torch.nn.Sequential(
        torch.nn.Linear(x_all.shape[1], 256),
        torch.nn.ReLU(),
        torch.nn.Linear(256, 256),
        torch.nn.ReLU(),
        torch.nn.Linear(256, 4),
        torch.nn.Tanh(),
    )
    opt = torch.optim.Adam(net.parameters(), lr=args.lr)
    n = x_all.shape[0]
    gen = torch.Generator().manual_seed(args.seed)
    t0 = time.perf_counter()
    for epoch in range(args.epochs):
        order = torch.randperm(n, generator=gen)
        total = 0.0
        for start in range(0, n, args.batch):
            idx = order[start : start + args.batch]
            loss = torch.nn.functional.mse_loss(net((x_all[idx] - mean) / std), y_all[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * len(idx)
        if epoch % max(1, args.epochs // 5) == 0 or epoch == args.epochs - 1:
            print(f"epoch {epoch:4d}  loss {total / n:.5f}", flush=True)

    def policy(obs: Any) -> Any:
        with torch.no_grad():
            x = torch.tensor(_flat(obs))[None]
            return net((x - mean) / std)[0].numpy()

    env = make_env(args.env, args.scene, args.max_episode_steps, **start_kwargs(args))
    rate, ret = evaluate(policy, env, args.eval_episodes)
    env.close()
    _write_curve(Path(args.out), [(int(n), rate, ret, time.perf_counter() - t0)])
    print(
        f"{args.env} BC from {episodes} expert episodes ({n} steps): success {rate:.1%} "
        f"over {args.eval_episodes} episodes, mean return {ret:.2f}"
    )


def speed(args: argparse.Namespace) -> None:
    """Env steps per second with random actions under SB3: ``DummyVecEnv`` with one env
    and ``SubprocVecEnv`` with 2 workers (both timed in this process, same step count)."""
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    rows = []
    for name, n_envs, cls in (
        ("DummyVecEnv, 1 env", 1, DummyVecEnv),
        ("SubprocVecEnv, 2", 2, SubprocVecEnv),
    ):
        vec = make_vec_env(
            args.env,
            n_envs=n_envs,
            seed=args.seed,
            vec_env_cls=cls,
            env_kwargs={
                "scene": args.scene,
                **{k: v for k, v in start_kwargs(args).items() if v is not None},
            },
        )
        vec.reset()
        rng = np.random.default_rng(args.seed)
        for _ in range(50):  # warm-up
            vec.step(rng.uniform(-1, 1, (n_envs, 4)).astype(np.float32))
        t0 = time.perf_counter()
        steps = 0
        while steps < args.steps:
            vec.step(rng.uniform(-1, 1, (n_envs, 4)).astype(np.float32))
            steps += n_envs
        rate = steps / (time.perf_counter() - t0)
        vec.close()
        rows.append((name, rate))
    base = rows[0][1]
    print(f"{args.env} ({args.scene}), random actions, {args.steps} env steps each")
    print(f"{'vector env':22s} {'env steps/s':>12s} {'ratio':>6s}")
    for name, rate in rows:
        print(f"{name:22s} {rate:12.0f} {rate / base:6.2f}")


def plot(args: argparse.Namespace) -> None:
    """Success rate against env steps for each run folder's ``curve.csv``."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    for folder in args.runs:
        rows = list(csv.DictReader(open(Path(folder) / "curve.csv")))
        steps = [int(r["env_steps"]) for r in rows]
        rate = [100 * float(r["success_rate"]) for r in rows]
        ax.plot(steps, rate, marker="o", ms=3, label=Path(folder).name)
    ax.set_xlabel("env steps")
    ax.set_ylabel("evaluation success (%)")
    ax.set_ylim(-2, 102)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(args.title, fontsize=10)
    fig.tight_layout()
    Path(args.png).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.png, dpi=110)
    print(f"wrote {args.png}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name in ("sac", "bc", "speed"):
        p = sub.add_parser(name)
        p.add_argument("--env", default="ForkliftApproach-v0")
        p.add_argument("--scene", default="thesis")
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--start-radius", type=float, nargs=2, default=None, metavar=("MIN", "MAX"))
        p.add_argument("--start-yaw-spread", type=float, default=None, help="rad")
        p.add_argument("--start-bearing-spread", type=float, default=None, help="rad")
    s = sub.choices["sac"]
    s.add_argument("--steps", type=int, default=100_000)
    s.add_argument("--eval-every", type=int, default=5_000)
    s.add_argument("--eval-episodes", type=int, default=20)
    s.add_argument("--learning-starts", type=int, default=1_000)
    s.add_argument("--batch", type=int, default=256)
    s.add_argument("--width", type=int, default=128, help="units of the two hidden layers")
    s.add_argument("--train-freq", type=int, default=1, help="env steps per training round")
    s.add_argument("--gradient-steps", type=int, default=1, help="gradient steps per round")
    s.add_argument("--lr", type=float, default=1e-3)
    s.add_argument("--gamma", type=float, default=0.95)
    s.add_argument("--tau", type=float, default=0.05)
    s.add_argument("--her-goals", type=int, default=4, help="relabelled goals per transition")
    s.add_argument("--features", choices=("goal-frame", "flat"), default="goal-frame")
    s.add_argument("--reward", choices=("dense", "sparse"), default="sparse")
    s.add_argument(
        "--collision-reward",
        type=float,
        default=None,
        help="the env's collision_reward while training (default -1 / (1 - gamma))",
    )
    s.add_argument("--sde", action="store_true", help="state-dependent exploration (gSDE)")
    s.add_argument("--repeat", type=int, default=4, help="env steps each action is held")
    s.add_argument("--max-episode-steps", type=int, default=None)
    s.add_argument("--out", default="out/baseline/sac")
    b = sub.choices["bc"]
    b.add_argument("--dataset", required=True, help="Minari dataset id (forklift-env record)")
    b.add_argument("--epochs", type=int, default=60)
    b.add_argument("--batch", type=int, default=512)
    b.add_argument("--lr", type=float, default=1e-3)
    b.add_argument("--eval-episodes", type=int, default=50)
    b.add_argument("--max-episode-steps", type=int, default=None)
    b.add_argument("--out", default="out/baseline/bc")
    sp = sub.choices["speed"]
    sp.add_argument("--steps", type=int, default=4000)
    pl = sub.add_parser("plot")
    pl.add_argument("runs", nargs="+", help="run folders with curve.csv")
    pl.add_argument("--png", required=True)
    pl.add_argument("--title", default="SAC + HER, 100,000 env steps")
    return parser


def main(argv: list[str] | None = None) -> None:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "steps", 1) < 1 or not math.isfinite(getattr(args, "lr", 1.0)):
        parser.error("--steps must be >= 1")
    {"sac": sac, "bc": bc, "speed": speed, "plot": plot}[args.command](args)


if __name__ == "__main__":
    main()
