"""A small client of managed nodes' lifecycle services (`<node>/get_state`, `<node>/change_state`).

`perception launch` drives its graph's managed nodes with it (core/launcher.py takes it as `lifecycle=`,
duck-typed, so the core imports no rclpy); the tests walk nodes through their transitions with it.
Its own Context on the given domain, no background thread: each call spins until its answer comes, the
timeout passes or `alive()` says the node's process is gone.

A change_state answer can be lost: Fast DDS drops a service's response when the node has not yet matched the
client's reply reader ("failed to send response (timeout): client will not receive response", seen under
load at start-up). So while no answer has come, the node's state is asked every CONFIRM_S; the goal state
reached counts as done. get_state, which may be repeated, is asked again when unanswered for 2 CONFIRM_S.

    client = LifecycleClient(domain_id=7)
    client.wait_ready("/sgdepth_node", timeout=60)
    client.change_state("/sgdepth_node", "configure", timeout=120)   # True, False (refused / failed), None
    client.get_state("/sgdepth_node")                                  # 'inactive'
    client.close()
"""
from __future__ import annotations

import os
import time
from typing import Callable

import rclpy
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from perception_nodes.core.launcher import GOALS

# The transitions by label (lifecycle_msgs/Transition); "shutdown" is valid from every primary state.
# GOALS: the primary state each leads to.
TRANSITIONS = tuple(GOALS)
POLL_S = 0.05
CONFIRM_S = 1.0  # without an answer, how often change_state asks the node's state


class LifecycleClient:
    def __init__(self, domain_id: int | None = None, name: str = "perception_lifecycle") -> None:
        if domain_id is None and os.environ.get("ROS_DOMAIN_ID", "").isdigit():
            domain_id = int(os.environ["ROS_DOMAIN_ID"])
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.context)
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self.node)
        self._clients: dict[tuple[str, str], object] = {}

    def _client(self, fqn: str, kind: type, service: str):
        key = (fqn, service)
        if key not in self._clients:
            self._clients[key] = self.node.create_client(kind, f"{fqn.rstrip('/')}/{service}")
        return self._clients[key]

    def wait_ready(self, fqn: str, timeout: float, alive: Callable[[], bool] | None = None) -> bool:
        """True once the node's change_state and get_state services are there; False on timeout / death."""
        clients = (self._client(fqn, ChangeState, "change_state"), self._client(fqn, GetState, "get_state"))
        deadline = time.monotonic() + timeout
        while not all(c.service_is_ready() for c in clients):
            if time.monotonic() >= deadline or (alive is not None and not alive()):
                return False
            self._executor.spin_once(timeout_sec=POLL_S)
        return True

    def _call(self, client, request, timeout: float, alive: Callable[[], bool] | None,
              settled: "_StateWatch | None" = None, resend_s: float | None = None):
        """The service's response; None on timeout or death. `settled()`, asked between spins, may end the
        wait early with a value of its own (not None). `resend_s` (a request that may be repeated): sent
        again when unanswered for that long."""
        if not client.service_is_ready() and not client.wait_for_service(timeout_sec=min(timeout, 5.0)):
            return None
        future, sent_at = client.call_async(request), time.monotonic()
        deadline = sent_at + timeout
        try:
            while not future.done():
                now = time.monotonic()
                if now >= deadline or (alive is not None and not alive()):
                    return None
                outcome = settled() if settled is not None else None
                if outcome is not None:
                    return outcome
                if resend_s is not None and now - sent_at >= resend_s:  # its answer was lost
                    _drop(client, future)
                    future, sent_at = client.call_async(request), now
                self._executor.spin_once(timeout_sec=POLL_S)
            return future.result()
        finally:
            _drop(client, future)
            if settled is not None:
                settled.close()

    def get_state(self, fqn: str, timeout: float = 5.0, alive: Callable[[], bool] | None = None) -> str | None:
        """The node's state label ('unconfigured', 'inactive', 'active', 'finalized'); None without answer."""
        response = self._call(self._client(fqn, GetState, "get_state"), GetState.Request(), timeout, alive,
                              resend_s=2 * CONFIRM_S)
        return None if response is None else response.current_state.label

    def change_state(self, fqn: str, transition: str, timeout: float = 30.0,
                     alive: Callable[[], bool] | None = None) -> bool | None:
        """Ask for `transition` (a label of TRANSITIONS): True done, False refused or failed, None no answer."""
        if transition not in TRANSITIONS:
            raise ValueError(f"unknown transition '{transition}' (one of {', '.join(TRANSITIONS)})")
        request = ChangeState.Request(transition=Transition(label=transition))
        response = self._call(self._client(fqn, ChangeState, "change_state"), request, timeout, alive,
                              _StateWatch(self._client(fqn, GetState, "get_state"), GOALS[transition]))
        return None if response is None else bool(response.success)

    def close(self) -> None:
        self._executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.context.try_shutdown()


def _drop(client, future) -> None:
    """Forget a request whose answer is no longer waited for."""
    if not future.done():
        future.cancel()
        client.remove_pending_request(future)


class _StateWatch:
    """change_state's `settled`: asks get_state every CONFIRM_S (one request out at a time, one unanswered
    for 2 CONFIRM_S replaced) and gives a ChangeState response with success once the node is in `goal`."""

    def __init__(self, client, goal: str) -> None:
        self.client, self.goal = client, goal
        self.started = time.monotonic()
        self.future, self.sent_at = None, 0.0

    def __call__(self) -> object:
        now = time.monotonic()
        if self.future is not None and self.future.done():
            answer, self.future = self.future.result(), None
            if answer is not None and answer.current_state.label == self.goal:
                return ChangeState.Response(success=True)
        if self.future is not None and now - self.sent_at > 2 * CONFIRM_S:  # its answer was lost too
            self.close()
        if self.future is None and now - self.started >= CONFIRM_S:
            self.future, self.sent_at = self.client.call_async(GetState.Request()), now
        return None

    def close(self) -> None:
        if self.future is not None:
            _drop(self.client, self.future)
            self.future = None
