"""Pairing messages of several streams by their source camera stamp (message_filters is not in the wheels),
and gating a stream to the frames another node announces (FrameGate).

A frame is released as soon as every required stream has an item with its stamp, or, partial, once it
is known that the missing items will never come, or once it has waited its timeout (arrival time, not
stamp time, so a replayed bag with old stamps behaves the same as a live camera). Two kinds of evidence
settle a missing item without waiting:
- in_order: each stream delivers stamps in increasing order (one publisher, one node working frame after
  frame), so a stream that has delivered a later stamp will never deliver this one (the stage skipped it);
- announce(): the leader's announcements (detection_node's frames_taken) say which frames the
  `announced_streams` will come for; a frame older than an announcement and not announced will not get them.
With an `anchor` stream (the one that defines the frames: the detections for the fusion, the camera image
for the HUD) a frame's clock starts when its anchor arrives, so partners that are faster than the anchor
wait for it as long as it takes, and the wait after the anchor is the timeout or, when a partner has
lately arrived later than that, 1.5x its largest recent lag (measured, also from items that came too late),
up to max_wait_s. The timeout is a safety net for a stream that stopped, not the pairing rule.
Buffers are bounded: the oldest pending frame is released partial when `max_pending` is hit.
"""
from __future__ import annotations

import time
from collections import OrderedDict, deque
from dataclasses import dataclass, field
from typing import Any, Iterable

LAG_WINDOW = 20      # recent lags behind the anchor kept per stream
LAG_MARGIN = 1.5     # the wait after the anchor: this times the largest recent lag (at least the timeout)
_UNKNOWN = -1 << 62  # newest stamp of a stream that has delivered nothing
RESTART_NS = 1_000_000_000  # in_order: a stamp this much older than the stream's newest starts it afresh


@dataclass
class MatchedFrame:
    stamp_ns: int
    items: dict[str, Any]
    complete: bool
    missing: list[str] = field(default_factory=list)
    untaken: bool = False     # the leader announced later frames, not this one
    timed_out: bool = False   # released by the clock (or the bound), not by evidence


@dataclass
class _Pending:
    items: dict[str, Any]
    clock_s: float | None     # when its wait started (None: its anchor has not come)


