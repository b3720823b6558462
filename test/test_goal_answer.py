"""A FollowTipTrajectory goal whose acceptance answer is lost: ``common.GoalSender`` (used by `cbha send` and
the tests' ``Client.send``) against a real trajectory_node whose goal responses are dropped on purpose.

Fast DDS can drop a response right after discovery (docs/reliability.md). Fault injection: rclpy's action
server sends each goal response through ``_rclpy.ActionServer.send_goal_response``; it is replaced here (this
process only) by one that drops the responses a test names, as an unmatched response writer does; the goal
itself is handled exactly as otherwise. The trajectory_node is the node's own class, made in this process on
its own executor, its inputs the measured lengths this test publishes (the arm at rest at home): a goal
holding the tip at rest there succeeds. Truth: the node's own execution count (``_begin``: a goal starts
moving the arm; every start of a goal goes through it) and its goal checks (``_prepare``), the responses
its action server sent, and the results the client receives; the server's behaviour with a duplicate goal id
is asserted on its own, with a plain ActionClient.
"""

from __future__ import annotations

import signal
import subprocess
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest
import rclpy
from helpers.ros_env import REPO, child_env
from rclpy.action import GoalResponse

from cbha_kinematics import names
from cbha_kinematics.geometry import ManipulatorGeometry
from cbha_kinematics.goals import Outcome
from cbha_kinematics.kinematics import tip_pose
from cbha_kinematics.nodes.common import STREAM_QOS, GoalSender, make_fast_executor

pytestmark = pytest.mark.ros

GEOMETRY = ManipulatorGeometry.default()
HOME = [float(v) for v in GEOMETRY.home_lengths()]  # the arm at rest (the driver's default start)
REST = tuple(float(v) for v in tip_pose(np.asarray(HOME), GEOMETRY)[2:])  # the tip at rest, the goals' point


class Spinner:
    """``executor`` spun in a thread until ``stop()`` (which returns once the thread has ended)."""

    def __init__(self, context: Any, executor: Any) -> None:
        self.context, self.executor, self.stopped = context, executor, threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while self.context.ok() and not self.stopped.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def stop(self) -> None:
        self.stopped.set()
        self.thread.join(5)


