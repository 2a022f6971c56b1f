"""Run planner-agent episodes on many scenes with a progress bar; print the success rate.

    python scripts/run_batch.py --scenes thesis aisles loading --random 20 [--workers 2]

Arguments: ``--scenes`` (files or built-in names), ``--random N`` and ``--first K`` (the
scenes ``random:K`` .. ``random:K+N-1``), ``--workers``, ``--json OUT`` (every result).
Exit status 0 iff every episode delivered its pallet.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from forklift_env.cli import main  # noqa: E402

if __name__ == "__main__":
    raise SystemExit(main(["batch", *sys.argv[1:]]))
