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

Evaluation: ``--eval-episodes`` episodes with deterministic actions from reset seeds
100000, 100001, ... (starts the training never drew), success = ``info["is_success"]`` on
the last step. Each run writes ``curve.csv`` (env steps, success rate, mean return,
seconds) and prints a table; the seeds make a run repeatable on one machine.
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


def make_env(env_id: str, scene: str | None, max_steps: int | None = None) -> gym.Env[Any, Any]:
    kwargs: dict[str, Any] = {"scene": scene}
    if max_steps is not None:
        kwargs["max_episode_steps"] = max_steps
    return gym.make(env_id, **kwargs)


def evaluate(policy: Any, env: gym.Env[Any, Any], episodes: int) -> tuple[float, float]:
    """(success rate, mean return) of ``policy(obs) -> action`` over ``episodes`` episodes
    from the evaluation seeds."""
    wins, returns = 0, []
    for i in range(episodes):
        obs, _ = env.reset(seed=EVAL_SEED + i)
        total = 0.0
        while True:
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            total += float(reward)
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


def sac(args: argparse.Namespace) -> None:
    """SAC with hindsight experience replay (future strategy, 4 goals per transition)."""
    import torch
    from stable_baselines3 import SAC, HerReplayBuffer
    from stable_baselines3.common.callbacks import BaseCallback

    from forklift_env.tasks import PREVIOUS_GOAL_KEY, PREVIOUS_STAGE_KEY, STAGE_KEY

    class LeanInfoHer(HerReplayBuffer):
        """HER that keeps (and copies for relabelling) only the info keys the reward
        reads: the collision and the dense reward's shaping terms."""

        KEYS = ("collision", PREVIOUS_GOAL_KEY, STAGE_KEY, PREVIOUS_STAGE_KEY)

        def add(
            self, obs: Any, next_obs: Any, action: Any, reward: Any, done: Any, infos: Any
        ) -> None:
            lean = [{k: i[k] for k in self.KEYS if k in i} for i in infos]
            for full, small in zip(infos, lean, strict=True):
                if "TimeLimit.truncated" in full:
                    small["TimeLimit.truncated"] = full["TimeLimit.truncated"]
            super().add(obs, next_obs, action, reward, done, lean)

    torch.set_num_threads(1)
    env = make_env(args.env, args.scene, args.max_episode_steps)
    eval_env = make_env(args.env, args.scene, args.max_episode_steps)
    model = SAC(
        "MultiInputPolicy",
        env,
        replay_buffer_class=LeanInfoHer,
        # the dense reward's shaping reads each step's info (previous achieved goal)
        replay_buffer_kwargs={
            "n_sampled_goal": 4,
            "goal_selection_strategy": "future",
            "copy_info_dict": True,
        },
        learning_rate=args.lr,
        buffer_size=min(1_000_000, args.steps),
        learning_starts=min(args.learning_starts, max(1, args.steps // 2)),
        train_freq=args.train_freq,
        gradient_steps=1,
        batch_size=args.batch,
        gamma=args.gamma,
        tau=0.05,
        policy_kwargs={"net_arch": [args.width, args.width]},
        seed=args.seed,
        verbose=0,
        device="cpu",
    )
    rows: list[tuple[int, float, float, float]] = []
    t0 = time.perf_counter()

    def policy(obs: Any) -> Any:
        return model.predict(obs, deterministic=True)[0]

    class Evaluate(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps % args.eval_every == 0:
                rate, ret = evaluate(policy, eval_env, args.eval_episodes)
                rows.append((self.num_timesteps, rate, ret, time.perf_counter() - t0))
                print(
                    f"{self.num_timesteps:8d} steps  success {rate:6.1%}  return {ret:9.2f}  "
                    f"{time.perf_counter() - t0:7.0f} s",
                    flush=True,
                )
                _write_curve(Path(args.out), rows)
            return True

    model.learn(total_timesteps=args.steps, callback=Evaluate())
    if not rows or rows[-1][0] != args.steps:
        rate, ret = evaluate(policy, eval_env, args.eval_episodes)
        rows.append((args.steps, rate, ret, time.perf_counter() - t0))
        _write_curve(Path(args.out), rows)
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

    env = make_env(args.env, args.scene, args.max_episode_steps)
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
            env_kwargs={"scene": args.scene},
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
    s = sub.choices["sac"]
    s.add_argument("--steps", type=int, default=100_000)
    s.add_argument("--eval-every", type=int, default=5_000)
    s.add_argument("--eval-episodes", type=int, default=20)
    s.add_argument("--learning-starts", type=int, default=1_000)
    s.add_argument("--batch", type=int, default=128)
    s.add_argument("--width", type=int, default=128, help="units of the two hidden layers")
    s.add_argument("--train-freq", type=int, default=4, help="env steps per gradient step")
    s.add_argument("--lr", type=float, default=1e-3)
    s.add_argument("--gamma", type=float, default=0.95)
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
