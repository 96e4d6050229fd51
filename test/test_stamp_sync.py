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


# ---------------------------------------------------------------- defaults, counters, bounds (issue 30)
def test_defaults_and_the_wait_cap() -> None:
    matcher = StampMatcher(["a", "b"])
    assert (matcher.timeout_s, matcher.max_pending, matcher.max_wait_s) == (0.5, 30, 5.0)   # max(10 x 0.5, 2)
    assert StampMatcher(["a"], timeout_s=0.1).max_wait_s == 2.0                           # at least 2 s
    assert StampMatcher(["a"], timeout_s=0.4).max_wait_s == pytest.approx(4.0)
    assert StampMatcher(["a"], timeout_s=0.1, max_wait_s=0.7).max_wait_s == 0.7
    gate = FrameGate()
    for stamp in range(11):                                 # keeps the 10 most recent by default
        gate.add_frame(stamp, stamp)
    assert gate.skipped == 1 and gate.announce(0) is None and gate.announce(1) == 1


def test_counters_count_every_frame() -> None:
    matcher = StampMatcher(["a", "b"])
    for k in (1, 2):
        matcher.add("a", k * MS, "a", now_s=0.0)
        matcher.add("b", k * MS, "b", now_s=0.0)
    assert (matcher.released_complete, matcher.released_partial) == (2, 0)
    matcher.add("a", 1 * MS, "again", now_s=0.1)
    matcher.add("b", 2 * MS, "again", now_s=0.1)
    assert matcher.dropped_late == 2
    gate = FrameGate()
    gate.announce(1)
    gate.announce(2)
    assert gate.add_frame(1, "x") == "x" and gate.add_frame(2, "y") == "y" and gate.passed == 2


def test_without_a_given_time_the_monotonic_clock_is_used() -> None:
    matcher = StampMatcher(["a", "b"], timeout_s=1000.0)
    assert matcher.add("a", 1 * MS, "a") == [] and matcher.expire() == []     # not waited 1000 s yet
    (frame,) = matcher.add("b", 1 * MS, "b")
    assert frame.complete and not frame.timed_out


def test_the_bound_releases_the_oldest_frames_as_timed_out() -> None:
    matcher = StampMatcher(["a", "b"], max_pending=2)
    assert matcher.add("a", 1 * MS, 1, now_s=0) == [] and matcher.add("a", 2 * MS, 2, now_s=0) == []
    (forced,) = matcher.add("a", 3 * MS, 3, now_s=0)
    assert forced.stamp_ns == 1 * MS and forced.timed_out and not forced.complete and forced.missing == ["b"]
    assert matcher.pending() == 2


def test_released_and_announced_stamps_are_remembered_up_to_four_times_the_bound() -> None:
    matcher = StampMatcher(["a", "b"], required=["a"], max_pending=2)
    for k in range(1, 10):                              # 9 frames released at once (b is optional)
        (frame,) = matcher.add("a", k * MS, k, now_s=0)
        assert frame.complete
    # 4 x 2 = 8 remembered: the newest 8 (2..9); stamp 1 was forgotten, so its late item is pending again
    assert matcher.add("b", 2 * MS, "late", now_s=0) == [] and matcher.dropped_late == 1
    assert matcher.add("b", 1 * MS, "late", now_s=0) == [] and matcher.pending() == 1
    assert matcher.dropped_late == 1


def test_a_lag_is_measured_from_the_anchor_and_only_for_partners() -> None:
    matcher = StampMatcher(["image", "objects"], timeout_s=0.5, anchor="image", max_wait_s=10.0)
    matcher.add("objects", 1 * MS, "o1", now_s=5.0)           # before its anchor: no lag (the anchor waits)
    matcher.add("image", 1 * MS, "i1", now_s=5.0)
    assert matcher.wait_s({"image": 1}) == 0.5
    matcher.add("image", 2 * MS, "i2", now_s=6.0)
    matcher.add("objects", 2 * MS, "o2", now_s=7.0)           # 1 s after its anchor
    assert matcher.wait_s({"image": 1}) == pytest.approx(1.5)   # 1.5 x the lag, not 1.5 x (7 + 6)
    assert matcher.wait_s({"image": 1, "objects": 1}) == 0.5  # nothing missing: the timeout
    free = StampMatcher(["image", "objects"], timeout_s=0.5)  # no anchor: no lags kept
    free.add("image", 1 * MS, "i1", now_s=0.0)
    free.add("objects", 1 * MS, "o1", now_s=3.0)
    assert free.wait_s({"image": 1}) == 0.5


