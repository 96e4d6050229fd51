"""A bounded load test of the live page over loopback (`perception bench live-page`): MJPEG streams held
open while a burst of requests, all started at once, hits /healthz, /, /frame.jpg and /scene.json.
Every request's answer (status, or the error in its place) and time is kept; nothing here runs longer
than its timeouts."""
from __future__ import annotations

import contextlib
import http.client
import socket
import threading
import time
from collections import Counter
from typing import Any, Callable

import numpy as np

from perception_nodes.bag.results import percentiles

PATHS = ("/healthz", "/", "/frame.jpg", "/scene.json")


def timed_get(host: str, port: int, path: str, timeout_s: float) -> tuple[int | str, float]:
    """(HTTP status, or the error's name when none came; milliseconds to the end of the body)."""
    started = time.perf_counter()
    connection = http.client.HTTPConnection(host, port, timeout=timeout_s)
    try:
        connection.request("GET", path)
        response = connection.getresponse()
        response.read()
        status: int | str = response.status
    except (OSError, http.client.HTTPException) as error:
        status = type(error).__name__
    finally:
        connection.close()
    return status, (time.perf_counter() - started) * 1e3


def read_part(response: http.client.HTTPResponse) -> bytes:
    """One JPEG of a multipart/x-mixed-replace MJPEG response."""
    if response.readline().strip() != b"--frame":
        raise http.client.HTTPException("MJPEG part without its boundary")
    length = 0
    while line := response.readline().strip():
        key, _, value = line.decode().partition(":")
        if key.lower() == "content-length":
            length = int(value)
    body = response.read(length)
    response.readline()
    return body


class StreamClient(threading.Thread):
    """One MJPEG viewer: counts the frames it gets until close()."""

    def __init__(self, host: str, port: int, timeout_s: float) -> None:
        super().__init__(name="mjpeg-client", daemon=True)
        self.connection = http.client.HTTPConnection(host, port, timeout=timeout_s)
        self.status: int | str = "no answer"
        self.frames = 0
        self.first_frame = threading.Event()
        self._closing = threading.Event()
        self._socket: socket.socket | None = None

    def run(self) -> None:
        try:
            self.connection.request("GET", "/stream.mjpg")
            self._socket = self.connection.sock  # the response reads it on after the connection lets go of it
            response = self.connection.getresponse()
            self.status = response.status
            if response.status != 200:
                response.read()
                return
            while not self._closing.is_set():
                read_part(response)
                self.frames += 1
                self.first_frame.set()
        except (OSError, http.client.HTTPException, ValueError) as error:
            if not self._closing.is_set():
                self.status = f"{self.status} then {type(error).__name__}"
        finally:
            self.first_frame.set()  # a stream that failed does not keep the test waiting

    def close(self) -> None:
        self._closing.set()
        if self._socket is not None:  # wakes a read that waits for the next frame
            with contextlib.suppress(OSError):
                self._socket.shutdown(socket.SHUT_RDWR)
        self.connection.close()
        self.join(timeout=5.0)


def _burst(host: str, port: int, requests: int, timeout_s: float) -> list[tuple[str, int | str, float]]:
    """`requests` GETs started together (one thread each, released by a barrier): (path, status, ms)."""
    results: list[tuple[str, int | str, float]] = []
    lock = threading.Lock()
    barrier = threading.Barrier(requests, timeout=60.0)

    def one(index: int) -> None:
        path = PATHS[index % len(PATHS)]
        barrier.wait()
        status, ms = timed_get(host, port, path, timeout_s)
        with lock:
            results.append((path, status, ms))

    threads = [threading.Thread(target=one, args=(i,), daemon=True) for i in range(requests)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=timeout_s + 65.0)
    return results


def feed(update: Callable[[np.ndarray], None], frames: list[np.ndarray], fps: float,
         stop: threading.Event) -> threading.Thread:
    """A thread that hands `frames` over to the page in turn at `fps`, as gui_node does, until `stop`."""

    def run() -> None:
        index = 0
        while not stop.wait(1.0 / fps):
            update(frames[index % len(frames)])
            index += 1

    thread = threading.Thread(target=run, name="hud-feed", daemon=True)
    thread.start()
    return thread


def run_load(host: str, port: int, streams: int = 8, requests: int = 200, timeout_s: float = 10.0,
             probe_extra_stream: bool = True) -> dict[str, Any]:
    """Hold `streams` MJPEG streams open and fire the burst; with probe_extra_stream (`streams` is the page's
    stream cap) one stream more, which must be refused at once. The figures as a dict."""
    viewers = [StreamClient(host, port, timeout_s) for _ in range(streams)]
    for viewer in viewers:
        viewer.start()
    for viewer in viewers:
        viewer.first_frame.wait(timeout_s)
    frames_before = [v.frames for v in viewers]
    started = time.perf_counter()
    results = _burst(host, port, requests, timeout_s)
    burst_s = time.perf_counter() - started
    extra_status = timed_get(host, port, "/stream.mjpg", timeout_s)[0] if probe_extra_stream else "not tried"
    stream_rows = [{"status": v.status, "frames_during_burst": v.frames - before}
                   for v, before in zip(viewers, frames_before)]
    for viewer in viewers:
        viewer.close()
    times = [ms for _, _, ms in results]
    answered = [r for r in results if isinstance(r[1], int)]
    return {"streams": stream_rows, "extra_stream_status": extra_status, "requests": requests,
            "answered": len(answered), "ok": sum(1 for r in answered if r[1] == 200),
            "statuses": dict(Counter(str(r[1]) for r in results)), "burst_s": burst_s,
            "latency_ms": {**percentiles(times), "max": max(times, default=float("nan"))},
            "by_path": {p: {**percentiles([ms for path, _, ms in results if path == p]),
                            "max": max((ms for path, _, ms in results if path == p), default=float("nan"))}
                        for p in PATHS}}
