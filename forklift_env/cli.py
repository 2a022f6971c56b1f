"""The ``forklift-env`` command line: headless episodes, plans, grasps and scene pictures.

Exit codes: 0 success (delivered / plan found / grasps found / picture written), 1 the
task was not achieved (the JSON says why), 2 bad input (one line on stderr naming the
field or option), 130 interrupted by Ctrl-C (143 by SIGTERM), with no output file left.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import warnings
from collections.abc import Callable, Sequence
from typing import Any, NoReturn

from forklift_env.batch import DEFAULT_MAX_RETRIES
from forklift_env.limits import MAX_BATCH_EPISODES
from forklift_env.outputs import STDOUT, OutputError, check_writable, output_set
from forklift_env.scene import SceneError, builtin_scene_names, load_scene

EXIT_OK = 0
EXIT_NOT_ACHIEVED = 1
EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130
DEFAULT_SCENE = "thesis"
#: Longest error line printed (characters); longer messages are cut.
MAX_ERROR_CHARS = 300


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line, ``prog: error: message``, exit 2
    (argparse prints the usage first)."""

    def error(self, message: str) -> NoReturn:
        raise SystemExit(fail(self.prog, message))


def fail(prog: str, message: object) -> int:
    """Print ``prog: error: message`` as one line (cut to ``MAX_ERROR_CHARS``) on stderr;
    ``EXIT_BAD_INPUT``."""
    line = " ".join(str(message).split())
    if len(line) > MAX_ERROR_CHARS:
        line = line[: MAX_ERROR_CHARS - 3] + "..."
    print(f"{prog}: error: {line}", file=sys.stderr)
    return EXIT_BAD_INPUT


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="forklift-env",
        description="A pybullet forklift that picks up EPAL pallets: plan, synthesise grasps, "
        "run headless episodes.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    sub = parser.add_subparsers(dest="command", required=True)
    scene_help = (
        "scene file, built-in name (" + ", ".join(builtin_scene_names()) + ") or random:<seed>"
    )

    run = sub.add_parser("run", help="a headless episode driven by the planner agent")
    run.add_argument(
        "--scene", default=DEFAULT_SCENE, help=scene_help + f" (default {DEFAULT_SCENE})"
    )
    run.add_argument("--seed", type=int, default=0, help="episode seed (default 0)")
    run.add_argument("--json", help="write the result as JSON here")
    run.add_argument("--png", help="write a picture of the final state here")
    run.add_argument("--gif", help="write an animation of the episode here")

    plan = sub.add_parser("plan", help="grasps and the manipulation plan, without executing it")
    plan.add_argument("--scene", default=DEFAULT_SCENE, help=scene_help)
    plan.add_argument("--json", help="write grasps, curves tried, plan and timings as JSON here")
    plan.add_argument("--png", help="write a picture of the plan here")

    grasps = sub.add_parser("grasps", help="grasp synthesis alone (FFT C-space)")
    grasps.add_argument("--scene", default=DEFAULT_SCENE, help=scene_help)
    grasps.add_argument("--json", help="write the grasps as JSON here")
    grasps.add_argument("--png", help="write a picture of the grasps and grasp boundary here")

    render = sub.add_parser("render", help="a picture of a scene rendered headless in pybullet")
    render.add_argument("--scene", default=DEFAULT_SCENE, help=scene_help)
    render.add_argument("--png", required=True, help="write the picture here")
    render.add_argument("--camera", choices=["top", "chase"], default="top")

    batch = sub.add_parser(
        "batch",
        help="many planner-agent episodes with a progress bar and the success rate "
        "(forklift-env batch --help)",
        add_help=False,
    )
    del batch  # its arguments are parsed by _batch

    record = sub.add_parser(
        "record",
        help="expert episodes of a task as a Minari dataset (forklift-env record --help)",
        add_help=False,
    )
    del record  # its arguments are parsed by _record

    sub.add_parser("scenes", help="list the built-in scenes")
    models = sub.add_parser("models", help="list the truck models and pallet types")
    models.add_argument("--json", help="write them as JSON here ('-': standard output)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; library warnings are not shown, Ctrl-C exits 130 quietly."""
    # a terminated run unwinds like an interrupted one: half-written outputs are removed
    signal.signal(signal.SIGTERM, _terminate)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return _main(argv)
    except KeyboardInterrupt:
        print("forklift-env: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


def _main(argv: Sequence[str] | None) -> int:
    words = list(sys.argv[1:] if argv is None else argv)
    if words[:1] == ["batch"]:
        return _batch(words[1:])
    if words[:1] == ["record"]:
        return _record(words[1:])
    parser = build_parser()
    args = parser.parse_args(words)
    try:
        if args.command == "scenes":
            for name in builtin_scene_names():
                print(name)
            return EXIT_OK
        if args.command == "models":
            return _models(args.json)
        outputs = {
            opt: check_writable(getattr(args, opt, None), f"--{opt}")
            for opt in ("json", "png", "gif")
        }
        to_stdout = [f"--{opt}" for opt, path in outputs.items() if str(path) == STDOUT]
        if len(to_stdout) > 1:
            raise OutputError(f"{to_stdout[1]}: standard output is already {to_stdout[0]}")
        _QUIET[0] = bool(to_stdout)  # standard output carries the file, not the summary
        if getattr(args, "seed", 0) < 0:
            raise OutputError(f"--seed: must be >= 0, got {args.seed}")
        scene = load_scene(args.scene)
        with output_set():  # every output file, or none
            if args.command == "render":
                return _render(scene, outputs["png"], args.camera)
            if args.command == "grasps":
                return _grasps(scene, outputs["json"], outputs["png"])
            if args.command == "plan":
                return _plan(scene, outputs["json"], outputs["png"])
            return _run(args.scene, args.seed, outputs["json"], outputs["png"], outputs["gif"])
    except (SceneError, OutputError) as exc:
        return fail("forklift-env", exc)


def usable_cpus() -> int:
    """The CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _terminate(signum: int, frame: object) -> None:
    raise SystemExit(128 + signum)


#: Whether the summary is left out: an output goes to standard output.
_QUIET = [False]


def _print(result: dict[str, Any]) -> None:
    if not _QUIET[0]:
        print(json.dumps(result, indent=2, default=str))


def _models(json_path: str | None) -> int:
    """``forklift-env models``: a table, or ``{"trucks": [...], "pallets": [...]}``."""
    from forklift_env.models import models_to_dict
    from forklift_env.outputs import write_json

    data = models_to_dict()
    if json_path == "-":
        _print(data)
    elif json_path is not None:
        target = check_writable(json_path, "--json")
        assert target is not None
        write_json(target, data)
    else:
        for truck in data["trucks"]:
            print(f"truck   {truck['name']:<14} {truck['title']}")
        for pallet in data["pallets"]:
            print(f"pallet  {pallet['name']:<14} {pallet['title']}")
    return EXIT_OK


def _render(scene: Any, png: Any, camera: str) -> int:
    from forklift_env.outputs import write_png
    from forklift_env.world import World

    with World(scene) as world:
        image = world.render(camera=camera, width=960, height=720)
    write_png(png, image)
    if not _QUIET[0]:
        print(f"wrote {png}")
    return EXIT_OK


def _write(
    data: dict[str, Any], json_path: Any, png_path: Any, draw: Callable[[Any], object]
) -> None:
    """Write the JSON and the picture that were asked for."""
    from forklift_env.outputs import write_json

    if json_path is not None:
        write_json(json_path, data)
    if png_path is not None:
        draw(png_path)


def _grasps(scene: Any, json_path: Any, png_path: Any) -> int:
    from forklift_env.grasping import draw_grasps, grasps_to_dict, timed_grasp_synthesis

    result = timed_grasp_synthesis(scene)
    data = grasps_to_dict(result)
    _write(data, json_path, png_path, lambda path: draw_grasps(scene, result, path))
    _print(
        {
            "grasps": len(data["grasps"]),
            "best": data["grasps"][:1],
            "timings_s": data["timings_s"],
            "reason": data["reason"],
        }
    )
    return EXIT_OK if data["reason"] is None else EXIT_NOT_ACHIEVED


def _plan(scene: Any, json_path: Any, png_path: Any) -> int:
    from forklift_env.scene_planning import draw_plan, plan_scene, plan_to_dict

    plan = plan_scene(scene)
    data = plan_to_dict(plan)
    _write(data, json_path, png_path, lambda path: draw_plan(scene, plan, path))
    _print({k: data[k] for k in ("transit", "transfer", "timings_s", "reason")})
    return EXIT_OK if plan.found else EXIT_NOT_ACHIEVED


def _run(scene_source: Any, seed: int, json_path: Any, png_path: Any, gif_path: Any) -> int:
    from forklift_env.episode import run_episode

    result = run_episode(scene_source, seed, json_path, png_path, gif_path)
    _print(result)
    return EXIT_OK if result["delivered"] else EXIT_NOT_ACHIEVED


def _at_least(parser: argparse.ArgumentParser, args: argparse.Namespace, **least: int) -> None:
    """Refuse, naming the option, the first given integer option below its least value."""
    for name, low in least.items():
        value = getattr(args, name)
        if value is not None and value < low:
            parser.error(f"--{name.replace('_', '-')} must be >= {low}, got {value}")


def _engine_options(parser: argparse.ArgumentParser) -> None:
    """``--workers``, ``--ray [ADDRESS]`` and ``--max-retries`` of ``batch`` and ``record``."""
    parser.add_argument(
        "--workers",
        type=int,
        default=None,
        help="processes (default 1), or the CPUs of a local Ray instance (default 2)",
    )
    parser.add_argument(
        "--ray",
        nargs="?",
        const="",
        default=None,
        metavar="ADDRESS",
        help="run the episodes as Ray tasks: on the cluster at ADDRESS (or RAY_ADDRESS), "
        "else on a new local Ray instance (needs the ray extra)",
    )
    parser.add_argument(
        "--max-retries",
        type=int,
        default=DEFAULT_MAX_RETRIES,
        help="runs again of an episode whose worker died (default %(default)s)",
    )


def _batch(argv: Sequence[str]) -> int:
    """``forklift-env batch``: ``--scenes`` and/or ``--random N [--first K]`` (the scenes
    ``random:K`` .. ``random:K+N-1``), ``--seed``/``--repeat``, ``--workers``, ``--ray
    [ADDRESS]``, ``--max-retries``, ``--json OUT``; a progress bar, then the success rate.
    Exit 0 iff every episode delivered; 130 (or 128 + signal) if stopped early, after
    printing and writing what finished, marked partial."""
    parser = Parser(
        prog="forklift-env batch",
        description="Run planner-agent episodes and print the success rate.",
    )
    parser.add_argument("--scenes", nargs="*", default=[], help="scene files or built-in names")
    parser.add_argument("--random", type=int, default=0, help="number of random scenes")
    parser.add_argument("--first", type=int, default=0, help="seed of the first random scene")
    parser.add_argument(
        "--seed", type=int, default=0, help="env seed of each scene's first episode (default 0)"
    )
    parser.add_argument(
        "--repeat",
        type=int,
        default=1,
        help="episodes per scene, seeds SEED, SEED+1, ... (default 1)",
    )
    _engine_options(parser)
    parser.add_argument(
        "--json", help="write the batch (every result, retries, failures) as JSON here"
    )
    args = parser.parse_args(argv)
    _at_least(parser, args, random=0, first=0, seed=0, workers=1, repeat=1, max_retries=0)
    if not args.scenes and not args.random:
        parser.error("give --scenes and/or --random N")
    episodes = (len(args.scenes) + args.random) * args.repeat
    if episodes > MAX_BATCH_EPISODES:
        option = "--repeat" if len(args.scenes) + args.random <= MAX_BATCH_EPISODES else "--random"
        parser.error(
            f"{option}: {episodes} episodes, more than the {MAX_BATCH_EPISODES} one batch runs; "
            "split it into batches with --first"
        )
    if args.ray is None and args.workers is not None:
        args.workers = min(args.workers, usable_cpus())  # more processes only cost memory
    sources = list(args.scenes) + [f"random:{args.first + i}" for i in range(args.random)]
    from forklift_env.batch import LocalPool, episode_specs, report_lines, run_batch
    from forklift_env.distributed import RayEngine, RayUnavailable, ray_session

    try:
        check_writable(args.json, "--json")
        for source in args.scenes:
            load_scene(source)  # bad input fails before any episode runs
        specs = episode_specs(sources, seed=args.seed, repeat=args.repeat)
        if args.ray is None:
            report = run_batch(specs, LocalPool(args.workers or 1, args.max_retries))
        else:  # connected before the progress bar starts
            with ray_session(args.ray or None, args.workers or 2):
                engine = RayEngine(args.ray or None, args.workers or 2, args.max_retries)
                report = run_batch(specs, engine)
    except (SceneError, OutputError) as exc:
        return fail(parser.prog, exc)
    except RayUnavailable as exc:
        return fail(parser.prog, f"--ray: {exc}")
    from forklift_env.outputs import write_json

    for line in report_lines(report):
        print(line)
    if args.json:
        write_json(args.json, report.to_dict())
    if report.stop_status is not None:
        return report.stop_status
    delivered = all(r["delivered"] for r in report.results)
    return EXIT_OK if delivered and report.complete and not report.failed else EXIT_NOT_ACHIEVED


def _version() -> str:
    from forklift_env import __version__

    return __version__


def record_parser() -> argparse.ArgumentParser:
    """The arguments of ``forklift-env record``."""
    parser = Parser(
        prog="forklift-env record",
        description="Record expert episodes (PlannerAgent.for_env) of a task as a Minari "
        "dataset (needs the datasets extra: pip install 'forklift-env[datasets]').",
    )
    parser.add_argument("--env", required=True, help="task id, e.g. ForkliftPick-v0")
    where = parser.add_mutually_exclusive_group(required=True)
    where.add_argument(
        "--scene", help="every episode on this scene (file, built-in, random:<seed>)"
    )
    where.add_argument("--random", type=int, help="cycle through N random scenes")
    parser.add_argument("--first", type=int, default=0, help="seed of the first random scene")
    parser.add_argument("--episodes", type=int, required=True, help="number of episodes")
    parser.add_argument("--dataset-id", required=True, help="e.g. forklift/pick-expert-v0")
    parser.add_argument("--seed", type=int, default=0, help="reset seed of episode 0 (default 0)")
    _engine_options(parser)
    return parser


def _record_on(args: argparse.Namespace, scenes: list[str]) -> tuple[Any, list[Any]]:
    """``record_dataset`` in this process, on a local pool (``--workers``) or on Ray; the
    episodes are the same whichever runs them, and the dataset is written once, whole."""
    from forklift_env.batch import LocalPool
    from forklift_env.distributed import RayEngine, ray_session, record_runner, run_record
    from forklift_env.record import record_dataset

    def record(run: Any) -> tuple[Any, list[Any]]:
        return record_dataset(args.env, scenes, args.episodes, args.dataset_id, args.seed, run)

    if args.ray is not None:
        with ray_session(args.ray or None, args.workers or 2):
            engine = RayEngine(args.ray or None, args.workers or 2, args.max_retries, run_record)
            return record(record_runner(engine))
    if (args.workers or 1) > 1:
        return record(record_runner(LocalPool(args.workers, args.max_retries, run_record)))
    return record(None)


def _record(argv: Sequence[str]) -> int:
    """``forklift-env record``: episodes of ``record_episode``, written by ``write_dataset``
    (``forklift_env.record``). Exit 0 iff every episode succeeded."""
    parser = record_parser()
    args = parser.parse_args(argv)
    _at_least(parser, args, random=1, first=0, seed=0, episodes=1, workers=1, max_retries=0)
    try:
        import minari  # noqa: F401
    except ImportError:
        print(
            f"{parser.prog}: error: Minari is not installed: pip install 'forklift-env[datasets]'",
            file=sys.stderr,
        )
        return EXIT_BAD_INPUT
    from forklift_env.distributed import RayUnavailable
    from forklift_env.record import RecordError

    if args.scene is not None:
        scenes = [args.scene]
    else:
        scenes = [f"random:{args.first + i}" for i in range(args.random)]
    try:
        for source in scenes:
            load_scene(source)  # bad input fails before any episode runs
        path, records = _record_on(args, scenes)
    except (SceneError, RecordError) as exc:
        print(f"{parser.prog}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except RayUnavailable as exc:
        print(f"{parser.prog}: error: --ray: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    for r in records:
        if not r.success:
            print(
                f"not successful: episode {r.index} ({r.scene}, seed {r.seed}): {r.failure or 'expert episode failed'}"
            )
    ok = sum(r.success for r in records)
    steps = sum(r.steps for r in records)
    print(
        f"wrote {args.dataset_id} to {path}: {len(records)} episodes, {steps} steps, success {ok}/{len(records)}"
    )
    return EXIT_OK if ok == len(records) else EXIT_NOT_ACHIEVED


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