def test_the_lag_window_forgets_old_lags() -> None:
    from perception_nodes.core.stamp_sync import LAG_WINDOW

    matcher = StampMatcher(["image", "objects"], timeout_s=0.1, anchor="image", max_wait_s=100.0)
    matcher.add("image", 1 * MS, "i", now_s=0.0)
    matcher.add("objects", 1 * MS, "o", now_s=2.0)            # one 2 s lag ...
    for k in range(2, 2 + LAG_WINDOW):                        # ... then LAG_WINDOW lags of 0.2 s
        matcher.add("image", k * MS, "i", now_s=10.0 * k)
        matcher.add("objects", k * MS, "o", now_s=10.0 * k + 0.2)
    assert matcher.wait_s({"image": 1}) == pytest.approx(0.3)  # 1.5 x 0.2: the 2 s lag fell out of the window


def test_restart_detection_needs_a_jump_of_more_than_a_second() -> None:
    matcher = StampMatcher(["det", "depth"], anchor="det", in_order=True)
    matcher.add("depth", 5000 * MS, "z", now_s=0)
    matcher.add("det", 5000 * MS, "d", now_s=0)
    # 1 s back exactly is not a restart: depth's newest (5 s) is after 4 s, so frame 4 s is settled at once
    (frame,) = matcher.add("det", 4000 * MS, "d4", now_s=1)
    assert not frame.complete and frame.missing == ["depth"]
    # an anchorless first item of a stream does not reset anything
    fresh = StampMatcher(["det", "depth"], anchor="det", in_order=True)
    assert fresh.add("det", 10 * MS, "d", now_s=0) == [] and fresh.pending() == 1


def test_settling_needs_a_strictly_later_stamp_and_an_announcement_after() -> None:
    matcher = StampMatcher(["det", "depth"], anchor="det", in_order=True)
    matcher.add("depth", 10 * MS, "z10", now_s=0)
    (frame,) = matcher.add("det", 10 * MS, "d10", now_s=0)
    assert frame.complete
    assert matcher.add("det", 20 * MS, "d20", now_s=0) == []    # depth's newest is 10: not after 20
    gated = StampMatcher(["image", "objects"], anchor="image", announced_streams=["objects"])
    gated.announce(5 * MS)
    assert gated.add("image", 5 * MS, "i5", now_s=0) == []      # announced: its objects will come
    assert gated.add("image", 4 * MS, "i4", now_s=0)[0].untaken  # older, not announced: untaken
    assert gated.add("image", 7 * MS, "i7", now_s=0) == []      # newer than every announcement: it waits
    assert gated.pending() == 2


def test_announcements_are_remembered_up_to_four_times_the_bound() -> None:
    matcher = StampMatcher(["image", "objects"], anchor="image", announced_streams=["objects"], max_pending=1)
    for k in range(1, 6):
        matcher.announce(k * MS)                     # 5 announcements, 4 kept: 2..5
    (frame,) = matcher.add("image", 1 * MS, "i1", now_s=0)
    assert frame.untaken                             # 1 was forgotten: older than 5, not announced
    assert matcher.add("image", 2 * MS, "i2", now_s=0) == []   # 2 is remembered: its objects will come


def test_frame_gate_counts_passes_both_ways_and_skips_only_frames() -> None:
    gate = FrameGate(keep=2)
    gate.add_frame(1, "a")
    gate.add_frame(2, "b")
    assert gate.announce(1) == "a" and gate.announce(2) == "b" and gate.passed == 2
    for stamp in (10, 11, 12):                       # announcements overflow the buffer: not skipped frames
        gate.announce(stamp)
    assert gate.skipped == 0
