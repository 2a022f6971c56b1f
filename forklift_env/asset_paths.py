"""Where the URDFs and meshes are, in a source checkout and after a normal install.

In a checkout the files live in the top-level ``assets/`` folder; an installed package
carries the same folder as the ``forklift_env.assets`` package (see ``pyproject.toml``).
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path


def assets_dir() -> Path:
    """The folder holding ``forklift/``, ``pallet/`` and ``warehouse/`` (a real path)."""
    checkout = Path(__file__).resolve().parent.parent / "assets"
    if (checkout / "__init__.py").is_file():
        return checkout
    return Path(str(resources.files("forklift_env.assets")))


def asset_path(relative: str) -> Path:
    """The absolute path of an asset, e.g. ``asset_path("pallet/epal.urdf")``."""
    path = assets_dir() / relative
    if not path.is_file():
        raise FileNotFoundError(
            f"asset {relative!r} not found in {assets_dir()}; run scripts/build_assets.py"
        )
    return path
