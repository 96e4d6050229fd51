"""core/stamp_sync.py: pairing by stamp, partial release on timeout, bounds, late duplicates."""
from __future__ import annotations

import pytest

from perception_nodes.core.stamp_sync import FrameGate, StampMatcher


def test_frame_is_released_once_every_stream_has_its_stamp() -> None:
    matcher = StampMatcher(["det", "depth"])
    assert matcher.add("det", 100, "d100", now_s=0.0) == []
    assert matcher.add("det", 200, "d200", now_s=0.0) == []
    (frame,) = matcher.add("depth", 100, "z100", now_s=0.1)
    assert (frame.stamp_ns, frame.items, frame.complete, frame.missing) == (
        100, {"det": "d100", "depth": "z100"}, True, [])
    assert matcher.pending() == 1 and matcher.released_complete == 1


def test_out_of_order_arrivals_pair_by_stamp_not_by_order() -> None:
    matcher = StampMatcher(["a", "b"])
    matcher.add("a", 1, "a1", now_s=0)
    matcher.add("a", 2, "a2", now_s=0)
    (second,) = matcher.add("b", 2, "b2", now_s=0)
    (first,) = matcher.add("b", 1, "b1", now_s=0)
    assert (second.items, first.items) == ({"a": "a2", "b": "b2"}, {"a": "a1", "b": "b1"})


def test_optional_streams_do_not_hold_a_frame_back() -> None:
    matcher = StampMatcher(["det", "depth", "lanes"], required=["det", "depth"])
    matcher.add("lanes", 5, "l5", now_s=0)
    (frame,) = matcher.add("det", 5, "d5", now_s=0) or matcher.add("depth", 5, "z5", now_s=0)
    assert frame.complete and frame.items == {"lanes": "l5", "det": "d5", "depth": "z5"}
    matcher.add("det", 6, "d6", now_s=0)
    (frame,) = matcher.add("depth", 6, "z6", now_s=0)
    assert frame.complete and frame.missing == ["lanes"]


def test_timeout_releases_partial_frames_by_arrival_time_in_stamp_order() -> None:
    matcher = StampMatcher(["det", "depth"], timeout_s=0.5)
    matcher.add("det", 30, "d30", now_s=10.0)
    matcher.add("det", 20, "d20", now_s=10.2)
    assert matcher.expire(now_s=10.4) == []
    (late,) = matcher.expire(now_s=10.55)
    assert (late.stamp_ns, late.complete, late.missing) == (30, False, ["depth"])
    (other,) = matcher.expire(now_s=10.7)
    assert other.stamp_ns == 20 and matcher.released_partial == 2 and matcher.pending() == 0


def test_old_stamps_do_not_expire_by_stamp_time() -> None:
    # a replayed bag carries stamps from long ago; only the arrival time counts
    matcher = StampMatcher(["a", "b"], timeout_s=1.0)
    matcher.add("a", 1, "x", now_s=1000.0)
    assert matcher.expire(now_s=1000.5) == []


def test_pending_frames_are_bounded() -> None:
    matcher = StampMatcher(["a", "b"], max_pending=3)
    released = []
    for stamp in range(5):
        released += matcher.add("a", stamp, stamp, now_s=0)
    assert [f.stamp_ns for f in released] == [0, 1] and all(not f.complete for f in released)
    assert matcher.pending() == 3


def test_an_item_for_a_released_stamp_is_dropped_and_counted() -> None:
    matcher = StampMatcher(["a", "b"], timeout_s=0.1)
    matcher.add("a", 7, "a7", now_s=0)
    matcher.expire(now_s=1.0)
    assert matcher.add("b", 7, "b7", now_s=1.1) == []
    assert matcher.dropped_late == 1 and matcher.pending() == 0


def test_bad_stream_names_are_rejected() -> None:
    with pytest.raises(ValueError, match=r"required streams \['c'\]"):
        StampMatcher(["a", "b"], required=["c"])
    with pytest.raises(ValueError, match="unknown stream 'z'"):
        StampMatcher(["a"]).add("z", 1, None)


def test_frame_gate_passes_announced_frames_in_either_order() -> None:
    gate = FrameGate(keep=3)
    assert gate.add_frame(10, "a") is None          # waits for its announcement
    assert gate.announce(10) == "a"                 # frame first
    assert gate.announce(20) is None                # announcement first ...
    assert gate.add_frame(20, "b") == "b"           # ... then the frame
    assert gate.add_frame(20, "b again") is None    # an announcement passes one frame only
    assert gate.passed == 2


def test_frame_gate_drops_frames_the_leader_skipped_and_stays_bounded() -> None:
    gate = FrameGate(keep=3)
    for stamp in (1, 2, 3):
        gate.add_frame(stamp, stamp)
    assert gate.announce(3) == 3 and gate.skipped == 2      # 1 and 2 were passed over by the leader
    assert gate.add_frame(2, "late") is None
    for stamp in (4, 5, 6, 7):
        gate.add_frame(stamp, stamp)
    assert gate.skipped == 4 and gate.announce(7) == 7      # 2 and 4 fell out of the buffer
    for stamp in (100, 101, 102, 103):
        gate.announce(stamp)                                # announcements are bounded too
    assert gate.add_frame(100, "x") is None and gate.add_frame(103, "y") == "y"
