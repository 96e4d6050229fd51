"""`perception diag` (commands/diag.py): the latest status of each node on /diagnostics, as a table or JSON."""
from __future__ import annotations

import argparse
import json
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from perception_nodes.commands.diag import cmd_diag


def status(name: str, level: int, message: str, p50: str) -> DiagnosticStatus:
    return DiagnosticStatus(level=bytes([level]), name=name, message=message, hardware_id="roadsense",
                            values=[KeyValue(key="processing p50 ms", value=p50)])


def test_diag_prints_the_latest_status_of_each_node(probe, ros_domain_id, capsys) -> None:
    pub = probe.publisher("/diagnostics", DiagnosticArray)
    stop = threading.Event()

    def publish() -> None:
        k = 0
        while not stop.is_set():
            pub.publish(DiagnosticArray(status=[status("sgdepth_node", 0, "ok", f"{100 + k}"),
                                                status("detection_node", 1, "processing p50 over the budget",
                                                       "700")]))
            k += 1
            time.sleep(0.2)

    thread = threading.Thread(target=publish, daemon=True)
    thread.start()
    try:
        args = argparse.Namespace(domain_id=ros_domain_id, seconds=2.5, topic="/diagnostics", json=True)
        code = cmd_diag(args)
    finally:
        stop.set()
        thread.join()
    got = json.loads(capsys.readouterr().out)
    assert code == 1  # one node is not OK
    assert got["detection_node"]["level"] == "WARN" and got["detection_node"]["values"]["processing p50 ms"] == "700"
    assert got["sgdepth_node"]["level"] == "OK" and int(got["sgdepth_node"]["values"]["processing p50 ms"]) > 100


def test_diag_says_when_nothing_reports(ros_domain_id, capsys) -> None:
    args = argparse.Namespace(domain_id=ros_domain_id, seconds=0.5, topic="/diagnostics", json=False)
    assert cmd_diag(args) == 2
    assert "nothing on /diagnostics" in capsys.readouterr().err
