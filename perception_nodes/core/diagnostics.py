"""A node's health, as ROS diagnostics report it (diagnostic_updater has no wheel here): numpy-free, rclpy-free.

NodeHealth counts what the node saw and did over a sliding window: frames in (the input rate), frames
processed with their processing time, frames skipped, the last error; report() turns that into one
status in diagnostic_msgs' terms, the way Autoware's perception nodes report:
- ERROR  the processing time p50 is over error_ratio x the budget, or the last error is recent;
- WARN   p50 over the budget (warn_ratio x), or its max over error_ratio x;
- STALE  inputs came before but none for stale_s;
- OK     otherwise, also before the first input (the message says it is waiting).
The values are strings (DiagnosticStatus.values are KeyValue string pairs), in a fixed order.
Thread-safe: a node may count from its own thread (bag_player's playback) while the executor reports.
"""
from __future__ import annotations

import threading
import time
from collections import deque
from dataclasses import dataclass, field

OK, WARN, ERROR, STALE = 0, 1, 2, 3  # diagnostic_msgs/DiagnosticStatus levels
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR", STALE: "STALE"}


@dataclass(frozen=True)
class HealthLimits:
    budget_ms: float = 0.0      # processing time a frame may take; 0 = no budget (never WARN / ERROR for time)
    warn_ratio: float = 1.0     # p50 over warn_ratio x budget -> WARN
    error_ratio: float = 2.0    # p50 over error_ratio x budget -> ERROR (its max over it -> WARN)
    stale_s: float = 3.0        # no input for this long after the first -> STALE
    window_s: float = 10.0      # the figures cover this much of the recent past
    error_hold_s: float = 10.0  # an error keeps the status at ERROR this long


@dataclass
class HealthReport:
    level: int
    message: str
    values: list[tuple[str, str]] = field(default_factory=list)

    @property
    def level_name(self) -> str:
        return LEVEL_NAMES[self.level]


def _percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    rank = q / 100.0 * (len(ordered) - 1)
    low = int(rank)
    high = min(low + 1, len(ordered) - 1)
    return ordered[low] + (ordered[high] - ordered[low]) * (rank - low)


class NodeHealth:
    """What one node saw and did; `clock` is monotonic seconds (tests pass their own)."""

    def __init__(self, limits: HealthLimits = HealthLimits(), clock=time.monotonic) -> None:
        self.limits, self.clock = limits, clock
        self._inputs: deque[float] = deque()
        self._processing: deque[tuple[float, float]] = deque()  # (when, ms)
        self.frames_in = self.processed = self.skipped = 0
        self.last_error: tuple[float, str] | None = None
        self.last_input: float | None = None
        self.info: dict[str, str] = {}  # constant facts: weights file, back-end, ...
        self.skipped_source = None      # a callable counting the skipped frames elsewhere (a follower's gate)
        self._lock = threading.Lock()

    def frame_in(self) -> None:
        with self._lock:
            self.frames_in += 1
            self.last_input = self.clock()
            self._inputs.append(self.last_input)

    def done(self, processing_ms: float) -> None:
        with self._lock:
            self.processed += 1
            self._processing.append((self.clock(), float(processing_ms)))

    def skip(self, frames: int = 1) -> None:
        with self._lock:
            self.skipped += frames

    def error(self, text: str) -> None:
        with self._lock:
            self.last_error = (self.clock(), text)

    def report(self) -> HealthReport:
        with self._lock:
            return self._report()

    def _report(self) -> HealthReport:
        now = self.clock()
        self._forget(now)
        times = [ms for _, ms in self._processing]
        level, message = self._judge(now, times)
        values = [("processing p50 ms", f"{_percentile(times, 50):.1f}" if times else "-"),
                  ("processing max ms", f"{max(times):.1f}" if times else "-"),
                  ("budget ms", f"{self.limits.budget_ms:g}" if self.limits.budget_ms else "none"),
                  ("input rate hz", f"{self._rate():.2f}"),
                  ("frames in", str(self.frames_in)), ("frames processed", str(self.processed)),
                  ("frames skipped", str(self.skipped + (self.skipped_source() if self.skipped_source else 0))),
                  ("last input s ago", f"{now - self.last_input:.1f}" if self.last_input is not None else "never"),
                  ("last error", self.last_error[1] if self.last_error else "none"),
                  *self.info.items()]
        return HealthReport(level, message, values)

    # ------------------------------------------------------------------------------------------
    def _forget(self, now: float) -> None:
        horizon = now - self.limits.window_s
        while self._inputs and self._inputs[0] < horizon:
            self._inputs.popleft()
        while self._processing and self._processing[0][0] < horizon:
            self._processing.popleft()

    def _rate(self) -> float:
        if len(self._inputs) < 2:
            return 0.0
        span = self._inputs[-1] - self._inputs[0]
        return (len(self._inputs) - 1) / span if span > 0 else 0.0

    def _judge(self, now: float, times: list[float]) -> tuple[int, str]:
        limits = self.limits
        if self.last_error and now - self.last_error[0] < limits.error_hold_s:
            return ERROR, f"error: {self.last_error[1]}"
        if self.last_input is None:
            return OK, "waiting for input"
        if now - self.last_input >= limits.stale_s:
            return STALE, f"no input for {now - self.last_input:.1f} s"
        if limits.budget_ms and times:
            p50, worst = _percentile(times, 50), max(times)
            if p50 > limits.error_ratio * limits.budget_ms:
                return ERROR, (f"processing p50 {p50:.0f} ms over {limits.error_ratio:g}x the "
                               f"{limits.budget_ms:g} ms budget")
            if p50 > limits.warn_ratio * limits.budget_ms:
                return WARN, f"processing p50 {p50:.0f} ms over the {limits.budget_ms:g} ms budget"
            if worst > limits.error_ratio * limits.budget_ms:
                return WARN, f"processing max {worst:.0f} ms over {limits.error_ratio:g}x the budget"
        return OK, "ok"
