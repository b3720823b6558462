"""common.call_service: an idempotent request whose answer never comes is sent again, a late answer to a
dropped attempt is not taken for the next one's, and the deadline holds. cbha run's trajectory start (not
idempotent) is sent again only when no start was seen on the setpoint stream.

Truth: a scripted client whose server answers only the attempts it is told to (the lost response of a
server whose response writer has not yet matched the client's reader), counted call by call.
"""

from __future__ import annotations

import time

import pytest
from rclpy.task import Future

from cbha_kinematics.nodes.common import call_service


class ScriptedClient:
    """call_async -> a Future answered at once for the attempts in ``answered`` (0-based), never otherwise."""

    srv_name = "/cbha/test_node/get_parameters"

    def __init__(self, answered: set[int], response=lambda attempt, request: ("answer", attempt, request)):
        self.answered, self.response = answered, response
        self.sent: list[Future] = []
        self.removed: list[Future] = []

    def call_async(self, request: object) -> Future:
        future = Future()
        if len(self.sent) in self.answered:
            future.set_result(self.response(len(self.sent), request))
        self.sent.append(future)
        return future

    def remove_pending_request(self, future: Future) -> None:
        self.removed.append(future)


def wait(predicate, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not predicate() and time.monotonic() < deadline:
        time.sleep(0.001)
    return predicate()


def test_an_answered_request_is_sent_once():
    client = ScriptedClient(answered={0})
    assert call_service(client, "req", wait, timeout_s=1.0, resend_after_s=0.05) == ("answer", 0, "req")
    assert len(client.sent) == 1 and client.removed == []


def test_an_unanswered_request_is_sent_again_and_the_lost_attempts_are_dropped():
    client = ScriptedClient(answered={2})
    start = time.monotonic()
    assert call_service(client, "req", wait, timeout_s=5.0, resend_after_s=0.05) == ("answer", 2, "req")
    elapsed = time.monotonic() - start
    assert len(client.sent) == 3
    assert client.removed == client.sent[:2]  # the two unanswered futures, not the answered one
    assert 0.1 <= elapsed < 1.0  # two resend periods waited, not the whole timeout


@pytest.mark.parametrize("timeout_s, resend_s, attempts", [(0.25, 0.1, 3), (0.1, 0.5, 1)])
def test_no_answer_within_the_timeout_is_none_after_the_timeout(timeout_s, resend_s, attempts):
    client = ScriptedClient(answered=set())
    start = time.monotonic()
    assert call_service(client, "req", wait, timeout_s=timeout_s, resend_after_s=resend_s) is None
    elapsed = time.monotonic() - start
    assert timeout_s <= elapsed < timeout_s + 0.2  # the last attempt is cut at the deadline
    assert len(client.sent) == attempts and client.removed == client.sent


class SetpointStub:
    """The fields of a TrajectorySetpoint that the observer reads."""

    def __init__(self, name: str, trajectory_time: float) -> None:
        self.trajectory_name, self.trajectory_time = name, trajectory_time


def observer_with(client: ScriptedClient, on_call=None, monkeypatch=None):
    """cbha run's Observer without its rclpy node: the scripted start client, spinning = sleeping."""
    from std_srvs.srv import Trigger

    from cbha_kinematics.cli.run_command import Observed, Observer
    from cbha_kinematics.nodes import common

    monkeypatch.setattr(common, "SERVICE_RESEND_AFTER_S", 0.05)
    observer = object.__new__(Observer)
    observer.seen, observer.recording_errors, observer._trigger = Observed(), False, Trigger
    observer._spin_once = lambda timeout_s: time.sleep(min(timeout_s, 0.002))
    if on_call is not None:
        sent = client.call_async
        client.call_async = lambda request: (on_call(observer, len(client.sent)), sent(request))[1]
    observer.start_client = client
    return observer


def test_cbha_run_start_answered_after_a_lost_answer_is_sent_again(monkeypatch):
    from std_srvs.srv import Trigger

    started = Trigger.Response(success=True, message="started circle")
    client = ScriptedClient({1}, lambda _attempt, _request: started)
    observer = observer_with(client, monkeypatch=monkeypatch)
    observer._on_setpoint(SetpointStub("waypoints", 2.0))  # a held end before the call: not a start
    ok, message = observer.call_start(timeout_s=2.0)
    assert (ok, message) == (True, "started circle") and len(client.sent) == 2
    assert client.removed == client.sent[:1]


def test_cbha_run_start_served_but_unanswered_is_not_sent_twice(monkeypatch):
    def serve(observer, attempt):  # the node starts the trajectory; its first setpoint comes back
        observer._on_setpoint(SetpointStub("circle", 0.01))

    client = ScriptedClient(answered=set())
    observer = observer_with(client, serve, monkeypatch)
    observer._on_setpoint(SetpointStub("waypoints", 2.0))
    observer._on_setpoint(SetpointStub("waypoints", 2.0))  # held end: the same time again, no start
    ok, message = observer.call_start(timeout_s=2.0)
    assert ok and "'circle'" in message and "answer lost" in message
    assert len(client.sent) == 1  # not restarted by a second request


def test_cbha_run_start_never_answered_nor_seen_fails_after_the_timeout(monkeypatch):
    client = ScriptedClient(answered=set())
    observer = observer_with(client, monkeypatch=monkeypatch)
    observer._on_setpoint(SetpointStub("waypoints", 2.0))
    ok, message = observer.call_start(timeout_s=0.3)
    assert not ok and "no answer" in message and len(client.sent) >= 3
