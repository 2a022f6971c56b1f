"""Fuzzing the scene input: seeded mutations of valid scenes, as parsed mappings and as YAML
text, must each give a valid ``Scene`` (which then builds a ``World``) or one ``SceneError``
of one line naming a field — never another exception, a hang or a large allocation.

The mutations are drawn from the schema itself (every field of every scene, found by
walking it), so a new field inherits them. The cases run in a child process under an
address-space limit and a time-out (the harness; nothing here times the code).
"""

from __future__ import annotations

import copy
import json
import os
import random
import re
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parent.parent
SEED = 20260
MAPPING_CASES = 260
TEXT_CASES = 140
CLI_CASES = 5
#: Limits of the child process that runs the cases.
CHILD_ADDRESS_SPACE_BYTES = 2 << 30
CHILD_TIMEOUT_S = 600
#: Longest accepted error message (characters).
MAX_MESSAGE_CHARS = 300

#: How a refusal starts: with a field of the scene (or ``scene`` for the file itself).
FIELD = r"^(scene|name|bounds|resolution|forklift|pallets|obstacles|task)\b\S*( \S+)?: "

BASES = ["thesis", "aisles", "loading", "random:3", "random:101"]

HOSTILE: list[Any] = [
    10**400,
    -(10**30),
    2**63,
    1e308,
    -1e308,
    float("inf"),
    float("nan"),
    1e-300,
    0,
    -1,
    0.0,
    True,
    None,
    "",
    "x" * 10_000,
    "1:30",
    "yes",
    "\0",
    "../" * 100,
    [],
    {},
    [[[[[[[[[[[[[[[[[[[[]]]]]]]]]]]]]]]]]]]],
    {"kind": []},
    [1, 2],
    [1.0, 2.0, 3.0, 4.0, 5.0],
    list(range(100_000)),
    {"a": {"b": {"c": {"d": 1}}}},
    [float("nan")] * 3,
    [1e308, 1e308, 1e308],
    [10**50, 0, 0],
    3.5,
]


def _paths(node: Any, prefix: tuple[Any, ...] = ()) -> Iterator[tuple[Any, ...]]:
    """Every path (keys and indices) into a parsed scene."""
    yield prefix
    if isinstance(node, dict):
        for key, value in node.items():
            yield from _paths(value, (*prefix, key))
    elif isinstance(node, list):
        for i, value in enumerate(node):
            yield from _paths(value, (*prefix, i))


def _get(node: Any, path: tuple[Any, ...]) -> Any:
    for part in path:
        node = node[part]
    return node


def mutate(raw: dict[str, Any], rng: random.Random) -> dict[str, Any]:
    """One to three random mutations of a copy of ``raw``: a value replaced by a hostile
    one, a key removed or added, a list item duplicated or removed, a value wrapped."""
    out = copy.deepcopy(raw)
    for _ in range(rng.randint(1, 3)):
        paths = [p for p in _paths(out) if p]
        path = rng.choice(paths)
        parent = _get(out, path[:-1])
        last = path[-1]
        op = rng.random()
        value = parent[last]
        if isinstance(value, (int, float)) and not isinstance(value, bool) and rng.random() < 0.5:
            # a plausible edit: the scene may stay valid, or overlap, or leave the floor
            parent[last] = value + rng.choice([-1.0, -0.25, 0.25, 1.0, 5.0])
        elif op < 0.55:
            parent[last] = copy.deepcopy(rng.choice(HOSTILE))
        elif op < 0.65 and isinstance(parent, dict):
            del parent[last]
        elif op < 0.72 and isinstance(parent, dict):
            parent[rng.choice(["colour", "kind", "Name", "x" * 300, 7])] = 1
        elif op < 0.82 and isinstance(parent, list):
            parent.insert(rng.randrange(len(parent) + 1), copy.deepcopy(parent[last]))
        elif op < 0.9 and isinstance(parent, list):
            parent.pop(last)
        else:
            parent[last] = [parent[last]]
    return out


def mutate_text(text: str, rng: random.Random) -> str:
    """A textual mutation of scene YAML: aliases, duplicate keys, deep nesting, YAML 1.1
    literals, cuts and stray characters."""
    lines = text.splitlines()
    op = rng.randrange(9)
    i = rng.randrange(len(lines))
    if op == 0:  # an alias bomb in front, used by a field
        bomb = ["l0: &l0 [a, a, a, a, a, a, a, a]"] + [
            f"l{k}: &l{k} [" + ", ".join([f"*l{k - 1}"] * 8) + "]" for k in range(1, 8)
        ]
        return "\n".join(bomb) + "\n" + text.replace("name:", "name: *l7\nold_name:", 1)
    if op == 1:  # a duplicate of a top-level line
        top = [line for line in lines if line and not line.startswith((" ", "-"))]
        return text + "\n" + rng.choice(top) + "\n"
    if op == 2:  # deep nesting
        depth = rng.choice([20, 200, 3000])
        return text + "\nextra: " + "[" * depth + "]" * depth + "\n"
    if op == 3:  # YAML 1.1 literals where numbers go
        literal = rng.choice(["1:30", "0x1F", "012", "1_000", ".inf", "yes", "~", "2001-12-14"])
        return re.sub(r"(?<=[ \[])-?\d+\.\d+", literal, text, count=rng.randint(1, 3))
    if op == 4:  # cut
        return text[: rng.randrange(len(text))]
    if op == 5:  # a stray character
        k = rng.randrange(len(text))
        return (
            text[:k] + rng.choice(["\t", "{", "]", "&", "*", "!", "%", "\x00", "\ufeff"]) + text[k:]
        )
    if op == 6:  # an explicit tag
        tag = rng.choice(["!!python/object:os.system", "!!binary", "!!set", "!!float", "!!str"])
        return re.sub(r"(?<=: )(\S)", tag + r" \1", text, count=1)
    if op == 7:  # a huge integer
        return re.sub(r"(?<=[ \[])-?\d+\.\d+", "9" * rng.choice([20, 400, 5000]), text, count=1)
    lines[i] = lines[i] + " " + rng.choice(["&anchor", "*missing", ": :", "? x", "#"])
    return "\n".join(lines) + "\n"


