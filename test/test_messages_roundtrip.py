"""Every perception_msgs type, every field non-default, round-trips between two processes.

The messages are filled generically from the rosidl type description, so a field or a
message added to msg_schemas is covered without touching this test. Run as a script,
this module is the publisher process (started through the launcher by the test).
"""
from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import perception_msgs.msg as perception_msgs
from rosidl_parser import definition as idl

MSG_DIR = Path(__file__).resolve().parents[1] / "msg_schemas" / "msg"
TOPIC_PREFIX = "/roundtrip/"
INT_RANGES = {"int8": (-128, 127), "uint8": (0, 255), "int16": (-2**15, 2**15 - 1), "uint16": (0, 2**16 - 1),
              "int32": (-2**31, 2**31 - 1), "uint32": (0, 2**32 - 1), "int64": (-2**63, 2**63 - 1),
              "uint64": (0, 2**64 - 1), "octet": (0, 255), "char": (0, 255)}


def message_types() -> dict[str, type]:
    """name -> class of every message of perception_msgs (checked against msg_schemas/msg/)."""
    names = sorted(p.stem for p in MSG_DIR.glob("*.msg"))
    return {name: getattr(perception_msgs, name) for name in names}


def _import(namespaced: idl.NamespacedType) -> type:
    module = __import__(".".join(namespaced.namespaces), fromlist=[namespaced.name])
    return getattr(module, namespaced.name)


def _value(slot: Any, seed: int) -> Any:
    """A deterministic value that is not the field's default (seed > 0)."""
    if isinstance(slot, idl.BasicType):
        kind = slot.typename
        if kind == "boolean":
            return True
        if kind in ("float", "double"):
            return seed + 0.25  # exact in float32
        low, high = INT_RANGES[kind]
        value = -(seed % 100) - 1 if low < 0 else (seed % 200) + 1
        return bytes([value]) if kind == "octet" else value
    if isinstance(slot, idl.AbstractString):
        return f"v{seed}-é"  # non-ASCII on purpose
    if isinstance(slot, idl.NamespacedType):
        return fill(_import(slot), seed)
    if isinstance(slot, (idl.AbstractSequence, idl.Array)):
        count = slot.size if isinstance(slot, idl.Array) else 2
        return [_value(slot.value_type, seed + i + 1) for i in range(count)]
    raise TypeError(f"no filler for {slot!r}")


def fill(msg_type: type, seed: int = 1) -> Any:
    """An instance with every field set from `seed` (nested messages and sequences included)."""
    msg = msg_type()
    for i, (name, slot) in enumerate(zip(msg.get_fields_and_field_types(), msg_type.SLOT_TYPES)):
        setattr(msg, name, _value(slot, seed * 7 + i + 1))
    return msg


def publish_forever() -> None:
    """The publisher process: each type on /roundtrip/<Type>, again every 0.2 s (late subscribers)."""
    import rclpy

    rclpy.init(args=sys.argv)
    node = rclpy.create_node("roundtrip_publisher")
    publishers = [(node.create_publisher(t, TOPIC_PREFIX + name, 10), fill(t))
                  for name, t in message_types().items()]
    print(f"publishing {len(publishers)} message types", flush=True)
    try:
        while rclpy.ok():
            for publisher, msg in publishers:
                publisher.publish(msg)
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


def test_filler_sets_every_field_to_a_non_default_value() -> None:
    types = message_types()
    assert {"Detection", "DetectionArray", "Lane", "LaneArray", "DepthSegmentation", "ObjectDistance",
            "ObjectArray", "Scene", "StageLatency"} <= set(types)
    for msg_type in types.values():
        msg, default = fill(msg_type), msg_type()
        for name in msg.get_fields_and_field_types():
            assert getattr(msg, name) != getattr(default, name), f"{msg_type.__name__}.{name} left at default"
        assert fill(msg_type, 2) != msg  # the comparison in the round trip can fail


def test_every_message_type_round_trips_between_processes(probe, ros_graph) -> None:
    from harness import node

    types = message_types()
    collectors = {name: probe.subscribe(TOPIC_PREFIX + name, t, keep=1) for name, t in types.items()}
    ros_graph({"nodes": [node(sys.executable, "roundtrip_publisher", args=[__file__])]})
    for name, msg_type in types.items():
        received = collectors[name].first(timeout=30)
        assert type(received) is msg_type
        assert received == fill(msg_type), f"{name} changed on the way"


if __name__ == "__main__":
    publish_forever()
