"""The live page can't be locked out (issue 28, item 4): MJPEG streams have their own cap and never hold up
/healthz, /, /frame.jpg or /scene.json; a burst waits in the listen backlog instead of being refused; idle
streams end and free their slot; a non-loopback address is warned about. Loopback only; no timing
assertions beyond generous bounds (the figures are `perception bench live-page`'s)."""
from __future__ import annotations

import http.client
import threading
import time

import numpy as np
import pytest

from perception_nodes.hud import live
from perception_nodes.hud.live import LiveServer, exposure_warning, is_loopback
from perception_nodes.hud.loadtest import StreamClient, feed, read_part, run_load, timed_get

HOST = "127.0.0.1"
PAGE_PATHS = ("/healthz", "/", "/frame.jpg", "/scene.json")


def _frame(value: int) -> np.ndarray:
    return np.full((72, 128, 3), value, np.uint8)


@pytest.fixture
def server():
    servers: list[LiveServer] = []

    def start(**kwargs) -> LiveServer:
        instance = LiveServer(0, HOST, **kwargs)
        instance.start()
        instance.update(_frame(30))
        servers.append(instance)
        return instance

    yield start
    for instance in servers:
        instance.stop()


def _streams(page: LiveServer, n: int) -> list[StreamClient]:
    viewers = [StreamClient(HOST, page.port, timeout_s=10.0) for _ in range(n)]
    for viewer in viewers:
        viewer.start()
    for viewer in viewers:
        assert viewer.first_frame.wait(10.0) and viewer.frames >= 1, viewer.status
    return viewers


def test_eight_open_streams_leave_every_page_path_answered(server) -> None:
    page = server()  # the defaults: 8 streams, 8 other requests at once
    stop = threading.Event()
    feed(page.update, [_frame(30), _frame(200)], 5.0, stop)  # as gui_node does: the streams keep sending
    viewers = _streams(page, 8)
    try:
        for path in PAGE_PATHS:
            status, ms = timed_get(HOST, page.port, path, timeout_s=10.0)
            assert status == 200 and ms < 5000, (path, status, ms)
        assert timed_get(HOST, page.port, "/stream.mjpg", timeout_s=10.0)[0] == 503  # the ninth
        seen = [v.frames for v in viewers]
        deadline = time.monotonic() + 10.0
        while any(v.frames <= n for v, n in zip(viewers, seen)) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert all(v.frames > n for v, n in zip(viewers, seen))  # still streaming
    finally:
        stop.set()
        for viewer in viewers:
            viewer.close()
    assert all(v.status == 200 for v in viewers), [v.status for v in viewers]


def test_a_burst_waits_in_the_backlog_instead_of_being_refused(server) -> None:
    page = server(max_clients=1, max_streams=1)  # one request at a time: the rest queue
    assert page._server.request_queue_size >= 128
    figures = run_load(HOST, page.port, streams=1, requests=60, timeout_s=20.0)
    assert figures["answered"] == figures["ok"] == 60, figures["statuses"]
    assert figures["streams"][0]["status"] == 200 and figures["extra_stream_status"] == 503


def test_an_idle_stream_ends_and_frees_its_slot(server) -> None:
    page = server(max_streams=1, stream_idle_s=0.5)
    connection = http.client.HTTPConnection(HOST, page.port, timeout=10)
    try:
        connection.request("GET", "/stream.mjpg")
        response = connection.getresponse()
        read_part(response)  # the one frame there is; no new one comes
        started = time.monotonic()
        assert response.read() == b""  # the server ends the stream
        assert time.monotonic() - started < 8.0
    finally:
        connection.close()
    deadline = time.monotonic() + 5.0  # the slot is free again
    while page._streams._value == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    viewers = _streams(page, 1)
    viewers[0].close()
    assert viewers[0].status == 200


def test_non_loopback_addresses_are_warned_about(server, monkeypatch: pytest.MonkeyPatch,
                                                  capsys: pytest.CaptureFixture) -> None:
    assert all(is_loopback(h) for h in ("127.0.0.1", "127.0.1.1", "::1", "localhost"))
    assert not any(is_loopback(h) for h in ("0.0.0.0", "", "::", "192.168.1.20", "my-car.local"))
    assert exposure_warning("127.0.0.1") == ""
    assert "listens on every interface" in exposure_warning("") and "no authentication" in exposure_warning("0.0.0.0")
    server()
    assert capsys.readouterr().err == ""  # loopback: quiet
    monkeypatch.setattr(live, "is_loopback", lambda host: False)  # still bound to loopback, as if it were not
    server()
    assert "warning: the live page listens on 127.0.0.1" in capsys.readouterr().err


def test_the_bench_command_runs(capsys: pytest.CaptureFixture, tmp_path) -> None:
    from perception_nodes.cli import main

    code = main(["bench", "live-page", "--streams", "2", "--requests", "20", "--json", str(tmp_path / "f.json")])
    out = capsys.readouterr().out
    assert code == 0 and "answered 20 of 20" in out and "stream 3: 503" in out and "p95 ms" in out