def _base_mappings() -> list[dict[str, Any]]:
    from forklift_env.random_scene import random_scene
    from forklift_env.scene import builtin_scene_names

    out = []
    for name in BASES:
        if name.startswith("random:"):
            out.append(random_scene(int(name.split(":")[1])))
        else:
            assert name in builtin_scene_names()
            path = ROOT / "forklift_env" / "scenes" / f"{name}.yaml"
            out.append(yaml.safe_load(path.read_text()))
    return out


def _verdict(source: Any) -> dict[str, Any]:
    """Load one case: ``{"ok": True}`` (and its World built) or ``{"error": message}``;
    any other exception is reported as ``{"crash": ...}``."""
    from forklift_env.scene import SceneError, load_scene
    from forklift_env.world import World

    try:
        scene = load_scene(source)
    except SceneError as exc:
        return {"error": str(exc)}
    except Exception as exc:  # the fuzz finding: anything but a SceneError
        return {"crash": f"{type(exc).__name__}: {str(exc)[:300]}"}
    try:
        with World(scene) as world:
            world.forklift_contacts()
    except Exception as exc:
        return {"crash": f"World: {type(exc).__name__}: {str(exc)[:300]}"}
    return {"ok": True}


def run_cases(folder: Path) -> list[dict[str, Any]]:
    """Every case, in order: its kind, its verdict and (for text cases) its file."""
    rng = random.Random(SEED)
    bases = _base_mappings()
    results = []
    for k in range(MAPPING_CASES):
        raw = mutate(rng.choice(bases), rng)
        results.append({"case": f"mapping {k}", **_verdict(raw)})
    for k in range(TEXT_CASES):
        text = mutate_text(yaml.safe_dump(rng.choice(bases), sort_keys=False), rng)
        path = folder / f"case_{k}.yaml"
        path.write_text(text, encoding="utf-8", errors="surrogateescape")
        results.append({"case": f"text {k}", "file": str(path), **_verdict(path)})
    return results


def _limit_child() -> None:
    import resource

    resource.setrlimit(resource.RLIMIT_AS, (CHILD_ADDRESS_SPACE_BYTES, CHILD_ADDRESS_SPACE_BYTES))


def test_mutated_scenes_are_loaded_or_refused_in_one_line(tmp_path: Path) -> None:
    child = subprocess.run(
        [sys.executable, __file__, str(tmp_path)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=CHILD_TIMEOUT_S,
        preexec_fn=_limit_child,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
    )
    assert child.returncode == 0, child.stderr[-2000:]
    results = json.loads(child.stdout)
    assert len(results) == MAPPING_CASES + TEXT_CASES
    crashes = [r for r in results if "crash" in r]
    assert crashes == []
    errors = [r["error"] for r in results if "error" in r]
    for message in errors:
        assert "\n" not in message and len(message) <= MAX_MESSAGE_CHARS, message
        # names a field: "bounds[0]: ...", "obstacles[2].kind: ...", "scene: ..."
        assert re.match(FIELD, message), message
    # the mutations reach past the first check: both outcomes, and many different fields
    accepted = sum("ok" in r for r in results)
    assert accepted >= 20 and len(errors) >= 200
    fields = {m.split(":")[0] for m in errors}
    assert len(fields) >= 40

    # a handful through the command line: exit 2 and the same single line
    refused_files = [r for r in results if "file" in r and "error" in r]
    picked = random.Random(SEED).sample(refused_files, CLI_CASES)
    for case in picked:
        out = subprocess.run(
            [
                sys.executable,
                "-m",
                "forklift_env.cli",
                "render",
                "--png",
                str(tmp_path / "x.png"),
                "--scene",
                case["file"],
            ],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
            preexec_fn=_limit_child,
        )
        assert out.returncode == 2, out.stderr
        assert out.stderr.splitlines() == [f"forklift-env: error: {case['error']}"]
    assert not (tmp_path / "x.png").exists()


if __name__ == "__main__":
    sys.setrecursionlimit(10_000)  # as deep as a user's interpreter may allow
    print(json.dumps(run_cases(Path(sys.argv[1]))))