def wait(predicate: Callable[[], bool], timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not predicate() and time.monotonic() < deadline:
        time.sleep(0.01)
    return bool(predicate())


class Server:
    """trajectory_node in this process (default context, its own events executor) and a publisher of the
    measured lengths (home, 100 Hz). ``begun``: goals started (``_begin``); ``checked``: goal requests checked
    (``_prepare`` of an action goal); ``responses``: (accepted, dropped) of every goal response sent."""

    def __init__(self, domain: int, monkeypatch: pytest.MonkeyPatch) -> None:
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
        from rclpy.signals import SignalHandlerOptions
        from std_msgs.msg import Header

        from cbha_kinematics.nodes.trajectory_node import TrajectoryNode
        from cbha_msgs.msg import TubeLengths

        self.domain = domain
        rclpy.init(domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
        self.node = node = TrajectoryNode()
        self.begun: list[str] = []
        self.checked = 0
        self.responses: list[tuple[bool, bool]] = []
        self.drop: Callable[[int, bool], bool] = lambda index, accepted: False
        begin, prepare = node._begin, node._prepare

        def counted_begin(*args: Any, **kwargs: Any) -> Any:
            self.begun.append(args[2])  # the label
            return begin(*args, **kwargs)

        async def counted_prepare(build: Any) -> Any:
            self.checked += 1
            return await prepare(build)

        node._begin, node._prepare = counted_begin, counted_prepare
        send_goal_response = _rclpy.ActionServer.send_goal_response

        def faulty_send_goal_response(handle: Any, header: Any, response: Any) -> None:
            dropped = bool(self.drop(len(self.responses), bool(response.accepted)))
            self.responses.append((bool(response.accepted), dropped))
            if not dropped:
                send_goal_response(handle, header, response)

        monkeypatch.setattr(_rclpy.ActionServer, "send_goal_response", faulty_send_goal_response)
        self.driver = rclpy.create_node("fake_driver", namespace=names.DEFAULT_NAMESPACE)
        publisher = self.driver.create_publisher(TubeLengths, names.relative(names.LENGTH_MEASURED),
                                                 STREAM_QOS)

        def measure() -> None:
            stamp = self.driver.get_clock().now().to_msg()
            header = Header(stamp=stamp, frame_id=names.BASE_FRAME)
            publisher.publish(TubeLengths(header=header, lengths=HOME))

        self.driver.create_timer(0.01, measure)
        self.executor = make_fast_executor()
        self.executor.add_node(node)
        self.executor.add_node(self.driver)
        self.spinner = Spinner(rclpy.get_default_context(), self.executor)
        # trajectory_node takes the measurements it has queued when a goal starts: one must be queued by then
        assert wait(lambda: publisher.get_subscription_count() > 0, 10), "trajectory_node does not subscribe"
        time.sleep(0.1)

    def close(self) -> None:
        """Out of the graph for good: the spin loop stopped, the executor shut down (until then it holds the
        nodes' entities, and with them the DDS participant: a later module leased the same domain saw this
        fake_driver's measurements beside its own), the nodes destroyed, then the context shut down.
        Not ``helpers.ros_env.close_node``, which shuts the context down first to end its loop: the
        fake_driver's 100 Hz timer then publishes on a shut-down context ("publisher's context is invalid"
        in the spin thread, measured), and passing the default context explicitly leaves it unusable for
        the next test's ``rclpy.init`` (only ``rclpy.try_shutdown()`` without a context replaces it)."""
        self.spinner.stop()
        self.executor.shutdown(timeout_sec=1.0)
        self.node.close()
        self.node.destroy_node()
        self.driver.destroy_node()
        rclpy.try_shutdown()


class Sender:
    """The test's client node (own context, spun in a thread) with a GoalSender; ``lines``: its reports."""

    def __init__(self, domain: int) -> None:
        from cbha_msgs.action import FollowTipTrajectory

        self.Action = FollowTipTrajectory
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node("goal_answer_test", context=self.context)
        self.lines: list[str] = []
        self.sender = GoalSender(self.node, FollowTipTrajectory, names.FOLLOW_TIP_TRAJECTORY,
                                 report=self.lines.append)
        self.executor = make_fast_executor(self.context)
        self.executor.add_node(self.node)
        self.spinner = Spinner(self.context, self.executor)
        assert self.sender.client.wait_for_server(timeout_sec=30), "no follow_tip_trajectory server"

    def goal(self, hold_s: float = 1.0) -> Any:
        from cbha_msgs.msg import TipWaypoint

        goal = self.Action.Goal()
        for t in (0.0, hold_s):
            w = TipWaypoint()
            w.position.x, w.position.y, w.position.z = REST
            w.time_from_start.sec, w.time_from_start.nanosec = int(t), round((t % 1) * 1e9)
            goal.waypoints.append(w)
        return goal

    def result(self, handle: Any, timeout_s: float = 60.0) -> Any:
        future = handle.get_result_async()
        assert wait(future.done, timeout_s), "no result"
        return future.result()

    def close(self) -> None:
        self.spinner.stop()
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def slow_checks(server: Server, seconds: float) -> Callable[[Any], Any]:
    """Every goal check of ``server`` takes ``seconds`` longer (awaited, so the executor goes on serving);
    returns the check it replaced."""
    prepare = server.node._prepare

    async def slow_prepare(build: Any) -> Any:
        from rclpy.task import Future

        later = Future(executor=server.node.executor)
        threading.Timer(seconds, lambda: later.set_result(None)).start()
        await later
        return await prepare(build)

    server.node._prepare = slow_prepare
    return prepare


@pytest.fixture
def server(ros_domains: Callable[[], int], monkeypatch: pytest.MonkeyPatch) -> Iterator[Server]:
    s = Server(ros_domains(), monkeypatch)
    try:
        yield s
    finally:
        s.close()


@pytest.fixture
def sender(server: Server) -> Iterator[Sender]:
    s = Sender(server.domain)
    try:
        yield s
    finally:
        s.close()


def test_a_goal_whose_acceptance_answer_is_lost_is_followed_from_the_status_and_runs_once(server, sender):
    server.drop = lambda index, accepted: index == 0  # the first goal's answer (accepted) never arrives
    feedback: list[Any] = []
    answer = sender.sender.send(sender.goal(), wait, timeout_s=20.0, feedback_callback=feedback.append,
                                resend_after_s=10.0)  # found from the status, not by a resend
    assert answer.state == "answer_lost" and answer.attempts == 1, answer
    assert answer.handle is not None and bytes(answer.handle.goal_id.uuid) == \
        bytes(sender.sender.listed(answer.handle.goal_id).goal_info.goal_id.uuid)
    assert any("was lost" in line and "following it" in line for line in sender.lines), sender.lines
    response = sender.result(answer.handle)
    assert response.result.error_code == Outcome.SUCCESSFUL, response.result.error_string
    assert response.result.samples > 50 and response.result.max_error_m < 1e-6
    assert feedback, "no feedback for the goal followed from the status"
    assert server.begun == ["goal"] and server.checked == 1
    assert server.responses == [(True, True)]  # one answer, dropped; no second request


def test_a_goal_resent_during_its_check_is_checked_twice_and_run_once(server, sender):
    """The resend reaches the server while the first request is still in its goal callback: rclpy checks it
    too, rcl refuses to accept the same id ("goal ID already exists"): rejected, the first runs alone."""
    prepare = slow_checks(server, 1.0)
    server.drop = lambda index, accepted: index == 0
    answer = sender.sender.send(sender.goal(), wait, timeout_s=20.0, resend_after_s=0.3)
    assert answer.handle is not None and answer.attempts >= 2, answer
    assert sender.result(answer.handle).result.error_code == Outcome.SUCCESSFUL
    assert wait(lambda: len(server.responses) == answer.attempts, 10)
    assert server.responses[0] == (True, True) and all(not a for a, _ in server.responses[1:])
    # the resends in the first one's check were checked (and refused by rcl); one after its acceptance would
    # be rejected unchecked
    assert server.begun == ["goal"] and 2 <= server.checked <= answer.attempts
    # the rejected duplicates' checks are not kept (one slot: the next goal's check replaces the newest)
    server.node._prepare, server.drop = prepare, (lambda index, accepted: False)
    again = sender.sender.send(sender.goal(), wait, timeout_s=20.0)
    assert again.state == "accepted" and sender.result(again.handle).result.error_code == Outcome.SUCCESSFUL
    assert server.begun == ["goal", "goal"] and server.node._prepared is None


def test_a_lost_answer_of_a_goal_not_accepted_leads_to_one_resend_that_is_accepted(server, sender):
    """The first request is rejected (the server's goal callback refuses it once) and that answer is lost:
    not in the status, so sent again with the same id; the second is accepted and runs."""
    callback = server.node.action_server._goal_callback
    calls: list[bool] = []

    async def refuse_first(goal: Any) -> Any:
        calls.append(True)
        if len(calls) == 1:
            return GoalResponse.REJECT
        return await callback(goal)

    server.node.action_server.register_goal_callback(refuse_first)
    server.drop = lambda index, accepted: index == 0
    start = time.monotonic()
    answer = sender.sender.send(sender.goal(), wait, timeout_s=20.0, resend_after_s=2.0)
    assert answer.state == "accepted" and answer.attempts == 2, answer
    assert time.monotonic() - start >= 2.0  # resent after resend_after_s, not at once
    assert [line for line in sender.lines if "sent again with the same goal id" in line], sender.lines
    assert sender.result(answer.handle).result.error_code == Outcome.SUCCESSFUL
    assert server.responses == [(False, True), (True, False)]
    assert server.begun == ["goal"] and len(calls) == 2


def test_the_server_rejects_a_duplicate_goal_id_without_checking_or_preempting(server, sender):
    """What a resend relies on: rclpy's ActionServer rejects a request whose goal id it tracks (accepted,
    running or finished until its result expires), without calling the goal callback."""
    client, goal, goal_id = sender.sender.client, sender.goal(hold_s=2.0), GoalSender.new_goal_id()
    first = client.send_goal_async(goal, goal_uuid=goal_id)
    assert wait(first.done, 20) and first.result().accepted
    second = client.send_goal_async(goal, goal_uuid=goal_id)
    assert wait(second.done, 20) and not second.result().accepted
    assert sender.result(first.result()).result.error_code == Outcome.SUCCESSFUL  # not preempted
    third = client.send_goal_async(goal, goal_uuid=goal_id)  # after its end too
    assert wait(third.done, 20) and not third.result().accepted
    assert server.begun == ["goal"] and server.checked == 1
    assert server.responses == [(True, False), (False, False), (False, False)]


def test_a_goal_never_answered_nor_listed_is_unanswered_after_the_timeout(server, sender):
    server.node.action_server.register_goal_callback(lambda goal: GoalResponse.REJECT)
    server.drop = lambda index, accepted: True
    start = time.monotonic()
    answer = sender.sender.send(sender.goal(), wait, timeout_s=2.0, resend_after_s=0.5)
    elapsed = time.monotonic() - start
    # sent at 0, 0.5, 1.0 and 1.5 s (a wait that ends late on a loaded machine can leave out the last)
    assert answer.state == "unanswered" and answer.handle is None and answer.attempts in (3, 4), answer
    assert "not in its status" in answer.message
    assert 2.0 <= elapsed < 3.0
    assert server.begun == [] and wait(lambda: len(server.responses) == answer.attempts, 5)


def cbha_send(domain: int, *args: str) -> subprocess.Popen:
    return subprocess.Popen(["cbha", "send", *args, "--domain-id", str(domain)], cwd=REPO,
                            env=child_env(domain), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def waypoints_file(tmp_path: Any, hold_s: float) -> str:
    path = tmp_path / "rest.yaml"
    path.write_text(f"waypoints:\n  - [0.0, {REST[0]}, {REST[1]}, {REST[2]}]\n"
                    f"  - [{hold_s}, {REST[0]}, {REST[1]}, {REST[2]}]\n")
    return str(path)


def test_cbha_send_gets_the_result_of_a_goal_whose_answer_was_lost(server, tmp_path):
    import json

    def run() -> tuple[dict, str]:
        proc = cbha_send(server.domain, "--waypoints", waypoints_file(tmp_path, 1.0), "--json")
        out, err = proc.communicate(timeout=120)
        assert proc.returncode == 0, out + err
        return json.loads(out), err

    fields, err = run()  # answered: nothing to report (the status may be handled before the answer)
    assert fields["outcome"] == "SUCCESSFUL" and "cbha send:" not in err, err
    server.drop = lambda index, accepted: index == 1
    fields, err = run()
    assert "was lost" in err and "following it" in err, err
    assert fields["outcome"] == "SUCCESSFUL" and fields["samples"] > 50
    # a resend (if the status came later than GOAL_RESEND_AFTER_S on a loaded machine) is rejected
    assert server.begun == ["goal", "goal"] and server.responses[:2] == [(True, False), (True, True)]
    assert not any(accepted for accepted, _ in server.responses[2:])


def test_ctrl_c_of_cbha_send_cancels_a_goal_whose_answer_was_lost(server, tmp_path):
    server.drop = lambda index, accepted: index == 0
    proc = cbha_send(server.domain, "--waypoints", waypoints_file(tmp_path, 30.0))
    lines: list[str] = []
    for line in proc.stderr:
        lines.append(line)
        if "following it" in line:
            break
    assert lines and "following it" in lines[-1], "".join(lines)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 1 and "CANCELED" in out, out + err
    assert server.begun == ["goal"]
    assert server.node.goal is None  # the cancel reached the goal: nothing runs


def test_ctrl_c_of_cbha_send_before_the_goal_is_settled_finds_and_cancels_it(server, tmp_path):
    """Ctrl-C while the goal is still being checked (no answer, not listed yet): cbha send sends nothing more,
    finds the goal once the server accepts it (the answer dropped: from the status) and cancels it."""
    slow_checks(server, 1.5)
    server.drop = lambda index, accepted: index == 0
    proc = cbha_send(server.domain, "--waypoints", waypoints_file(tmp_path, 30.0))
    assert wait(lambda: server.checked == 1, 60), "the goal did not reach the server"
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 1 and "CANCELED" in out and "canceling the goal" in err, out + err
    assert "was lost" in err and "sent again" not in err, err
    assert server.checked == 1 and server.responses == [(True, True)]
    assert server.begun == ["goal"] and server.node.goal is None
