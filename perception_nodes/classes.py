"""Class vocabularies shared by the world, the networks, the messages and the metrics.

Numbers match perception_msgs/Detection constants (LIGHT_*, SIGN_*, CATEGORY_*) and
Cityscapes train ids, so they can be written into messages unchanged.
"""
from __future__ import annotations

# Cityscapes train ids (SGDepth's 20-channel head: 0-18 Cityscapes, 19 unused)
CITYSCAPES_TRAIN_IDS = {
    "road": 0, "sidewalk": 1, "building": 2, "wall": 3, "fence": 4, "pole": 5,
    "traffic_light": 6, "traffic_sign": 7, "vegetation": 8, "terrain": 9, "sky": 10,
    "person": 11, "rider": 12, "car": 13, "truck": 14, "bus": 15, "train": 16,
    "motorcycle": 17, "bicycle": 18,
}
ROAD, SIDEWALK, BUILDING, POLE, TRAFFIC_LIGHT_ID, TRAFFIC_SIGN_ID = 0, 1, 2, 5, 6, 7
VEGETATION, SKY, PERSON, CAR, TRUCK, BUS = 8, 10, 11, 13, 14, 15
VEHICLE_TRAIN_IDS = (CAR, TRUCK, BUS)
UNLABELLED = 255
NUM_SEG_CLASSES = 20

# Detection categories (Detection.CATEGORY_*)
CATEGORY_VEHICLE, CATEGORY_PEDESTRIAN, CATEGORY_TRAFFIC_LIGHT, CATEGORY_TRAFFIC_SIGN = 0, 1, 2, 3
CATEGORY_NAMES = ("vehicle", "pedestrian", "traffic_light", "traffic_sign")

# Traffic-light states (Detection.LIGHT_*); index = value
LIGHT_UNKNOWN, LIGHT_RED, LIGHT_YELLOW, LIGHT_GREEN, LIGHT_OFF = 0, 1, 2, 3, 4
LIGHT_NAMES = ("unknown", "red", "yellow", "green", "off")
# The colour classifier's 4 outputs, in this order, and the real-crops file's label names
CLASSIFIER_LIGHT_STATES = (LIGHT_RED, LIGHT_YELLOW, LIGHT_GREEN, LIGHT_OFF)

# The paper's 15 traffic-sign classes (Detection.SIGN_*); index = value, 0 = none
SIGN_NAMES = (
    "none", "stop", "give_way", "no_left_turn", "no_right_turn", "no_stopping", "no_entry",
    "ahead_only", "no_u_turn", "speed_limit_30", "speed_limit_40", "speed_limit_50",
    "speed_limit_60", "speed_limit_70", "speed_limit_80", "speed_limit_100",
)
NUM_SIGN_TYPES = len(SIGN_NAMES) - 1

# Detector class sets. "objects": the paper's COCO-derived classes (car / bus / truck
# merged into vehicle); "signs": the 15 sign types; "all": one model with both.
OBJECT_CLASSES = ("vehicle", "pedestrian", "traffic_light")
SIGN_CLASSES = SIGN_NAMES[1:]
ALL_CLASSES = OBJECT_CLASSES + SIGN_CLASSES
CLASS_SETS = {"objects": OBJECT_CLASSES, "signs": SIGN_CLASSES, "all": ALL_CLASSES}
REFINER_CATEGORIES = ("pedestrian", "sign", "traffic_light")  # box refiners (detection/refiner.py); "sign" = any type


def category_of_class(name: str) -> int:
    """CATEGORY_* of a detector class name."""
    if name in SIGN_CLASSES:
        return CATEGORY_TRAFFIC_SIGN
    return {"vehicle": CATEGORY_VEHICLE, "pedestrian": CATEGORY_PEDESTRIAN,
            "traffic_light": CATEGORY_TRAFFIC_LIGHT}[name]


def sign_type_of_class(name: str) -> int:
    return SIGN_NAMES.index(name) if name in SIGN_CLASSES else 0
