"""Per-orientation grasp quality curves (thesis figs. 4.27, 5.4, 5.8) and what selects grasps.

For the forklift on the ``thesis`` scene (the synthesis of ``forklift-env grasps``, in the
pallet's frame) and for the worked example of ``docs/any_robot.md`` (a parallel-jaw gripper
on an L-shaped part): the best ACE on the grasp boundary at each orientation θ_m (and fork
spread), with the threshold u. Prints, per case, how many boundary configurations reach u
and how many of them are local maxima over (x, y, θ) neighbourhoods (the grasps before any
grouping): with real maxima the threshold no longer does the selecting.

    python scripts/quality_curves.py [--png docs/quality_curves.png]
"""

from __future__ import annotations

import argparse
import math
import os
import re
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from forklift_env import load_scene  # noqa: E402
from forklift_env.grasping import scene_grasp_synthesis  # noqa: E402
from planners.cspace import CSpaceResult  # noqa: E402
from planners.grasps import quality_curves, select_grasps  # noqa: E402


def example_cspace() -> tuple[CSpaceResult, int]:
    """The C-space of the worked example (docs/any_robot.md) and its threshold u."""
    doc = (ROOT / "docs" / "any_robot.md").read_text(encoding="utf-8")
    code = re.findall(r"```python\n(.*?)```", doc, re.S)[0]
    code = code.split("for g in synthesis.grasps")[0]  # the synthesis, without the plan
    namespace: dict[str, object] = {}
    exec(compile(code, "docs/any_robot.md", "exec"), namespace)
    synthesis = namespace["synthesis"]
    cs = synthesis.cspace  # type: ignore[attr-defined]
    return cs, int(math.ceil(0.5 * int(cs.boundary.ace.max())))


def selection(cs: CSpaceResult, u: int) -> tuple[int, int, int]:
    """(boundary configurations, those >= u, (x, y, θ) local maxima >= u)."""
    b = cs.boundary
    return len(b), int(np.count_nonzero(b.ace >= u)), len(select_grasps(cs, u))


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--png", help="write the curves here")
    args = parser.parse_args(argv)
    thesis = scene_grasp_synthesis(load_scene("thesis"))
    cases = [
        ("forklift on the thesis pallet", thesis.cspace, int(thesis.threshold)),
        ("parallel-jaw gripper on the L part", *example_cspace()),
    ]
    print("| case | boundary configurations | >= u | (x, y, θ) maxima >= u |")
    print("|---|---|---|---|")
    for name, cs, u in cases:
        n, above, maxima = selection(cs, u)
        print(f"| {name} | {n} | {above} ({100 * above / max(n, 1):.0f} %) | {maxima} |")
    if args.png:
        import matplotlib

        matplotlib.use("Agg")
        from matplotlib import pyplot as plt

        fig, axes = plt.subplots(1, len(cases), figsize=(12, 4.2))
        for ax, (name, cs, u) in zip(axes, cases, strict=True):
            curves = quality_curves(cs)
            deg = np.degrees(cs.thetas_rad)
            for p, spread in enumerate(cs.spreads_m):
                label = f"opening {spread:.4g} m" if len(cs.spreads_m) > 1 else None
                ax.plot(deg, curves[p], "-o", ms=3, label=label)
            ax.axhline(u, color="grey", ls="--", lw=1, label="threshold u")
            ax.set_title(name, fontsize=10)
            ax.set_xlabel("θ (deg)" + (" in the pallet's frame" if "forklift" in name else ""))
            ax.set_ylabel("best ACE on the grasp boundary")
            ax.legend(fontsize=8)
        fig.tight_layout()
        os.makedirs(os.path.dirname(os.path.abspath(args.png)), exist_ok=True)
        fig.savefig(args.png, dpi=110)
        plt.close(fig)
        print(f"wrote {args.png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
