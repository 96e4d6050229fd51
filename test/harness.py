"""Integration-test harness: ROS domain allocation, a Probe node in the test process, process checks.

Used through the fixtures in conftest.py (read its docstring first). Every wait has
a timeout and fails with a message saying what did (not) arrive, so no test hangs.
Wait for the condition, not for the clock: Collector.wait_for / wait_quiet for messages,
Probe.wait_for_subscribers / wait_for_publishers for discovery, wait_until(condition, timeout, what)
for anything else (a file, a process gone, a page served), poll_until for a bounded retry loop.
"""
from __future__ import annotations

import fcntl
import os
import queue
import subprocess
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterable

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

DOMAIN_RANGE = range(10, 102)  # <= 101 keeps Fast DDS ports below the Linux ephemeral range
LOCK_DIR = Path("/tmp/roadsense-ros-domains")
# Probe subscriptions: reliable and deep, so a test sees every message a node sends.
PROBE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=500,
                       reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


class DomainLease:
    """A ROS_DOMAIN_ID no other test process on this machine holds (flock, freed when we exit)."""

    def __init__(self) -> None:
        LOCK_DIR.mkdir(parents=True, exist_ok=True)
        ids = list(DOMAIN_RANGE)
        start = os.getpid() % len(ids)  # different processes start at different ids
        for domain in ids[start:] + ids[:start]:
            handle = open(LOCK_DIR / f"{domain}.lock", "w")
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                handle.close()
                continue
            self.domain_id, self._handle = domain, handle
            return
        raise RuntimeError(f"every ROS domain in {DOMAIN_RANGE} is held by another test process")

    def release(self) -> None:
        fcntl.flock(self._handle, fcntl.LOCK_UN)
        self._handle.close()


