"""core/stamp_sync.py: pairing by stamp, partial release by evidence or timeout, the anchor's clock, bounds."""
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
    with pytest.raises(ValueError, match=r"streams \['c'\] are not among"):
        StampMatcher(["a", "b"], required=["c"])
    with pytest.raises(ValueError, match=r"streams \['x'\] are not among"):
        StampMatcher(["a", "b"], anchor="x")
    with pytest.raises(ValueError, match="unknown stream 'z'"):
        StampMatcher(["a"]).add("z", 1, None)


MS = 1_000_000  # ns


def test_partners_faster_than_the_anchor_wait_for_it_however_long() -> None:
    # live: depth arrives ~370 ms before the same frame's detections; the clock starts with the detections
    matcher = StampMatcher(["det", "depth"], timeout_s=0.3, anchor="det", in_order=True)
    assert matcher.add("depth", 100 * MS, "z", now_s=0.0) == []
    assert matcher.expire(now_s=5.0) == []                      # no clock without the anchor
    (frame,) = matcher.add("det", 100 * MS, "d", now_s=5.4)
    assert frame.complete and not frame.timed_out and frame.items == {"depth": "z", "det": "d"}
    matcher.add("det", 200 * MS, "d2", now_s=6.0)
    assert matcher.expire(now_s=6.29) == []
    (late,) = matcher.expire(now_s=6.31)                        # the anchor's clock: the safety net
    assert late.timed_out and late.missing == ["depth"]


def test_in_order_streams_settle_a_skipped_partner_without_waiting() -> None:
    matcher = StampMatcher(["det", "depth"], timeout_s=10.0, anchor="det", in_order=True)
    assert matcher.add("det", 1 * MS, "d1", now_s=0) == []
    assert matcher.add("det", 2 * MS, "d2", now_s=0) == []
    skipped, paired = matcher.add("depth", 2 * MS, "z2", now_s=0.1)  # depth passed frame 1 over
    assert (skipped.stamp_ns, skipped.complete, skipped.missing, skipped.timed_out) == (1 * MS, False, ["depth"], False)
    assert paired.stamp_ns == 2 * MS and paired.complete


def test_partners_of_a_frame_the_anchor_passed_over_are_released_as_orphans() -> None:
    matcher = StampMatcher(["det", "depth"], anchor="det", in_order=True)
    matcher.add("depth", 1 * MS, "z1", now_s=0)
    matcher.add("depth", 2 * MS, "z2", now_s=0)
    orphan, paired = matcher.add("det", 2 * MS, "d2", now_s=0)
    assert orphan.stamp_ns == 1 * MS and "det" not in orphan.items and paired.complete
    assert matcher.pending() == 0


def test_without_in_order_a_later_stamp_settles_nothing() -> None:
    matcher = StampMatcher(["det", "depth"], anchor="det")
    matcher.add("det", 1 * MS, "d1", now_s=0)
    assert matcher.add("depth", 2 * MS, "z2", now_s=0) == [] and matcher.pending() == 2


def test_announcements_settle_the_frames_the_leader_did_not_take() -> None:
    # the HUD: every camera image, results only for the frames detection_node takes
    matcher = StampMatcher(["image", "objects"], timeout_s=0.5, anchor="image", in_order=True,
                           announced_streams=["objects"])
    for stamp in (1, 2, 3):
        assert matcher.add("image", stamp * MS, f"i{stamp}", now_s=0) == []   # nothing announced yet: unknown
    first, second = matcher.announce(3 * MS)
    assert [(f.stamp_ns, f.untaken, f.complete) for f in (first, second)] == [(1 * MS, True, False),
                                                                              (2 * MS, True, False)]
    assert matcher.pending() == 1                                            # frame 3: its results will come
    (taken,) = matcher.add("objects", 3 * MS, "o3", now_s=0.2)
    assert taken.complete and not taken.untaken


def test_the_wait_after_the_anchor_grows_to_the_measured_lag() -> None:
    matcher = StampMatcher(["image", "objects"], timeout_s=0.5, anchor="image", max_wait_s=3.0)
    matcher.add("image", 1 * MS, "i1", now_s=0.0)
    (first,) = matcher.expire(now_s=0.5)
    assert first.timed_out                                     # before any lag is known: the timeout
    assert matcher.add("objects", 1 * MS, "o1", now_s=0.8) == [] and matcher.dropped_late == 1  # its lag: 0.8 s
    assert matcher.wait_s({"image": 1}) == pytest.approx(1.2)
    matcher.add("image", 2 * MS, "i2", now_s=1.0)
    assert matcher.expire(now_s=2.1) == []
    (second,) = matcher.add("objects", 2 * MS, "o2", now_s=2.15)
    assert second.complete
    matcher.add("image", 3 * MS, "i3", now_s=3.0)
    matcher.add("objects", 3 * MS, "o3", now_s=13.0)           # an outlier: the wait is capped
    assert matcher.wait_s({"image": 1}) == 3.0


def test_an_in_order_stream_that_jumps_back_starts_afresh() -> None:
    # a replay looping: stamps start again from the beginning
    matcher = StampMatcher(["det", "depth"], anchor="det", in_order=True)
    matcher.add("depth", 5000 * MS, "z", now_s=0)
    matcher.add("det", 5000 * MS, "d", now_s=0)
    assert matcher.add("det", 10 * MS, "d10", now_s=1) == []   # depth's newest (5 s) is not 'after' it
    (frame,) = matcher.add("depth", 10 * MS, "z10", now_s=1.1)
    assert frame.complete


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
