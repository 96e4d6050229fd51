"""Where the project's files live, in a source checkout and in an installed package."""
from __future__ import annotations

import os
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
REPO_DIR = PACKAGE_DIR.parent
WEIGHTS_DIR = PACKAGE_DIR / "weights"
# The bundled weights, every one of them: what each network loads when its weights parameter is '' (each
# file in WEIGHTS_DIR with its card <name>.md). Code takes the paths from bundled_weights(), nowhere else.
BUNDLED_WEIGHTS = {
    "sgdepth": "sgdepth_synth.pt",                # depth + segmentation (sgdepth_node)
    "pinet": "pinet_synth.pt",                    # lanes (lane_node)
    "yolov5": "yolov5_synth.pt",                  # detector, class set "all" (detection_node)
    "lights": "regnety_lights.pt",                # traffic-light colour classifier (RegNetY)
    "signs": "yolov5_synth_signs_cls.pt",         # sign-type classifier
    "refiner_pedestrian": "refiner_pedestrian.pt",  # box refiners, one per category (classes.REFINER_CATEGORIES)
    "refiner_sign": "refiner_sign.pt",
    "refiner_traffic_light": "refiner_traffic_light.pt",
}


def bundled_weights(network: str) -> Path:
    """The bundled weights file of `network` (a key of BUNDLED_WEIGHTS)."""
    try:
        return WEIGHTS_DIR / BUNDLED_WEIGHTS[network]
    except KeyError:
        raise KeyError(f"no bundled weights for '{network}' (known: {', '.join(BUNDLED_WEIGHTS)})") from None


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
