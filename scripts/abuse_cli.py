"""Hostile input against the command line: each case runs ``forklift-env`` in a child
process under a time-out and a memory limit and is judged by what it must do.

Every case either must be refused (exit 2, exactly one line on stderr naming the field or
option, no traceback) or must run (exit 0 or 1, no traceback); in both, no file the user
had may be replaced and the run must stay within 60 s and 2 GB of peak resident memory.
Prints one table row per case and a summary; exits 1 if any case fails.

    python scripts/abuse_cli.py            # every case (a few minutes on 2 cores)
    python scripts/abuse_cli.py --quick    # the refusals only (seconds)
    python scripts/abuse_cli.py --memory   # peak memory of `plan` against floor cells
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent
TIME_LIMIT_S = 60.0
MEMORY_LIMIT_BYTES = 2 << 30
#: Address-space limit of each child: above the 2 GB judged, so an overrun is measured
#: rather than hidden, and below what would hurt the machine.
ADDRESS_SPACE_LIMIT_BYTES = 3 << 30

THESIS = yaml.safe_load((ROOT / "forklift_env" / "scenes" / "thesis.yaml").read_text())


@dataclass
class Case:
    name: str
    args: list[str]
    refuse: bool  # True: exit 2 with one line; False: a normal run (exit 0 or 1)
    names: str = ""  # the field or option a refusal must name
    guarded: list[Path] = field(default_factory=list)  # files that must stay as they were
    check: Callable[[], str] | None = None  # extra check: "" when fine, else what is wrong
    signal_after_s: float | None = None  # send SIGTERM (or SIGINT) this long after start
    signal_number: int = signal.SIGTERM
    expect_code: int | None = None


@dataclass
class Outcome:
    code: int
    seconds: float
    peak_bytes: int
    stderr: str
    stdout: str


def run(case: Case) -> Outcome:
    """Run ``case`` in a child process with the limits; its exit code, time and peak RSS."""

    def limits() -> None:
        import resource

        resource.setrlimit(
            resource.RLIMIT_AS, (ADDRESS_SPACE_LIMIT_BYTES, ADDRESS_SPACE_LIMIT_BYTES)
        )

    env = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONWARNINGS="default")
    t0 = time.perf_counter()
    with (
        tempfile.TemporaryFile() as out,
        tempfile.TemporaryFile() as err,
    ):
        proc = subprocess.Popen(
            [sys.executable, "-m", "forklift_env.cli", *case.args],
            cwd=ROOT,
            env=env,
            stdout=out,
            stderr=err,
            stdin=subprocess.DEVNULL,
            preexec_fn=limits,
        )
        deadline = t0 + TIME_LIMIT_S + 5.0
        signalled = False
        while True:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            now = time.perf_counter()
            if case.signal_after_s is not None and not signalled and now - t0 > case.signal_after_s:
                proc.send_signal(case.signal_number)
                signalled = True
            if now > deadline:
                proc.kill()
            time.sleep(0.02)
        seconds = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        return Outcome(
            proc.returncode,
            seconds,
            usage.ru_maxrss * 1024,
            err.read().decode(errors="replace"),
            out.read().decode(errors="replace"),
        )


def judge(case: Case, outcome: Outcome, before: dict[Path, bytes | None]) -> list[str]:
    """What is wrong with ``outcome`` (empty: the case passed)."""
    problems = []
    lines = [line for line in outcome.stderr.splitlines() if line.strip()]
    if "Traceback" in outcome.stderr:
        problems.append("traceback")
    if outcome.seconds > TIME_LIMIT_S:
        problems.append(f"{outcome.seconds:.0f} s")
    if outcome.peak_bytes > MEMORY_LIMIT_BYTES:
        problems.append(f"{outcome.peak_bytes / 2**30:.1f} GB")
    if case.expect_code is not None:
        if outcome.code != case.expect_code:
            problems.append(f"exit {outcome.code}, expected {case.expect_code}")
    elif case.refuse:
        if outcome.code != 2:
            problems.append(f"exit {outcome.code}, expected 2")
        if len(lines) != 1:
            problems.append(f"{len(lines)} stderr lines")
        elif case.names and case.names not in lines[0]:
            problems.append(f"does not name {case.names}")
    elif outcome.code not in (0, 1):
        problems.append(f"exit {outcome.code}")
    for path, content in before.items():
        if _content(path) != content:
            problems.append(f"{path.name} changed")
    if case.check is not None:
        problem = case.check()
        if problem:
            problems.append(problem)
    return problems


def _content(path: Path) -> bytes | None:
    try:
        return path.read_bytes() if path.is_file() else None
    except OSError:
        return None


def scene_file(folder: Path, name: str, text: str) -> Path:
    path = folder / name
    path.write_text(text)
    return path


def thesis_with(**changes: object) -> dict[str, object]:
    raw = yaml.safe_load(yaml.safe_dump(THESIS))
    for key, value in changes.items():
        node = raw
        parts = key.split("__")
        for part in parts[:-1]:
            node = node[int(part)] if part.isdigit() else node[part]
        last = parts[-1]
        node[int(last) if last.isdigit() else last] = value
    return raw


def cases(folder: Path, quick: bool) -> list[Case]:
    d = folder
    out: list[Case] = []

    def bad(name: str, text: str, field_name: str, command: str = "plan") -> None:
        out.append(
            Case(
                name,
                [command, "--scene", str(scene_file(d, name + ".yaml", text))],
                True,
                field_name,
            )
        )

    def bad_raw(name: str, raw: object, field_name: str) -> None:
        bad(name, yaml.safe_dump(raw), field_name)

    def text_with(placeholder: str, **changes: object) -> str:
        return yaml.safe_dump(thesis_with(**changes)).replace("PLACEHOLDER", placeholder)

    thesis_text = yaml.safe_dump(THESIS)
    laughs = "\n".join(
        ["a0: &a0 [lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
        + [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 9) + "]" for i in range(1, 9)]
    )
    bad(
        "alias_bomb_name",
        laughs + "\nname: *a8\n" + thesis_text.replace("name: thesis\n", ""),
        "scene",
    )
    no_bounds = {k: v for k, v in THESIS.items() if k != "bounds"}
    bad("alias_bomb_bounds", laughs + "\n" + yaml.safe_dump(no_bounds) + "bounds: *a8\n", "scene")
    bad("nested_3000", "name: [" * 1 + "[" * 3000 + "]" * 3001 + "\n", "scene")
    bad("duplicate_key", thesis_text + "bounds: [0, 0, 1, 1]\n", "duplicate key")
    bad("sexagesimal_yaw", text_with("1:30", task__goal=[6.0, 2.5, "PLACEHOLDER"]), "task.goal[2]")
    bad("yes_for_bool", text_with("yes", pallets__0__movable="PLACEHOLDER"), "pallets[0].movable")
    bad(
        "octal_like_levels",
        text_with(
            "0o",
            obstacles=[
                {"kind": "rack", "center": [0, -9], "size": [4, 1, 3], "levels": "PLACEHOLDER"}
            ],
        ),
        "obstacles[0].levels",
    )
    bad_raw("huge_int", thesis_with(bounds=[-(10**400), -12, 12, 12]), "bounds[0]")
    bad("int_3000_digits", text_with("9" * 3000, bounds=["PLACEHOLDER", -12, 12, 12]), "bounds[0]")
    bad("int_5000_digits", text_with("9" * 5000, bounds=["PLACEHOLDER", -12, 12, 12]), "scene")
    bad_raw(
        "box_1e308_high",
        thesis_with(obstacles=[{"kind": "box", "center": [0, -9], "size": [1, 1, 1e308]}]),
        "obstacles[0].size[2]",
    )
    bad_raw(
        "kind_list", thesis_with(obstacles=[{"kind": [], "center": [0, 0]}]), "obstacles[0].kind"
    )
    bad_raw(
        "kind_mapping",
        thesis_with(obstacles=[{"kind": {"a": 1}, "center": [0, 0]}]),
        "obstacles[0].kind",
    )
    bad_raw("resolution_0.002", thesis_with(resolution=0.002), "resolution")
    bad_raw("resolution_0.005", thesis_with(resolution=0.005), "resolution")
    bad_raw("resolution_0", thesis_with(resolution=0), "resolution")
    bad_raw("resolution_1e-300", thesis_with(resolution=1e-300), "resolution")
    many = [
        {"kind": "column", "center": [-11.5 + 0.5 * (i % 40), 11.5], "size": [0.1, 0.1]}
        for i in range(20000)
    ]
    bad_raw("20000_obstacles", thesis_with(obstacles=many), "obstacles")
    long_floor = {
        "bounds": [-1400, -6, 1400, 6],
        "resolution": 0.25,
        "forklift": {"pose": [0, -4, 0]},
        "pallets": [{"id": "P", "pose": [10, -4, 0]}],
        "obstacles": [{"kind": "rack", "center": [0, 4], "size": [2790, 1.2, 6], "levels": 20}],
        "task": {"pallet": "P", "goal": [20, -4, 0]},
    }
    bad_raw("rack_2790_m_20_levels", long_floor, "obstacles[0].size")
    bad_raw("name_1mb", thesis_with(name="n" * 500_000), "name")
    bad_raw("pallet_id_list", thesis_with(pallets__0__id=[1, 2]), "pallets[0].id")
    bad_raw("pose_strings", thesis_with(forklift__pose=["a", "b", "c"]), "forklift.pose[0]")
    (d / "binary.yaml").write_bytes(b"name: \xff\xfe\x00\n")
    out.append(Case("binary_yaml", ["plan", "--scene", str(d / "binary.yaml")], True, "scene"))
    big = d / "big.yaml"
    with open(big, "wb") as f:
        f.truncate(50 << 20)  # sparse, 50 MB of NUL bytes
    out.append(Case("scene_50mb_sparse", ["plan", "--scene", str(big)], True, "scene"))

    # file kinds
    fifo = d / "fifo.yaml"
    os.mkfifo(fifo)
    loop_a, loop_b = d / "loop_a.yaml", d / "loop_b.yaml"
    loop_a.symlink_to(loop_b)
    loop_b.symlink_to(loop_a)
    for name, target in [
        ("scene_dev_zero", "/dev/zero"),
        ("scene_dev_urandom", "/dev/urandom"),
        ("scene_fifo", str(fifo)),
        ("scene_folder", str(d)),
        ("scene_symlink_loop", str(loop_a)),
        ("scene_5000_chars", "x" * 5000),
        ("scene_300_char_name", str(d / ("y" * 300 + ".yaml"))),
        ("scene_missing", str(d / "missing.yaml")),
        ("scene_random_text", "random:abc"),
        ("scene_random_5000_digits", "random:" + "9" * 5000),
        ("scene_random_negative", "random:-3"),
    ]:
        out.append(Case(name, ["plan", "--scene", target], True, "scene"))

    # meshes
    def mesh_case(name: str, file: str, field_name: str = "obstacles[0].file") -> None:
        raw = thesis_with(obstacles=[{"kind": "mesh", "file": file, "pose": [0, -9, 0]}])
        bad_raw(name, raw, field_name)

    sparse = d / "sparse.obj"
    with open(sparse, "wb") as f:
        f.truncate(6 << 30)  # a 6 GB sparse file
    mesh_case("mesh_6gb_sparse", str(sparse))
    faces = d / "million.obj"
    faces.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n" + "f 1 2 3\n" * 1_000_000)
    mesh_case("mesh_1m_faces", str(faces))
    stl = d / "million.stl"
    with open(stl, "wb") as f:
        f.write(b"\0" * 80 + (1_000_000).to_bytes(4, "little"))
        f.truncate(84 + 50 * 1000)
    mesh_case("mesh_stl_claims_1m", str(stl))
    mesh_fifo = d / "mesh_fifo.obj"
    os.mkfifo(mesh_fifo)
    mesh_case("mesh_fifo", str(mesh_fifo))
    mesh_case("mesh_dev_zero", "/dev/zero")
    mesh_case("mesh_nul_byte", "a\0b.obj")
    mesh_case("mesh_300_char_name", "m" * 300 + ".obj")
    mloop_a, mloop_b = d / "mloop_a.obj", d / "mloop_b.obj"
    mloop_a.symlink_to(mloop_b)
    mloop_b.symlink_to(mloop_a)
    mesh_case("mesh_symlink_loop", str(mloop_a))
    mesh_case("mesh_folder", str(d))
    garbage = d / "garbage.obj"
    garbage.write_text("v nonsense\nf 1 2 x\n" * 10)
    mesh_case("mesh_garbage", str(garbage))

    # command-line options
    for name, args, field_name in [
        ("unknown_option", ["plan", "--bogus"], "--bogus"),
        ("no_command", [], "required"),
        ("bad_command", ["fly"], "fly"),
        ("seed_text", ["run", "--seed", "x"], "--seed"),
        ("seed_5000_digits", ["run", "--seed", "9" * 5000], "--seed"),
        ("seed_negative", ["run", "--seed", "-1"], "--seed"),
        ("camera_bad", ["render", "--png", str(d / "r.png"), "--camera", "moon"], "--camera"),
        ("json_300_char_name", ["plan", "--json", str(d / ("j" * 300 + ".json"))], "--json"),
        ("json_missing_folder", ["plan", "--json", str(d / "nope" / "p.json")], "--json"),
        ("json_folder", ["plan", "--json", str(d)], "--json"),
        ("json_dev_null", ["plan", "--json", "/dev/null"], "--json"),
        ("json_dev_stdout", ["plan", "--json", "/dev/stdout"], "--json"),
        ("two_stdouts", ["run", "--json", "-", "--png", "-"], "--png"),
        ("batch_random_1e8", ["batch", "--random", "100000000"], "--random"),
        ("batch_unknown", ["batch", "--nope"], "--nope"),
        ("batch_nothing", ["batch"], "batch"),
    ]:
        out.append(Case(name, args, True, field_name))
    readonly = d / "readonly.json"
    readonly.write_text("{}\n")
    readonly.chmod(0o444)
    out.append(
        Case("json_read_only", ["plan", "--json", str(readonly)], True, "--json", [readonly])
    )
    if quick:
        return out

    # runs that must work and write through links, atomically
    linked = d / "target.json"
    linked.write_text("old\n")
    link = d / "link.json"
    link.symlink_to(linked)

    def link_kept() -> str:
        if not link.is_symlink():
            return "the link was replaced"
        return "" if linked.read_text().startswith("{") else "the target was not written"

    out.append(Case("json_through_symlink", ["plan", "--json", str(link)], False, check=link_kept))
    out.append(Case("json_to_stdout", ["plan", "--json", "-"], False))
    out.append(Case("json_control_char_runs", ["plan", "--json", str(d / "x\x01y.json")], False))
    out.append(
        Case(
            "resolution_0.03_runs",
            [
                "plan",
                "--scene",
                str(scene_file(d, "fine.yaml", yaml.safe_dump(thesis_with(resolution=0.03)))),
            ],
            False,
        )
    )
    out.append(Case("random_1e26_seed_runs", ["plan", "--scene", "random:" + "1" * 26], False))
    out.append(
        Case(
            "batch_workers_1000_capped_runs", ["batch", "--random", "2", "--workers", "1000"], False
        )
    )

    # signals: no output of the set is left
    outputs = [d / "sig.json", d / "sig.png", d / "sig.gif"]

    def none_left() -> str:
        left = [p.name for p in outputs if p.exists()]
        return f"left {', '.join(left)}" if left else ""

    args = ["run", "--json", str(outputs[0]), "--png", str(outputs[1]), "--gif", str(outputs[2])]
    for after in (3.0, 8.0, 14.0):
        out.append(
            Case(
                f"sigterm_at_{after:g}s",
                args,
                False,
                check=none_left,
                signal_after_s=after,
                expect_code=143,
            )
        )
    out.append(
        Case(
            "ctrl_c_at_3s",
            ["plan"],
            False,
            signal_after_s=3.0,
            signal_number=signal.SIGINT,
            expect_code=130,
        )
    )
    return out


def memory_table() -> None:
    """Peak resident memory of ``plan`` on the thesis floor at several resolutions."""
    from forklift_env.limits import NAVIGATION_ORIENTATIONS, planning_bytes

    print("| resolution (m) | cells | peak RSS (MB) | estimate (MB) | estimate / peak | s |")
    print("| --- | --- | --- | --- | --- | --- |")
    with tempfile.TemporaryDirectory() as tmp:
        for resolution in (0.1, 0.05, 0.035):
            path = scene_file(
                Path(tmp), f"r{resolution}.yaml", yaml.safe_dump(thesis_with(resolution=resolution))
            )
            cells = round(24 / resolution) ** 2
            case = Case("memory", ["plan", "--scene", str(path)], False)
            outcome = run(case)
            estimate = planning_bytes(cells, NAVIGATION_ORIENTATIONS)
            print(
                f"| {resolution:g} | {cells} | {outcome.peak_bytes / 1e6:.0f} | {estimate / 1e6:.0f} "
                f"| {estimate / outcome.peak_bytes:.2f} | {outcome.seconds:.1f} |"
            )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the refusals only")
    parser.add_argument("--memory", action="store_true", help="the planning memory table")
    args = parser.parse_args()
    if args.memory:
        memory_table()
        return 0
    failed = total = 0
    print("| case | exit | s | peak MB | stderr lines | verdict | first stderr line |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    with tempfile.TemporaryDirectory() as tmp:
        for case in cases(Path(tmp), args.quick):
            before = {p: _content(p) for p in case.guarded}
            outcome = run(case)
            problems = judge(case, outcome, before)
            failed += bool(problems)
            total += 1
            lines = [line for line in outcome.stderr.splitlines() if line.strip()]
            first = (lines[0] if lines else "").replace("|", "/")
            if len(first) > 110:
                first = first[:107] + "..."
            verdict = "ok" if not problems else "FAIL: " + "; ".join(problems)
            print(
                f"| {case.name} | {outcome.code} | {outcome.seconds:.1f} | "
                f"{outcome.peak_bytes / 2**20:.0f} | {len(lines)} | {verdict} | {first} |",
                flush=True,
            )
    print(f"\n{total - failed}/{total} cases as required; {failed} failed")
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