class StampMatcher:
    def __init__(self, streams: Iterable[str], required: Iterable[str] | None = None,
                 timeout_s: float = 0.5, max_pending: int = 30, anchor: str | None = None,
                 in_order: bool = False, announced_streams: Iterable[str] = (),
                 max_wait_s: float | None = None) -> None:
        self.streams = tuple(streams)
        self.required = tuple(required) if required is not None else self.streams
        self.announced_streams = tuple(announced_streams)
        unknown = (set(self.required) | set(self.announced_streams) | {anchor} - {None}) - set(self.streams)
        if unknown:
            raise ValueError(f"streams {sorted(unknown)} are not among {self.streams}")
        self.timeout_s = timeout_s
        self.max_wait_s = max(10.0 * timeout_s, 2.0) if max_wait_s is None else max_wait_s
        self.max_pending = max_pending
        self.anchor, self.in_order = anchor, in_order
        self._pending: OrderedDict[int, _Pending] = OrderedDict()
        self._released: OrderedDict[int, float | None] = OrderedDict()  # recent stamps -> anchor arrival
        self._newest = {name: _UNKNOWN for name in self.streams}
        self._announced: OrderedDict[int, None] = OrderedDict()
        self._lags: dict[str, deque] = {name: deque(maxlen=LAG_WINDOW) for name in self.streams}
        self.released_complete = 0
        self.released_partial = 0
        self.dropped_late = 0

    def add(self, stream: str, stamp_ns: int, item: Any, now_s: float | None = None) -> list[MatchedFrame]:
        """Add one item; return the frames it completes or settles (and any forced out by the bound)."""
        if stream not in self.streams:
            raise ValueError(f"unknown stream '{stream}' (known: {self.streams})")
        now_s = time.monotonic() if now_s is None else now_s
        self._note_stamp(stream, stamp_ns)
        if stamp_ns in self._released:
            self._note_lag(stream, self._released[stamp_ns], now_s)
            self.dropped_late += 1
            return []
        frame = self._pending.setdefault(stamp_ns, _Pending({}, None))
        frame.items[stream] = item
        if stream == self.anchor or (self.anchor is None and frame.clock_s is None):
            frame.clock_s = now_s
        elif frame.clock_s is not None:
            self._note_lag(stream, frame.clock_s, now_s)
        return self._settle()

    def announce(self, stamp_ns: int) -> list[MatchedFrame]:
        """The leader takes this frame: the announced streams will come for it, not for older unannounced ones."""
        self._announced[stamp_ns] = None
        while len(self._announced) > 4 * self.max_pending:
            self._announced.popitem(last=False)
        return self._settle()

    def expire(self, now_s: float | None = None) -> list[MatchedFrame]:
        """Release, partial, every pending frame that has waited longer than its wait."""
        now_s = time.monotonic() if now_s is None else now_s
        stale = [s for s, f in self._pending.items()
                 if f.clock_s is not None and now_s - f.clock_s >= self.wait_s(f.items)]
        return [self._release(s, timed_out=True) for s in sorted(stale)]

    def wait_s(self, items: dict[str, Any]) -> float:
        """How long a frame with these items waits after its clock started: the timeout, or longer when a
        missing stream has lately lagged more (LAG_MARGIN x its largest recent lag, at most max_wait_s)."""
        lags = [max(self._lags[name]) for name in self.streams if name not in items and self._lags[name]]
        return min(max([self.timeout_s] + [LAG_MARGIN * lag for lag in lags]), max(self.max_wait_s, self.timeout_s))

    def pending(self) -> int:
        return len(self._pending)

    def _note_stamp(self, stream: str, stamp_ns: int) -> None:
        """The stream's newest stamp. One far older than it means the source restarted (a replay looping, a
        clock reset): what the other streams delivered before says nothing about the new stamps."""
        newest = self._newest[stream]
        if newest != _UNKNOWN and stamp_ns < newest - RESTART_NS:
            self._newest = dict.fromkeys(self.streams, _UNKNOWN)
        self._newest[stream] = max(self._newest[stream], stamp_ns)

    def _note_lag(self, stream: str, anchor_arrival_s: float | None, now_s: float) -> None:
        if self.anchor is not None and stream != self.anchor and anchor_arrival_s is not None:
            self._lags[stream].append(now_s - anchor_arrival_s)

    def _untaken(self, stamp_ns: int) -> bool:
        return bool(self._announced) and stamp_ns not in self._announced and stamp_ns < next(reversed(self._announced))

    def _settled(self, stamp_ns: int, frame: _Pending, stream: str) -> bool:
        """Whether the frame has stream's item or it is known that it will never come."""
        return (stream in frame.items or (self.in_order and self._newest[stream] > stamp_ns)
                or (stream in self.announced_streams and self._untaken(stamp_ns)))

    def _settle(self) -> list[MatchedFrame]:
        out = []
        for stamp_ns in sorted(self._pending):
            frame = self._pending[stamp_ns]
            anchor_gone = self.anchor is not None and self.anchor not in frame.items \
                and self._settled(stamp_ns, frame, self.anchor)
            if (anchor_gone or all(name in frame.items for name in self.required)
                    or all(self._settled(stamp_ns, frame, name) for name in self.streams)):
                out.append(self._release(stamp_ns))
        while len(self._pending) > self.max_pending:
            out.append(self._release(next(iter(self._pending)), timed_out=True))
        return out

    def _release(self, stamp_ns: int, timed_out: bool = False) -> MatchedFrame:
        frame = self._pending.pop(stamp_ns)
        missing = [name for name in self.streams if name not in frame.items]
        complete = all(name in frame.items for name in self.required)
        if complete:
            self.released_complete += 1
        else:
            self.released_partial += 1
        self._released[stamp_ns] = frame.clock_s if self.anchor in frame.items else None
        while len(self._released) > 4 * self.max_pending:
            self._released.popitem(last=False)
        return MatchedFrame(stamp_ns, frame.items, complete, missing, untaken=self._untaken(stamp_ns),
                            timed_out=timed_out)


class FrameGate:
    """Passes on only the frames a leader announces (by stamp); frame and announcement in either order.

    Why: with every node taking its own latest frame, a slow node (detection) and a fast one (depth)
    end up with different frames, and few frames have all results. Followers behind this gate
    process exactly the leader's frames. The leader announces frames in stamp order, so frames older
    than an announcement will never be announced and are dropped. Both buffers keep the `keep` most
    recent stamps.
    """

    def __init__(self, keep: int = 10) -> None:
        self.keep = keep
        self._frames: OrderedDict[int, Any] = OrderedDict()
        self._announced: OrderedDict[int, None] = OrderedDict()
        self.passed = 0
        self.skipped = 0  # frames the leader did not take

    def add_frame(self, stamp_ns: int, item: Any) -> Any | None:
        """The item if its stamp was already announced, else None (it waits)."""
        if stamp_ns in self._announced:
            del self._announced[stamp_ns]
            self.passed += 1
            return item
        self._frames[stamp_ns] = item
        self._trim(self._frames, count_skipped=True)
        return None

    def announce(self, stamp_ns: int) -> Any | None:
        """The waiting item of this stamp, if any (else the announcement waits for it)."""
        for old in [s for s in self._frames if s < stamp_ns]:
            del self._frames[old]
            self.skipped += 1
        if stamp_ns in self._frames:
            self.passed += 1
            return self._frames.pop(stamp_ns)
        self._announced[stamp_ns] = None
        self._trim(self._announced)
        return None

    def _trim(self, buffer: OrderedDict, count_skipped: bool = False) -> None:
        while len(buffer) > self.keep:
            buffer.popitem(last=False)
            self.skipped += count_skipped
