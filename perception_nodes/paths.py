"""Where the project's files live, in a source checkout and in an installed package."""
from __future__ import annotations

import os
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
REPO_DIR = PACKAGE_DIR.parent
WEIGHTS_DIR = PACKAGE_DIR / "weights"


def _first_existing(*candidates: Path) -> Path:
    for candidate in candidates:
        if candidate.exists():
            return candidate
    return candidates[0]


def config_dir() -> Path:
    """config/ of the checkout, or share/perception_nodes/config of a colcon install."""
    try:
        from ament_index_python.packages import get_package_share_directory

        share = Path(get_package_share_directory("perception_nodes")) / "config"
    except Exception:  # not installed through ament: the checkout is authoritative
        share = REPO_DIR / "config"
    return _first_existing(REPO_DIR / "config", share)


def shared_dir() -> Path:
    """../shared beside the checkout (real third-party data, checkpoint manifests)."""
    return REPO_DIR.parent / "shared"


def bags_dir() -> Path:
    return REPO_DIR / "bags"


def cache_dir() -> Path:
    """Where exported networks and back-end measurements are kept: $ROADSENSE_CACHE, else
    ~/.cache/roadsense (never the package: an installed one may be read-only)."""
    return Path(os.environ.get("ROADSENSE_CACHE") or Path.home() / ".cache" / "roadsense")