class Collector:
    """Messages of one subscription; `transform` keeps something small instead of the message."""

    def __init__(self, topic: str, transform: Callable[[Any], Any] | None = None, keep: int | None = None) -> None:
        self.topic = topic
        self._transform = transform
        self._keep = keep
        self._cond = threading.Condition()
        self.items: list[Any] = []
        self.arrivals: list[float] = []  # time.monotonic() of each message
        self.infos: list[dict] = []      # rmw message info of each message (subscribe(..., info=True) only)
        self.count = 0

    def on_message(self, msg: Any) -> None:
        self._store(msg, None)

    def on_message_info(self, msg: Any, info: dict) -> None:
        self._store(msg, info)

    def _store(self, msg: Any, info: dict | None) -> None:
        item = self._transform(msg) if self._transform else msg
        with self._cond:
            self.count += 1
            self.items.append(item)
            self.arrivals.append(time.monotonic())
            if info is not None:
                self.infos.append(info)
            if self._keep is not None and len(self.items) > self._keep:
                del self.items[0], self.arrivals[0]
                if self.infos:
                    del self.infos[0]
            self._cond.notify_all()

    def wait_for(self, n: int = 1, timeout: float = 10.0) -> list[Any]:
        """Block until `n` messages in total have arrived; the items kept. AssertionError on timeout."""
        with self._cond:
            if not self._cond.wait_for(lambda: self.count >= n, timeout):
                raise AssertionError(f"{self.topic}: got {self.count} of {n} message(s) within {timeout} s")
            return list(self.items)

    def wait_until(self, predicate: Callable[[Any], bool], timeout: float = 10.0) -> Any:
        """Block until an item for which predicate(item) holds arrives (or has); that item. AssertionError
        on timeout, with the last items."""
        with self._cond:
            found: list[Any] = []

            def seen() -> bool:
                found[:] = [item for item in self.items if predicate(item)][:1]
                return bool(found)

            if not self._cond.wait_for(seen, timeout):
                raise AssertionError(f"{self.topic}: no message as expected within {timeout} s; "
                                     f"last: {self.items[-3:]}")
            return found[0]

    def wait_quiet(self, quiet_s: float, timeout: float = 30.0) -> list[Any]:
        """Block until no message has arrived for `quiet_s` (e.g. a finite source is done)."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                last = self.arrivals[-1] if self.arrivals else 0.0
                now = time.monotonic()
                if self.count and now - last >= quiet_s:
                    return list(self.items)
                if now >= deadline:
                    raise AssertionError(f"{self.topic}: still receiving (or nothing) after {timeout} s; "
                                         f"{self.count} message(s)")
                self._cond.wait(min(deadline - now, max(0.01, quiet_s - (now - last))))

    def first(self, timeout: float = 10.0) -> Any:
        return self.wait_for(1, timeout)[0]


class Probe:
    """An rclpy node in the test process, in its own Context on the test's domain, spun in a thread."""

    def __init__(self, domain_id: int, name: str = "probe") -> None:
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)  # leave Ctrl-C to pytest
        self.node: Node = rclpy.create_node(name, context=self.context)
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self.node)
        self._lock = threading.Lock()  # entity creation vs. the spin loop
        self._running = True
        self._thread = threading.Thread(target=self._spin, name="probe-spin", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while self._running and self.context.ok():
            with self._lock:
                self._executor.spin_once(timeout_sec=0.02)
            time.sleep(0)  # let the test thread take the lock

    def subscribe(self, topic: str, msg_type: type, *, qos: QoSProfile = PROBE_QOS,
                  transform: Callable[[Any], Any] | None = None, keep: int | None = None,
                  info: bool = False) -> Collector:
        """Collect messages of `topic` (all of them, or the last `keep`); with `info`, also each message's
        rmw message info in collector.infos (e.g. publication_sequence_number: how many messages the
        writer had published, counting those no reader got)."""
        collector = Collector(topic, transform, keep)
        callback = collector.on_message_info if info else collector.on_message
        with self._lock:
            collector.subscription = self.node.create_subscription(msg_type, topic, callback, qos)
        return collector

    def publisher(self, topic: str, msg_type: type, qos: QoSProfile = PROBE_QOS):
        with self._lock:
            return self.node.create_publisher(msg_type, topic, qos)

    def wait_for_subscribers(self, publisher, n: int = 1, timeout: float = 10.0) -> None:
        """Until `n` subscriptions have matched `publisher` (then a short settle for the other side)."""
        _poll(lambda: publisher.get_subscription_count() >= n, timeout,
              lambda: f"{publisher.topic_name}: {publisher.get_subscription_count()} of {n} subscriber(s)")
        time.sleep(0.3)

    def wait_for_publishers(self, topic: str, n: int = 1, timeout: float = 10.0) -> None:
        """Until `n` publishers of `topic` are discovered."""
        _poll(lambda: self.node.count_publishers(topic) >= n, timeout,
              lambda: f"{topic}: {self.node.count_publishers(topic)} of {n} publisher(s)")

    def set_parameters(self, node_name: str, values: dict[str, Any], timeout: float = 10.0) -> list[Any]:
        """Set parameters of a running node through its set_parameters service (as `ros2 param set`);
        returns one rcl_interfaces/SetParametersResult per value."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter

        with self._lock:
            client = self.node.create_client(SetParameters, f"/{node_name}/set_parameters")
        try:
            _poll(client.service_is_ready, timeout, lambda: f"/{node_name}/set_parameters: no service")
            request = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg()
                                                        for k, v in values.items()])
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:  # the same values again are harmless; an answer lost under load is not
                future = client.call_async(request)
                resend_at = min(time.monotonic() + RESEND_S, deadline)
                while not future.done() and time.monotonic() < resend_at:
                    time.sleep(0.05)
                if future.done():
                    return list(future.result().results)
                client.remove_pending_request(future)
            raise AssertionError(f"/{node_name}/set_parameters: no answer within {timeout} s")
        finally:
            with self._lock:
                self.node.destroy_client(client)

    def close(self) -> None:
        self._running = False
        self._thread.join(timeout=5.0)
        self._executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.context.try_shutdown()


RESEND_S = 2.0  # a service request that may be repeated is sent again when unanswered for this long


def _poll(condition: Callable[[], bool], timeout: float, describe: Callable[[], str],
          interval: float = 0.05) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() >= deadline:
            raise AssertionError(f"timed out after {timeout} s: {describe()}")
        time.sleep(interval)


def wait_until(condition: Callable[[], Any], timeout: float, what: str | Callable[[], str]) -> None:
    """Block until condition() is true, polling every 50 ms; AssertionError naming `what` after `timeout` s.

    The shared replacement for a fixed sleep: wait for the thing itself (a file, a process gone, a count),
    with a bound generous enough for a loaded machine."""
    _poll(condition, timeout, what if callable(what) else lambda: f"waiting for {what}")


def poll_until(condition: Callable[[], Any], timeout: float, interval: float = 0.05) -> bool:
    """Like wait_until, but returns whether condition() became true instead of raising (for retry loops)."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() >= deadline:
            return False
        time.sleep(interval)
    return True


def alive(pid: int) -> bool:
    """True if process `pid` exists and is not a zombie."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError, IndexError):
        return False
    return state != "Z"


def processes_in_groups(pgids: Iterable[int]) -> list[int]:
    """Live pids (not zombies) whose process group is one of `pgids`, from /proc."""
    wanted = set(pgids)
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except (FileNotFoundError, ProcessLookupError, IndexError):
            continue
        if fields[0] != "Z" and int(fields[2]) in wanted:  # state, ppid, pgrp
            found.append(int(entry.name))
    return found


def children_of(pid: int) -> list[int]:
    """Live pids (not zombies) whose parent is `pid`, from /proc."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except (FileNotFoundError, ProcessLookupError, IndexError):
                continue
            if fields[0] != "Z" and int(fields[1]) == pid:
                found.append(int(entry.name))
    return found


def start_logged(argv: list[str], **popen: Any) -> tuple[subprocess.Popen, "queue.Queue[str]"]:
    """Start a program with stdout + stderr read line by line into a queue (see wait_for_line)."""
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, **popen)
    lines: queue.Queue[str] = queue.Queue()
    threading.Thread(target=lambda: [lines.put(line) for line in proc.stdout], daemon=True).start()
    return proc, lines


def wait_for_line(lines: "queue.Queue[str]", text: str, timeout: float) -> list[str]:
    """The lines read up to and including the first one containing `text`; AssertionError on timeout."""
    seen: list[str] = []
    deadline = time.monotonic() + timeout
    while not any(text in line for line in seen):
        try:
            seen.append(lines.get(timeout=max(0.01, deadline - time.monotonic())))
        except queue.Empty:
            raise AssertionError(f"no line with {text!r} within {timeout} s: {''.join(seen)}") from None
    return seen


def node(executable: str, name: str | None = None, **fields: Any) -> dict[str, Any]:
    """One node entry of a graph: node("camera_node", parameters={...}, remaps={...})."""
    return {"name": name or executable, "executable": executable, **fields}
