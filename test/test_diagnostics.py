"""core/diagnostics.py: a node's health judged from its window of inputs, processing times and errors."""
from __future__ import annotations

import time

from perception_msgs.msg import DetectionArray

from perception_nodes.core.diagnostics import ERROR, OK, STALE, WARN, HealthLimits, NodeHealth


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def health(**limits) -> tuple[NodeHealth, Clock]:
    clock = Clock()
    return NodeHealth(HealthLimits(**limits), clock=clock), clock


def feed(node: NodeHealth, clock: Clock, times_ms: list[float], period_s: float = 0.1) -> None:
    for ms in times_ms:
        node.frame_in()
        node.done(ms)
        clock.now += period_s


def values(report) -> dict[str, str]:
    return dict(report.values)


def test_ok_before_any_input_then_the_figures_of_the_window() -> None:
    node, clock = health(budget_ms=100.0)
    first = node.report()
    assert (first.level, first.message) == (OK, "waiting for input")
    assert values(first)["last input s ago"] == "never" and values(first)["processing p50 ms"] == "-"
    feed(node, clock, [40.0, 50.0, 60.0, 70.0, 80.0])
    node.skip(3)
    report = node.report()
    assert report.level == OK and report.level_name == "OK"
    got = values(report)
    assert got["processing p50 ms"] == "60.0" and got["processing max ms"] == "80.0"
    assert got["input rate hz"] == "10.00" and got["frames in"] == "5" and got["frames skipped"] == "3"
    assert list(got)[:3] == ["processing p50 ms", "processing max ms", "budget ms"]


def test_the_budget_sets_warn_and_error() -> None:
    node, clock = health(budget_ms=100.0)
    feed(node, clock, [90.0] * 9 + [250.0])
    assert node.report().level == WARN and "max 250 ms" in node.report().message   # one slow frame
    feed(node, clock, [150.0] * 20)
    assert node.report().level == WARN and "p50 150 ms over the 100 ms budget" in node.report().message
    feed(node, clock, [260.0] * 40)
    assert node.report().level == ERROR
    unbudgeted, clock2 = health()
    feed(unbudgeted, clock2, [5000.0] * 5)
    assert unbudgeted.report().level == OK and values(unbudgeted.report())["budget ms"] == "none"


def test_the_window_forgets_old_frames() -> None:
    node, clock = health(budget_ms=100.0, window_s=5.0, stale_s=60.0)
    feed(node, clock, [300.0] * 10)
    assert node.report().level == ERROR
    clock.now += 6.0
    feed(node, clock, [50.0] * 3)
    assert node.report().level == OK and values(node.report())["processing max ms"] == "50.0"


def test_stale_input_and_errors() -> None:
    node, clock = health(stale_s=2.0, error_hold_s=5.0)
    feed(node, clock, [10.0])
    clock.now += 2.5
    stale = node.report()
    assert stale.level == STALE and stale.message.startswith("no input for 2.")
    node.error("bad image on /camera/image_raw")
    assert node.report().level == ERROR and "bad image" in node.report().message
    clock.now += 6.0
    assert node.report().level == STALE and values(node.report())["last error"] == "bad image on /camera/image_raw"
    node.info["weights"] = "yolov5_synth.pt"
    assert values(node.report())["weights"] == "yolov5_synth.pt"


def test_a_node_reports_its_health_on_diagnostics(probe, ros_graph) -> None:
    """distance_node fed detections: OK under its budget, ERROR (p50 over 2x) with a budget below its time."""
    from diagnostic_msgs.msg import DiagnosticArray

    from test_fusion_nodes import detections, distance_graph

    def statuses_of(budget_ms: float) -> list:
        def summary(array: DiagnosticArray) -> list:
            return [(s.name, s.level[0], s.message, {v.key: v.value for v in s.values}) for s in array.status]

        reports = probe.subscribe("/diagnostics", DiagnosticArray, transform=summary)
        det = probe.publisher("/perception/detections", DetectionArray)
        launcher = ros_graph(distance_graph(use_lanes=False, sync_timeout_s=0.05, diagnostics_budget_ms=budget_ms))
        assert launcher.wait_for_log("distance", "fusing with", timeout=30), launcher.logs("distance")
        probe.wait_for_subscribers(det, timeout=20)
        for k in range(5):
            det.publish(detections(k))
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:  # until a report counts every frame
            got = [s for batch in reports.items for s in batch if s[0] == "/distance"]
            if got and got[-1][3]["frames processed"] == "5":
                launcher.stop()
                return got
            time.sleep(0.2)
        raise AssertionError(f"no report with 5 frames: {reports.items[-3:]}")

    ok = statuses_of(1000.0)[-1]
    assert ok[1] == OK and ok[3]["frames in"] == "5" and ok[3]["budget ms"] == "1000" and ok[3]["last error"] == "none"
    slow = statuses_of(0.0001)[-1]
    assert slow[1] == ERROR and "over 2x the 0.0001 ms budget" in slow[2]
