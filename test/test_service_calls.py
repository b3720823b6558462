"""common.call_service: an idempotent request whose answer never comes is sent again, a late answer to a
dropped attempt is not taken for the next one's, and the deadline holds.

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

    def __init__(self, answered: set[int]) -> None:
        self.answered = answered
        self.sent: list[Future] = []
        self.removed: list[Future] = []

    def call_async(self, request: object) -> Future:
        future = Future()
        if len(self.sent) in self.answered:
            future.set_result(("answer", len(self.sent), request))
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
