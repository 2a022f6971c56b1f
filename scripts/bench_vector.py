"""Benchmark of vector envs: env-steps/s of one env, gymnasium's AsyncVectorEnv and
``forklift_env.vector.BatchedVectorEnv``, timed side by side in one run.

    python scripts/bench_vector.py [--scene thesis] [--steps 3000] [--envs 8,16,32] [--repeat 3]

Rows (random actions, seeded; the same total number of env steps for every row):

* ``one env``: ``gym.make`` and a plain ``step`` loop in this process (the anchor);
* ``AsyncVectorEnv, W workers``: gymnasium's, one env per worker process;
* ``BatchedVectorEnv, W worker processes x E envs``: blocks of envs stepped per message,
  the caller waiting (``in_caller=False``); ``BatchedVectorEnv, the caller + W-1 worker
  processes x E envs``: the caller steps the first block itself while the worker
  processes step theirs (``in_caller=True``, the default). One row per total in
  ``--envs``, value of ``--in-caller`` and polling time in ``--spin-ms``;
* a worker's block of the largest E envs stepped in this process (what the workers do
  without the messages and the waits between them; its CPU in the main-process column),
  and a line after the table: how many env steps per block step took the env's own Python
  path instead of the block's compiled runs of free steps (``FreeRuns.own_steps``,
  ``FreeRuns.fallbacks``).

``--pairs N`` adds a table of N alternating pairs of windows of one env and the default
vector env held side by side (``paired``): on a shared machine whose speed changes from
minute to minute, the ratio within a pair is steadier than that of rows timed apart
(``--only-pairs``: that table only).

Wall time (the point is parallelism); the CPU time of the main process and of the worker
processes per env-step says where it goes, and env-steps per CPU-second (all processes
together) what the vector env costs against one env whatever else runs on the machine: two
workers on two free cores make at most twice that ratio, minus the rounds' waits. Each row
is timed ``--repeat`` times, interleaved, each time after ``--warmup`` env steps stepped untimed; the best is printed with its ratio to the one-env anchor of the same run, and the load
average when the run started and ended.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium.vector.utils import batch_space

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import forklift_env  # noqa: E402,F401  (registers the ids)
from forklift_env.vector import SPIN_S, BatchedVectorEnv  # noqa: E402

ENV_ID = "ForkliftPallet-v0"


#: A row's (env-steps/s, parent CPU us per env-step, workers' CPU us per env-step).
Row = tuple[float, float, float]

#: Of the block's last timed run: (block steps, env steps by the env's own Python path,
#: of them steps of an env in a run of free steps that the compiled step handed back).
block_paths: list[tuple[int, int, int]] = []


def one_env(scene: str, steps: int, warmup: int) -> Row:
    env = gym.make(ENV_ID, scene=scene)
    env.action_space.seed(0)
    env.reset(seed=0)
    actions = [env.action_space.sample() for _ in range(warmup + steps)]
    for a in actions[:warmup]:  # untimed
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    actions = actions[warmup:]
    cpu0, t0 = time.process_time(), time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    elapsed = time.perf_counter() - t0
    cpu = (time.process_time() - cpu0) / steps * 1e6
    env.close()
    return steps / elapsed, cpu, 0.0


def cpu_s(pid: int) -> float:
    """CPU time (s) process ``pid`` has used (Linux ``/proc``; nan elsewhere)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def vector(make: Callable[[], gym.vector.VectorEnv], steps: int, warmup: int) -> Row:
    """(env-steps/s, parent CPU per env-step in us, workers' CPU per env-step in us)."""
    envs = make()
    envs.action_space.seed(0)
    envs.reset(seed=0)
    n = envs.num_envs
    actions = [envs.action_space.sample() for _ in range(max(1, steps // n))]
    for _ in range(max(1, warmup // n)):  # untimed: the first steps of every env
        envs.step(envs.action_space.sample())
    pids = [p.pid for p in getattr(envs, "_procs", getattr(envs, "processes", []))]
    workers0 = sum(cpu_s(p) for p in pids)
    parent0, t0 = time.process_time(), time.perf_counter()
    for a in actions:
        envs.step(a)
    elapsed = time.perf_counter() - t0
    env_steps = len(actions) * n
    parent = (time.process_time() - parent0) / env_steps * 1e6
    workers = (sum(cpu_s(p) for p in pids) - workers0) / env_steps * 1e6
    envs.close()
    return env_steps / elapsed, parent, workers


def block_here(scene: str, steps: int, envs: int, warmup: int) -> Row:
    """A worker's block of ``envs`` envs (``forklift_env.vector._Block``) stepped in this
    process: the workers' stepping and batching without messages or waits."""
    from forklift_env.vector import _Block

    block = _Block([gym.make(ENV_ID, scene=scene) for _ in range(envs)])
    block.reset(list(range(envs)), None)
    space = batch_space(block.envs[0].action_space, envs)
    space.seed(0)
    actions = [space.sample() for _ in range(max(1, steps // envs))]
    for _ in range(max(1, warmup // envs)):  # untimed, as in ``vector``
        block.step(space.sample())
    runs = block.runs
    own0, fell0 = (runs.own_steps, runs.fallbacks) if runs is not None else (0, 0)
    cpu0, t0 = time.process_time(), time.perf_counter()
    for a in actions:
        block.step(a)
    elapsed = time.perf_counter() - t0
    env_steps = len(actions) * envs
    cpu = (time.process_time() - cpu0) / env_steps * 1e6
    if runs is not None:
        block_paths[:] = [(len(actions), runs.own_steps - own0, runs.fallbacks - fell0)]
    for env in block.envs:
        env.close()
    return env_steps / elapsed, cpu, 0.0


def paired(scene: str, steps: int, envs: int, workers: int, warmup: int, pairs: int) -> None:
    """One env and the default ``BatchedVectorEnv`` (the caller + ``workers - 1`` worker
    processes, ``envs`` envs) held side by side in this process and timed in alternating
    windows of ``steps`` env steps each (one env first, then the vector env, then the other
    way round): the machine's speed, which changes from minute to minute on a shared host,
    is nearly the same within a pair, so the ratios of the pairs say what the vector env
    gains better than rows timed minutes apart. Prints a table of the rates and the
    ratios' quartiles."""
    env = gym.make(ENV_ID, scene=scene)
    env.action_space.seed(1)
    env.reset(seed=1)
    vec = BatchedVectorEnv(ENV_ID, num_envs=envs, workers=workers, scene=scene)
    vec.action_space.seed(1)
    vec.reset(seed=1)
    rounds = max(1, steps // envs)

    def one(count: int) -> float:
        acts = [env.action_space.sample() for _ in range(count)]
        t0 = time.perf_counter()
        for a in acts:
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset()
        return count / (time.perf_counter() - t0)

    def batched(count: int) -> float:
        acts = [vec.action_space.sample() for _ in range(count)]
        t0 = time.perf_counter()
        for a in acts:
            vec.step(a)
        return count * envs / (time.perf_counter() - t0)

    one(warmup)  # untimed, as the rows above
    batched(max(1, warmup // envs))
    rates = []
    for k in range(pairs):
        if k % 2 == 0:
            a = one(steps)
            b = batched(rounds)
        else:
            b = batched(rounds)
            a = one(steps)
        rates.append((a, b))
    vec.close()
    env.close()
    one_rates, vec_rates = (np.array(r) for r in zip(*rates, strict=True))
    ratios = vec_rates / one_rates
    q1, median, q3 = np.percentile(ratios, [25, 50, 75])
    print(
        f"\n# {pairs} pairs of windows of {steps:,} env steps: one env, then BatchedVectorEnv "
        f"(the caller + {workers - 1} worker process{'es' if workers != 2 else ''} x "
        f"{envs // workers} envs, its defaults), alternating which goes first"
    )
    print(
        "| one env, median env-steps/s | vector env, median env-steps/s "
        "| ratio, median of the pairs | lower quartile | upper quartile | lowest | highest |"
    )
    print("|---|---|---|---|---|---|---|")
    print(
        f"| {np.median(one_rates):,.0f} | {np.median(vec_rates):,.0f} | {median:.2f}x "
        f"| {q1:.2f}x | {q3:.2f}x | {ratios.min():.2f}x | {ratios.max():.2f}x |"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="thesis")
    ap.add_argument("--steps", type=int, default=3000, help="env steps per row")
    ap.add_argument(
        "--envs", default="8,16,32", help="total envs of the batched rows, comma-separated"
    )
    ap.add_argument(
        "--warmup",
        type=int,
        default=None,
        help="env steps of every row stepped untimed before it is timed (default: --steps): "
        "the first steps of each env (the env checker's, the first contact queries) cost "
        "more than the rest, and a vector env of many envs would spend its whole run on them",
    )
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument(
        "--spin-ms",
        default=f"0,{1e3 * SPIN_S:g}",
        help="how long the workers poll for the next message (ms), comma-separated "
        f"(the default of BatchedVectorEnv on free cores: {1e3 * SPIN_S:g})",
    )
    ap.add_argument(
        "--in-caller",
        default="0,1",
        help="1: the caller steps the first block itself (workers - 1 processes); "
        "comma-separated, a row per value",
    )
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument(
        "--pairs",
        type=int,
        default=0,
        help="then time one env and the default vector env of the largest --envs in this "
        "many alternating pairs of windows (a table of the ratios' quartiles)",
    )
    ap.add_argument(
        "--only-pairs", action="store_true", help="the pairs only (no rows, no --repeat)"
    )
    args = ap.parse_args()
    w = args.workers
    warmup = args.steps if args.warmup is None else args.warmup
    rows: dict[str, Callable[[], Row]] = {
        "one env": lambda: one_env(args.scene, args.steps, warmup),
        f"AsyncVectorEnv, {w} workers": lambda: vector(
            lambda: gym.make_vec(ENV_ID, num_envs=w, vectorization_mode="async", scene=args.scene),
            args.steps,
            warmup,
        ),
    }

    def batched(e: int, spin_s: float, in_caller: bool) -> Callable[[], Row]:
        return lambda: vector(
            lambda: BatchedVectorEnv(
                ENV_ID,
                num_envs=e,
                workers=w,
                spin_s=spin_s,
                in_caller=in_caller,
                scene=args.scene,
            ),
            args.steps,
            warmup,
        )

    totals = [int(v) for v in args.envs.split(",")]
    spins = [float(v) for v in args.spin_ms.split(",")]
    callers = [bool(int(v)) for v in args.in_caller.split(",")]
    for e in totals:
        for in_caller in callers:
            for spin in spins:
                who = f"the caller + {w - 1} worker process" if in_caller else f"{w} worker process"
                who += "es" if (w - 1 if in_caller else w) != 1 else ""
                name = f"BatchedVectorEnv, {who} x {e // w} envs"
                name += f", polling {spin:g} ms"
                rows[name] = batched(e, 1e-3 * spin, in_caller)
    largest = max(totals) // w
    rows[f"a worker's block of {largest} envs stepped in this process, no messages"] = lambda: (
        block_here(args.scene, args.steps, largest, warmup)
    )
    print(
        f"# {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"gymnasium {gym.__version__}, load average at start {os.getloadavg()[0]:.2f}; "
        f"scene {args.scene}, random actions"
        + ("" if args.only_pairs else f", best of {args.repeat}")
    )
    if args.only_pairs:
        paired(args.scene, args.steps, max(totals), w, warmup, max(1, args.pairs))
        print(f"# load average at the end {os.getloadavg()[0]:.2f}")
        return
    best: dict[str, Row] = {name: (0.0, 0.0, 0.0) for name in rows}
    for _ in range(args.repeat):
        for name, run in rows.items():
            best[name] = max(best[name], run())
    anchor = best["one env"][0]
    per_cpu = 1e6 / (best["one env"][1] + best["one env"][2])
    print(
        "| vector env | env-steps/s | ratio to one env "
        "| main process CPU per env-step | workers' CPU per env-step "
        "| env-steps per CPU-second | ratio to one env |"
    )
    print("|---|---|---|---|---|---|---|")
    for name, (rate, parent, workers) in best.items():
        cpu_rate = 1e6 / (parent + workers)
        print(
            f"| {name} | {rate:,.0f} | {rate / anchor:.2f}x | {parent:.1f} us | {workers:.1f} us "
            f"| {cpu_rate:,.0f} | {cpu_rate / per_cpu:.2f}x |"
        )
    for rounds, own, fell in block_paths:
        print(
            f"# the block of {largest} envs, its last timed run: {own / rounds:.2f} env steps "
            f"per block step by the env's own (Python) path, {fell / rounds:.2f} of them "
            "handed back by the compiled step of a run of free steps"
        )
    if args.pairs > 0:
        paired(args.scene, args.steps, max(totals), w, warmup, args.pairs)
    print(f"# load average at the end {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    np.set_printoptions(precision=3)
    main()
