"""Train PPO (RLlib) on a task of the forklift family with several env runners.

    pip install -e '.[rllib]'        # ray[rllib] and torch==2.13.0 (CPU)
    python scripts/train_rllib.py --env ForkliftPallet-v0 --scene thesis \
        --env-runners 2 --iterations 20

Every forklift id of gymnasium's registry is registered with Ray's env registry under the
same id (``forklift_env.distributed.register_envs``), so the env runners — Ray actors, on
this machine or on the nodes of a cluster (``--ray ADDRESS``, or ``RAY_ADDRESS``) — build
their own envs from the id and ``env_config`` (the scene *source*, never pybullet state).
Without an address a local Ray instance starts with one CPU per env runner.

Prints one line per training iteration (env steps sampled so far, episodes, mean return
of the episodes that ended, mean episode length) and, with ``--checkpoint DIR``, saves the
trained algorithm there. Exit status 0 when every iteration sampled env steps.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from forklift_env.distributed import (  # noqa: E402
    RayUnavailable,
    connect,
    forklift_env_ids,
    import_ray,
    register_envs,
)


def build_config(args: argparse.Namespace) -> Any:
    """The PPO configuration: ``args.env_runners`` remote env runners of one env each, a
    small MLP, batches of ``args.train_batch`` env steps, seeded by ``args.seed``."""
    from ray.rllib.algorithms.ppo import PPOConfig

    env_config: dict[str, Any] = {"scene": args.scene, "max_episode_steps": args.max_episode_steps}
    return (
        PPOConfig()
        .environment(args.env, env_config=env_config)
        .framework("torch")
        .env_runners(
            num_env_runners=args.env_runners,
            num_envs_per_env_runner=1,
            rollout_fragment_length="auto",
            # wait for every runner's samples: RLlib's default drops those that take more
            # than 60 s, so that a loaded machine would train on other samples
            sample_timeout_s=None,
        )
        .learners(num_learners=0)
        .training(
            train_batch_size_per_learner=args.train_batch,
            minibatch_size=max(16, args.train_batch // 4),
            num_epochs=args.epochs,
            lr=3e-4,
            gamma=0.99,
        )
        .rl_module(model_config={"fcnet_hiddens": [64, 64]})
        .debugging(seed=args.seed)
    )


def _metric(result: dict[str, Any], *keys: str) -> float:
    """``result[keys[0]][keys[1]]...`` as a float, NaN where RLlib reported nothing yet."""
    value: Any = result
    for key in keys:
        if not isinstance(value, dict) or key not in value:
            return math.nan
        value = value[key]
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def main(argv: list[str] | None = None) -> int:
    ids = forklift_env_ids()
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="ForkliftPallet-v0", choices=ids, help="task id")
    parser.add_argument("--scene", default="thesis", help="scene source given to every env")
    parser.add_argument("--env-runners", type=int, default=2, help="remote env runners")
    parser.add_argument("--iterations", type=int, default=20, help="training iterations")
    parser.add_argument("--train-batch", type=int, default=4000, help="env steps per iteration")
    parser.add_argument("--epochs", type=int, default=10, help="SGD epochs per iteration")
    parser.add_argument("--max-episode-steps", type=int, default=1000, help="time limit")
    parser.add_argument("--seed", type=int, default=0, help="seed of RLlib and the envs")
    parser.add_argument("--ray", default=None, metavar="ADDRESS", help="a Ray cluster to join")
    parser.add_argument("--checkpoint", help="save the trained algorithm in this folder")
    args = parser.parse_args(argv)
    if min(args.env_runners, args.iterations, args.train_batch, args.epochs) < 1:
        parser.error("--env-runners, --iterations, --train-batch and --epochs must be >= 1")
    try:
        import_ray()
        import ray.rllib  # noqa: F401
    except (RayUnavailable, ImportError):
        print(
            "train_rllib: error: needs ray[rllib]: pip install 'forklift-env[rllib]'",
            file=sys.stderr,
        )
        return 2
    import ray

    started = connect(args.ray, num_cpus=args.env_runners)
    try:
        registered = register_envs()
        print(f"registered with Ray: {', '.join(registered)}")
        algo = build_config(args).build_algo()
        sampled_every_iteration = True
        previous = 0.0
        print(f"{'iter':>4} {'env steps':>10} {'episodes':>8} {'return mean':>12} {'length':>7}")
        for i in range(1, args.iterations + 1):
            result = algo.train()
            steps = _metric(result, "num_env_steps_sampled_lifetime")
            episodes = _metric(result, "env_runners", "num_episodes_lifetime")
            ret = _metric(result, "env_runners", "episode_return_mean")
            length = _metric(result, "env_runners", "episode_len_mean")
            print(f"{i:>4} {steps:>10.0f} {episodes:>8.0f} {ret:>12.2f} {length:>7.1f}")
            sampled_every_iteration &= steps > previous
            previous = steps
        if args.checkpoint:
            print(f"saved {algo.save_to_path(str(Path(args.checkpoint).resolve()))}")
        algo.stop()
    finally:
        if started:
            ray.shutdown()
    return 0 if sampled_every_iteration else 1


if __name__ == "__main__":
    raise SystemExit(main())
