"""Pairing messages of several streams by their source camera stamp (message_filters is not in the wheels),
and gating a stream to the frames another node announces (FrameGate).

A frame is released as soon as every required stream has an item with its stamp,
or, partial, once it has waited `timeout_s` (arrival time, not stamp time, so a
replayed bag with old stamps behaves the same as a live camera). Buffers are
bounded: the oldest pending frame is released partial when `max_pending` is hit.
"""
from __future__ import annotations

import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any, Iterable


@dataclass
class MatchedFrame:
    stamp_ns: int
    items: dict[str, Any]
    complete: bool
    missing: list[str] = field(default_factory=list)


class StampMatcher:
    def __init__(self, streams: Iterable[str], required: Iterable[str] | None = None,
                 timeout_s: float = 0.5, max_pending: int = 30) -> None:
        self.streams = tuple(streams)
        self.required = tuple(required) if required is not None else self.streams
        unknown = set(self.required) - set(self.streams)
        if unknown:
            raise ValueError(f"required streams {sorted(unknown)} are not among {self.streams}")
        self.timeout_s = timeout_s
        self.max_pending = max_pending
        self._pending: OrderedDict[int, tuple[float, dict[str, Any]]] = OrderedDict()
        self._released: OrderedDict[int, None] = OrderedDict()  # recent stamps, to drop late duplicates
        self.released_complete = 0
        self.released_partial = 0
        self.dropped_late = 0

    def add(self, stream: str, stamp_ns: int, item: Any, now_s: float | None = None) -> list[MatchedFrame]:
        """Add one item; return the frames this completes (and any forced out by the bound)."""
        if stream not in self.streams:
            raise ValueError(f"unknown stream '{stream}' (known: {self.streams})")
        now_s = time.monotonic() if now_s is None else now_s
        if stamp_ns in self._released:
            self.dropped_late += 1
            return []
        arrived, items = self._pending.setdefault(stamp_ns, (now_s, {}))
        items[stream] = item
        out: list[MatchedFrame] = []
        if all(name in items for name in self.required):
            out.append(self._release(stamp_ns))
        while len(self._pending) > self.max_pending:
            out.append(self._release(next(iter(self._pending))))
        return out

    def expire(self, now_s: float | None = None) -> list[MatchedFrame]:
        """Release, partial, every pending frame that has waited longer than the timeout."""
        now_s = time.monotonic() if now_s is None else now_s
        stale = [s for s, (arrived, _) in self._pending.items() if now_s - arrived >= self.timeout_s]
        return [self._release(s) for s in sorted(stale)]

    def pending(self) -> int:
        return len(self._pending)

    def _release(self, stamp_ns: int) -> MatchedFrame:
        _, items = self._pending.pop(stamp_ns)
        missing = [name for name in self.streams if name not in items]
        complete = all(name in items for name in self.required)
        if complete:
            self.released_complete += 1
        else:
            self.released_partial += 1
        self._released[stamp_ns] = None
        while len(self._released) > 4 * self.max_pending:
            self._released.popitem(last=False)
        return MatchedFrame(stamp_ns, items, complete, missing)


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
