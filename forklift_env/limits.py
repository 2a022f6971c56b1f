"""The documented limits on input: scene files, YAML, numbers, lists, meshes and memory.

Every limit here is checked before the work it bounds, and a value beyond it is refused
with a one-line ``SceneError`` naming the field. ``show(value)`` renders any value for such
a message in at most ``MAX_SHOWN_CHARS`` characters, with bounded work whatever its size.
"""

from __future__ import annotations

import math
import reprlib
from typing import Any

#: Largest scene file read (bytes).
MAX_SCENE_FILE_BYTES = 1 << 20
#: Deepest nesting of YAML collections in a scene file (a scene needs 4).
MAX_YAML_DEPTH = 16
#: Most digits of an integer in a scene file (longer ones are refused by the YAML reader
#: with their line; shorter ones beyond ``MAX_ABS_NUMBER`` by the field).
MAX_INTEGER_DIGITS = 4000
#: Largest magnitude of any number of a scene (m, rad or a count); coordinates and sizes
#: are further bounded by the floor.
MAX_ABS_NUMBER = 1e6
#: Longest scene name, pallet id and text value (characters).
MAX_NAME_CHARS = 200
#: Most pallets and most obstacles of one scene.
MAX_PALLETS = 200
MAX_OBSTACLES = 2000
#: Most boxes of all obstacles of one scene together.
MAX_SCENE_BOXES = 20000
#: Largest mesh file read (bytes), most triangles and vertices of one mesh obstacle (the
#: simulator accepts at most 131,072 vertices per mesh).
MAX_MESH_FILE_BYTES = 32 << 20
MAX_MESH_FACES = 100_000
MAX_MESH_VERTICES = 131_072
#: Longest file path (bytes) and longest name of one path component (bytes).
MAX_PATH_BYTES = 4096
MAX_PATH_COMPONENT_BYTES = 255

#: Most episodes of one ``forklift-env batch`` (its results are kept for the summary and
#: the JSON).
MAX_BATCH_EPISODES = 100_000

#: Orientations of the navigation C-spaces the planner builds for a scene.
NAVIGATION_ORIENTATIONS = 256
#: Planning memory: a fixed part and bytes per floor cell and orientation, an upper bound
#: (by 27 % or more) of the peak resident memory of ``forklift-env plan`` on the thesis
#: floor at 0.1, 0.05, 0.035 and 0.03 m per cell and on the aisles floor at 0.03 m
#: (``python scripts/abuse_cli.py --memory`` prints the comparison).
PLANNING_BASE_BYTES = 300e6
PLANNING_BYTES_PER_CELL_ORIENTATION = 4.0
#: Largest planning estimate accepted (bytes): about 680,000 floor cells, e.g. 80 x 80 m at
#: 0.1 m or 24 x 24 m at 0.03 m per cell; such a plan peaks below 1 GB and takes 10-20 s
#: of CPU time.
MAX_PLANNING_BYTES = 1.0e9

#: Longest rendering of a value in an error message (characters).
MAX_SHOWN_CHARS = 100

_REPR = reprlib.Repr()
_REPR.maxlevel = 2
_REPR.maxstring = 76
_REPR.maxother = 40
_REPR.maxlist = _REPR.maxtuple = _REPR.maxdict = _REPR.maxset = 4
_REPR.maxlong = 24


def show(value: Any) -> str:
    """``value`` for an error message: its repr, shortened to ``MAX_SHOWN_CHARS`` characters
    with bounded work (long strings, huge integers and deep or long collections are cut
    before they are rendered)."""
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 64:
        text = f"an integer of {math.floor(value.bit_length() * math.log10(2)) + 1} digits"
    elif isinstance(value, (str, bytes)) and len(value) > MAX_SHOWN_CHARS:
        text = repr(value[: MAX_SHOWN_CHARS // 2]) + f"... ({len(value)} characters)"
    else:
        try:
            text = _REPR.repr(value)
        except Exception:  # a value whose repr fails: name its type
            text = f"a {type(value).__name__}"
    if len(text) > MAX_SHOWN_CHARS:
        text = text[: MAX_SHOWN_CHARS - 3] + "..."
    return text


def planning_bytes(cells: int, orientations: int = NAVIGATION_ORIENTATIONS) -> float:
    """Estimated peak memory (bytes) of planning on a floor of ``cells`` raster cells."""
    return PLANNING_BASE_BYTES + float(cells) * orientations * PLANNING_BYTES_PER_CELL_ORIENTATION
