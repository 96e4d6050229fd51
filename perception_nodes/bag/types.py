"""Message types for bag I/O: one rosbags typestore (Jazzy + perception_msgs + bag-carried
definitions) and conversion of rosbags objects to real ROS message objects.

No rclpy here: rosbags (de)serialises CDR in pure Python/numpy; the generated ROS message
classes (sensor_msgs.msg.Image, ...) are plain Python objects we fill field by field.
"""
from __future__ import annotations

import array
import importlib
import os
import re
import sys
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from perception_nodes.paths import REPO_DIR

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
_MSG_TYPE_RE = re.compile(r"([A-Za-z_][\w]*)/(?:msg/)?([A-Za-z_]\w*)")


def _msg_dirs(package: str) -> list[Path]:
    """Where <package>/msg/*.msg may live: our interface package, then installed share dirs."""
    dirs = [REPO_DIR / "msg_schemas" / "msg"] if package == "perception_msgs" else []
    prefixes = os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) + [sys.prefix]
    dirs += [Path(p) / "share" / package / "msg" for p in prefixes if p]
    return [d for d in dirs if d.is_dir()]


@lru_cache(maxsize=1)
def typestore() -> Typestore:
    """The shared typestore: ROS 2 Jazzy standard types plus every perception_msgs type."""
    store = get_typestore(Stores.ROS2_JAZZY)
    dirs = _msg_dirs("perception_msgs")
    if dirs:
        types: dict = {}
        for path in sorted(dirs[0].glob("*.msg")):
            types.update(get_types_from_msg(path.read_text(), f"perception_msgs/msg/{path.stem}"))
        store.register(types)
    return store


def ensure_type(msgtype: str, msgdef: str = "") -> None:
    """Make msgtype known to the typestore, from a definition a bag carries or a share/ .msg file.

    Raises KeyError when no definition can be found (the caller names the bag / topic).
    """
    store = typestore()
    if msgtype in store.types:
        return
    if not msgdef:
        package, name = msgtype.split("/")[0], msgtype.split("/")[-1]
        found = [d / f"{name}.msg" for d in _msg_dirs(package) if (d / f"{name}.msg").exists()]
        if not found:
            raise KeyError(f"no message definition for {msgtype}")
        msgdef = found[0].read_text()
    store.register(get_types_from_msg(msgdef, msgtype))


def ros_class(msgtype: str) -> type:
    """'sensor_msgs/msg/Image' (or 'sensor_msgs/Image') -> the generated Python class."""
    match = _MSG_TYPE_RE.fullmatch(msgtype)
    if not match:
        raise ValueError(f"not a ROS message type name: '{msgtype}'")
    module = importlib.import_module(f"{match.group(1)}.msg")
    return getattr(module, match.group(2))


def _element_class(type_str: str) -> type | None:
    """Message class of the elements of a sequence field type, e.g. 'sequence<geometry_msgs/Point32>'."""
    match = _MSG_TYPE_RE.search(type_str)
    return ros_class(match.group(0)) if match else None


def _convert_value(value: Any, current: Any, type_str: str) -> Any:
    if hasattr(value, "__msgtype__"):
        return to_ros(value, type(current))
    if isinstance(value, np.ndarray):
        if isinstance(current, array.array):  # primitive sequence: one memcpy, no per-element checks
            out = array.array(current.typecode)
            out.frombytes(np.ascontiguousarray(value, dtype=np.dtype(current.typecode)).tobytes())
            return out
        if isinstance(current, np.ndarray):  # fixed-size primitive array
            return np.asarray(value, dtype=current.dtype)
        return value.tolist()
    if isinstance(value, list):
        element = _element_class(type_str)
        if element is not None:
            return [to_ros(v, element) for v in value]
        return list(value)
    return value


def to_ros(obj: Any, cls: type | None = None) -> Any:
    """rosbags message object -> the real ROS message object (sensor_msgs.msg.Image, ...)."""
    cls = cls or ros_class(obj.__msgtype__)
    msg = cls()
    for name, type_str in cls.get_fields_and_field_types().items():
        setattr(msg, name, _convert_value(getattr(obj, name), getattr(msg, name), type_str))
    return msg
