"""driver_node over real Fast DDS: the installed executable runs as its own OS process, this test talks to it.

Truths: the commanded lengths (what the tubes must reach), the tube range (what they must never leave),
the supply pressure (what no chamber may exceed), the documented status codes and log lines, and the
lifecycle state machine (no data before activate; vent while inactive empties the chambers).

`python test/test_driver_node.py` prints the measured stream rates at 200 and 500 Hz (docs/pneumatics.md).
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy
import rclpy.executors
from diagnostic_msgs.msg import DiagnosticArray
from helpers.ros_env import spawn, stop, wait_until
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rcl_interfaces.msg import Log, Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.parameter import Parameter as RclpyParameter
from rclpy.parameter import parameter_value_to_python
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from cbha_kinematics import names
from cbha_kinematics.cli.process_group import find_executable
from cbha_kinematics.nodes.common import SERVICE_RESEND_AFTER_S, call_service
from cbha_kinematics.nodes.driver_node import REJECT_LOG_THROTTLE_S
from cbha_kinematics.pneumatics import DriverStatus
from cbha_msgs.msg import TubeLengths, TubePressures

L_MIN, L_MAX, MID = 0.090, 0.125, 0.1075
NOISE_BOUND_M = 0.3e-3  # 6 sigma of the default 0.05 mm string-sensor noise
NAMES = ["tube_1_1", "tube_1_2", "tube_1_3", "tube_2_1", "tube_2_2", "tube_2_3"]
TRANSITION_GOAL_STATE = {  # the lifecycle design's primary state after each transition succeeds
    Transition.TRANSITION_CONFIGURE: State.PRIMARY_STATE_INACTIVE,
    Transition.TRANSITION_ACTIVATE: State.PRIMARY_STATE_ACTIVE,
    Transition.TRANSITION_DEACTIVATE: State.PRIMARY_STATE_INACTIVE,
    Transition.TRANSITION_CLEANUP: State.PRIMARY_STATE_UNCONFIGURED,
}


def stamp_ns(msg: Any) -> int:
    """A message's header stamp [ns]."""
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def level_of(status) -> int:
    """DiagnosticStatus.level (a ROS byte: bytes in rclpy) as an int."""
    level = status.level
    return int.from_bytes(level, "little") if isinstance(level, bytes) else int(level)


class DriverClient:
    """A driver_node process plus an rclpy node in this process that talks to it."""

    def __init__(self, domain_id: int, log_path: Path, *params: str) -> None:
        self.log_path = log_path
        args = [find_executable("driver_node"), "--ros-args"]
        for p in params:
            args += ["-p", p]
        self.proc = spawn(args, domain_id, log_path)
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node("driver_node_test", context=self.context)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.lengths: list[TubeLengths] = []
        self.joints: list[JointState] = []
        self.pressures: list[TubePressures] = []
        self.diagnostics: list[DiagnosticArray] = []
        self.logs: list[str] = []
        self.log_records: list[tuple[int, str]] = []  # (stamp [ns], text) of every /rosout line
        self.last_rejection_s = -math.inf  # monotonic time after which the last rejection's log line was due
        self.node.create_subscription(TubeLengths, names.LENGTH_MEASURED, self.lengths.append, qos)
        self.node.create_subscription(JointState, names.JOINT_STATES, self.joints.append, qos)
        self.node.create_subscription(TubePressures, names.PRESSURES, self.pressures.append, qos)
        self.node.create_subscription(DiagnosticArray, names.DIAGNOSTICS, self.diagnostics.append, qos)
        rosout_qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                                durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.node.create_subscription(Log, "/rosout", self._on_log, rosout_qos)
        self.setpoint_pub = self.node.create_publisher(TubeLengths, names.LENGTH_SETPOINT, qos)
        self.set_params = self.node.create_client(SetParameters, "/cbha/driver_node/set_parameters")
        self.get_params = self.node.create_client(GetParameters, "/cbha/driver_node/get_parameters")
        self.change_state = self.node.create_client(ChangeState, "/cbha/driver_node/change_state")
        self.get_state = self.node.create_client(GetState, "/cbha/driver_node/get_state")

    def _on_log(self, msg: Log) -> None:
        self.logs.append(msg.msg)
        self.log_records.append((msg.stamp.sec * 1_000_000_000 + msg.stamp.nanosec, msg.msg))

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.005)

    def spin_until(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        return wait_until(predicate, timeout_s, spin=lambda: self.executor.spin_once(timeout_sec=0.01))

    def publish(self, lengths: list[float], stamp_offset_s: float = 0.0) -> None:
        msg = TubeLengths()
        now_ns = self.node.get_clock().now().nanoseconds + int(stamp_offset_s * 1e9)
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(now_ns, 1_000_000_000)
        msg.header.frame_id = names.BASE_FRAME
        msg.lengths = [float(v) for v in lengths]
        self.setpoint_pub.publish(msg)

    def stream(self, target: Callable[[float], list[float]], seconds: float, rate_hz: float = 100.0) -> None:
        """Publish target(t) at rate_hz for ``seconds`` while spinning."""
        start = time.monotonic()
        next_t = start
        while (now := time.monotonic()) - start < seconds:
            if now >= next_t:
                self.publish(target(now - start))
                next_t += 1.0 / rate_hz
            self.executor.spin_once(timeout_sec=0.002)

    def readings_since(self, since_ns: int, count: int, timeout_s: float = 10.0) -> list[TubeLengths]:
        """The first ``count`` measured-length messages stamped at or after ``since_ns`` (the driver's clock,
        this process's on one machine), spinning until they have arrived."""
        def fresh() -> list[TubeLengths]:
            newest_first = itertools.takewhile(lambda m: stamp_ns(m) >= since_ns, reversed(self.lengths))
            return list(newest_first)[::-1]

        self.spin_until(lambda: len(fresh()) >= count, timeout_s)
        got = fresh()
        assert len(got) >= count, f"{len(got)} of {count} readings in {timeout_s} s"
        return got[:count]

    def latest_mean(self, count: int = 40) -> np.ndarray:
        """Mean of the first ``count`` measured lengths stamped at or after this call: the tubes now.

        Not the ``count`` newest received: at machine load 8-18 the driver (nice 19 like the tests) delivered
        ~30-45 readings/s, not its 500, so those spanned 1-2 s and reached back into the previous move, and
        the newest one received could be 0.3-0.8 s old (measured 2026-12-23)."""
        since = self.node.get_clock().now().nanoseconds
        return np.mean([m.lengths for m in self.readings_since(since, count)], axis=0)

    def summary(self, predicate: Callable[[dict[str, str]], bool] = lambda s: True) -> dict[str, str]:
        """Key/values of the newest driver summary diagnostic status (satisfying ``predicate``), with
        '_level' and '_stamp_ns' (its header stamp, the driver's clock when it was published)."""
        for array in reversed(self.diagnostics):
            for status in array.status:
                if status.name == "driver_node: pneumatics":
                    stamp_ns = array.header.stamp.sec * 1_000_000_000 + array.header.stamp.nanosec
                    summary = {kv.key: kv.value for kv in status.values} | {
                        "_level": str(level_of(status)), "_stamp_ns": str(stamp_ns)}
                    if predicate(summary):
                        return summary
        return {}

    def wait_summary(self, predicate: Callable[[dict[str, str]], bool], timeout_s: float = 4.0
                     ) -> dict[str, str]:
        """The newest summary satisfying ``predicate`` once one has arrived ({} after ``timeout_s``)."""
        self.spin_until(lambda: bool(self.summary(predicate)), timeout_s)
        return self.summary(predicate)

    def rejections_so_far(self, since_ns: int) -> int:
        """The driver's count of rejected setpoints in a summary it published after ``since_ns`` (this
        process's clock = the driver's on one machine): one not sent before an earlier rejection."""
        summary = self.wait_summary(lambda s: int(s["_stamp_ns"]) >= since_ns)
        assert summary, f"no driver summary published after {since_ns} ns"
        return int(summary["invalid_setpoints"])

    def quiet_stream(self, lengths: list[float], seconds: float) -> None:
        """Valid setpoints for ``seconds``, and at least until the driver's log throttle of a rejection kind
        (REJECT_LOG_THROTTLE_S) has passed since the last rejection: the next one of any kind is logged.
        None of them may be rejected (a driver starved for over driver.max_setpoint_age_s rejects them as
        old, and the line of a next old-stamp rejection then falls in that kind's throttle)."""
        wait_s = REJECT_LOG_THROTTLE_S + 0.1 - (time.monotonic() - self.last_rejection_s)
        first = len(self.logs)
        self.stream(lambda t: lengths, max(seconds, wait_s))
        rejected = [line for line in self.logs[first:] if "invalid length setpoint rejected" in line]
        assert not rejected, f"valid setpoints rejected (driver starved?): {rejected}"

    def tube_status(self, name: str) -> str:
        for array in reversed(self.diagnostics):
            for status in array.status:
                if status.name == f"driver_node: {name}":
                    return status.message
        return ""

    def wait_code(self, code: DriverStatus, timeout_s: float = 4.0) -> bool:
        return self.spin_until(lambda: self.summary().get("code") == str(int(code)), timeout_s)

    def wait_log(self, fragment: str, timeout_s: float = 4.0, since_ns: int | None = None) -> bool:
        """A /rosout line containing ``fragment`` in ``logs`` (since it was last cleared), or, with
        ``since_ns``, among every line stamped at or after it."""
        if since_ns is None:
            return self.spin_until(lambda: any(fragment in line for line in self.logs), timeout_s)
        return self.spin_until(lambda: any(fragment in line for stamp, line in self.log_records
                                           if stamp >= since_ns), timeout_s)

    def set_parameter(self, name: str, value: bool | int) -> tuple[bool, str]:
        assert self.set_params.wait_for_service(timeout_sec=10.0)
        if isinstance(value, bool):
            pv = ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value)
        else:
            pv = ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=value)
        request = SetParameters.Request(parameters=[Parameter(name=name, value=pv)])
        result = self.call(self.set_params, request).results[0]
        return result.successful, result.reason

    def set_parameters(self, values: dict[str, Any]) -> list[tuple[bool, str]]:
        """One SetParameters request with all ``values``: (successful, reason) per parameter."""
        assert self.set_params.wait_for_service(timeout_sec=10.0)
        request = SetParameters.Request(parameters=[RclpyParameter(k, value=v).to_parameter_msg()
                                                    for k, v in values.items()])
        return [(r.successful, r.reason) for r in self.call(self.set_params, request).results]

    def get_parameters(self, names_: list[str]) -> dict[str, Any]:
        assert self.get_params.wait_for_service(timeout_sec=10.0)
        values = self.call(self.get_params, GetParameters.Request(names=names_)).values
        return {n: parameter_value_to_python(v) for n, v in zip(names_, values, strict=True)}

    def call(self, client: Any, request: Any, timeout_s: float = 10.0) -> Any:
        """The response to an idempotent request (resent while unanswered: ``common.call_service``)."""
        response = call_service(client, request, self.spin_until, timeout_s)
        assert response is not None, f"no answer from {client.srv_name} within {timeout_s} s"
        return response

    def transition(self, transition_id: int, timeout_s: float = 10.0) -> bool:
        """ChangeState: whether it succeeded. Not resent blindly (a second configure fails): when an
        attempt goes unanswered, the driver's state tells whether it was served (its answer lost)."""
        assert self.change_state.wait_for_service(timeout_sec=10.0)
        goal = TRANSITION_GOAL_STATE[transition_id]
        before = self.state()
        request = ChangeState.Request(transition=Transition(id=transition_id))
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            future = self.change_state.call_async(request)
            if self.spin_until(future.done, SERVICE_RESEND_AFTER_S):
                return future.result().success
            self.change_state.remove_pending_request(future)
            now = self.state()
            if now == goal:
                return True
            assert now == before, f"transition {transition_id}: state {before} -> {now}, not {goal}"
        raise AssertionError(f"transition {transition_id}: no answer within {timeout_s} s")

    def state(self) -> int:
        assert self.get_state.wait_for_service(timeout_sec=10.0)
        return self.call(self.get_state, GetState.Request()).current_state.id

    def log_text(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    def close(self) -> int:
        try:
            self.node.destroy_node()  # out of the graph now, not when the process ends
            rclpy.try_shutdown(context=self.context)
        finally:
            code = stop(self.proc)
        return code


@pytest.fixture(scope="module")
def driver(tmp_path_factory, module_ros_domains):
    client = DriverClient(module_ros_domains(), tmp_path_factory.mktemp("driver") / "driver_node.log",
                          "driver.sensor_rate_hz:=500.0")
    try:
        assert client.spin_until(lambda: len(client.lengths) > 10, 20.0), client.log_text()
        yield client
    finally:
        client.close()


@pytest.mark.ros
def test_streams_carry_six_tubes_in_si_units_with_consistent_stamps(driver):
    driver.spin(0.5)
    msg = driver.lengths[-1]
    assert msg.header.frame_id == names.BASE_FRAME
    assert len(msg.lengths) == 6
    np.testing.assert_allclose(driver.latest_mean(), MID, atol=NOISE_BOUND_M)  # geometry home lengths
    joint = driver.joints[-1]
    assert list(joint.name) == NAMES
    assert len(joint.position) == len(joint.velocity) == len(joint.effort) == 6
    # One sample, three messages: the same stamp, JointState.position = lengths, effort = pressures [Pa].
    by_stamp = {(m.header.stamp.sec, m.header.stamp.nanosec): m for m in driver.pressures}
    matched = 0
    for j in driver.joints[-50:]:
        p = by_stamp.get((j.header.stamp.sec, j.header.stamp.nanosec))
        if p is not None:
            matched += 1
            assert list(j.effort) == list(p.pressures)
    assert matched > 0
    stamps = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in driver.lengths]
    assert all(b > a for a, b in itertools.pairwise(stamps))


@pytest.mark.ros
def test_measured_lengths_reach_a_ramped_setpoint_per_tube(driver):
    target = np.array([0.100, 0.110, 0.120, 0.095, 0.115, 0.105])
    driver.stream(lambda t: list(MID + (target - MID) * min(t / 1.0, 1.0)), 2.0)
    np.testing.assert_allclose(driver.latest_mean(), target, atol=0.05e-3)
    for m in driver.pressures:
        assert max(m.pressures) <= m.supply_pressure + 1e-6
        assert m.supply_pressure <= 2.0e5 + 1e-6


@pytest.mark.ros
def test_missing_setpoints_hold_the_last_one_and_report_stale(driver):
    driver.stream(lambda t: [0.11] * 6, 0.3)
    last_ns = driver.node.get_clock().now().nanoseconds
    # The line and the status of this stale period, stamped after its last setpoint: the streams of the
    # tests before ended in the same line (one run matched the ramp test's line here).
    assert driver.wait_log("STALE_SETPOINT: no length setpoint for 0.5 s", 3.0, since_ns=last_ns)
    stale = driver.wait_summary(lambda s: s["code"] == str(int(DriverStatus.STALE_SETPOINT))
                                and int(s["_stamp_ns"]) >= last_ns, 3.0)
    assert stale, driver.summary()
    assert stale["_level"] == "1"  # WARN
    np.testing.assert_allclose(driver.latest_mean(), 0.11, atol=0.05e-3)


@pytest.mark.ros
@pytest.mark.parametrize(("bad", "reason"), [
    ([0.1] * 5, "expected 6 values, got 5"),
    ([0.1, 0.1, math.nan, 0.1, 0.1, 0.1], "non-finite value at index 2 (nan)"),
    ([0.1, 0.1, 0.1, 0.1, -math.inf, 0.1], "non-finite value at index 4 (-inf)"),
])
def test_invalid_setpoints_are_rejected_with_a_log_line_and_status_code(driver, bad, reason):
    assert_rejected_and_held(driver, bad, reason)


@pytest.mark.ros
@pytest.mark.parametrize(("bad", "offset_s", "reason"), [
    ([-0.01, *[0.1] * 5], 0.0, "l11 (index 0) must be > 0 m, got -0.01 m"),
    ([0.1, 1.0, *[0.1] * 4], 0.0, "l12 = 1000.000 mm is outside the plausible range [85.000, 130.000] mm "
     "(tube limits ± 5 mm)"),
    ([0.1] * 6, 1e6, "ahead of this node's clock (limit 0.1 s): clock skew or a bad stamp"),
    ([0.1] * 6, -5.0, "s old (limit 1 s)"),
], ids=["negative", "1_m", "1e6_s_ahead", "5_s_old"])
def test_implausible_lengths_and_out_of_bounds_stamps_are_rejected_not_clamped(driver, bad, offset_s, reason):
    """Issue 11 findings 1 and 2: driver_node clamped a negative length to 90 mm and checked no stamps."""
    assert_rejected_and_held(driver, bad, reason, offset_s)


def assert_rejected_and_held(driver: DriverClient, bad: list[float], reason: str, offset_s: float = 0.0
                             ) -> None:
    """One rejected setpoint: its log line, and the first driver summary that counts it (a summary sent
    before the driver took it can still arrive after this publish, with the previous reason: judged by the
    count, not by the newest summary) says INVALID_INPUT with this reason."""
    start_ns = driver.node.get_clock().now().nanoseconds
    driver.quiet_stream([0.105] * 6, 0.8)
    before = driver.rejections_so_far(start_ns)
    driver.logs.clear()
    driver.diagnostics.clear()
    driver.publish(bad, offset_s)
    logged = driver.wait_log(reason)
    driver.last_rejection_s = time.monotonic()
    assert logged, (driver.logs, driver.log_text()[-3000:])
    assert any("invalid length setpoint rejected (INVALID_INPUT)" in line for line in driver.logs)
    counted = driver.wait_summary(lambda s: int(s["invalid_setpoints"]) > before)
    assert counted, f"no summary counting the rejection (before: {before}): {driver.summary()}"
    assert counted["invalid_setpoints"] == str(before + 1)
    assert counted["code"] == str(int(DriverStatus.INVALID_INPUT))
    assert counted["last_invalid_reason"].endswith(reason), counted["last_invalid_reason"]
    driver.spin(0.3)
    np.testing.assert_allclose(driver.latest_mean(), 0.105, atol=0.05e-3)  # held the last valid setpoint
    assert driver.proc.poll() is None


@pytest.mark.ros
def test_each_new_kind_of_rejection_is_logged_at_once_and_only_repeats_of_a_kind_are_throttled(driver):
    """A full-suite run lost the line of a setpoint stamped 1e6 s ahead, 0.8 s after a rejected length: the
    line was throttled (1 s) at one call site for every kind of problem. Rejections of five kinds back to
    back: each is logged; a repeat of the first kind right after is counted but not logged."""
    kinds = [([0.1, 0.1, math.nan, 0.1, 0.1, 0.1], 0.0, "non-finite value at index 2 (nan)"),
             ([0.1] * 6, 1e6, "ahead of this node's clock (limit 0.1 s): clock skew or a bad stamp"),
             ([0.1] * 6, -5.0, "s old (limit 1 s)"),
             ([0.1] * 5, 0.0, "expected 6 values, got 5"),
             ([0.1, 1.0, *[0.1] * 4], 0.0, "l12 = 1000.000 mm is outside the plausible range")]
    repeat = ([0.1, 0.1, 0.1, 0.1, math.nan, 0.1], "non-finite value at index 4 (nan)")
    start_ns = driver.node.get_clock().now().nanoseconds
    driver.quiet_stream([0.105] * 6, 0.8)
    before = driver.rejections_so_far(start_ns)
    driver.logs.clear()
    log_start = len(driver.log_text())
    for bad, offset_s, _ in kinds:
        driver.publish(bad, offset_s)
    driver.publish(repeat[0])  # within ms of the first: inside its kind's throttle period
    counted = driver.wait_summary(lambda s: int(s["invalid_setpoints"]) >= before + len(kinds) + 1)
    driver.last_rejection_s = time.monotonic()
    assert counted, driver.summary()
    assert counted["invalid_setpoints"] == str(before + len(kinds) + 1)
    assert counted["last_invalid_reason"].endswith(repeat[1]), counted["last_invalid_reason"]
    for _, _, reason in kinds:
        assert driver.wait_log(reason, 2.0), (reason, driver.logs, driver.log_text()[-3000:])
    # The driver writes its log line before it publishes the summary counting that setpoint (one thread).
    node_log = driver.log_text()[log_start:]
    assert sum("invalid length setpoint rejected" in line for line in node_log.splitlines()) == len(kinds)
    assert repeat[1] not in node_log and not any(repeat[1] in line for line in driver.logs)
    driver.spin(0.3)
    np.testing.assert_allclose(driver.latest_mean(), 0.105, atol=0.05e-3)  # held the last valid setpoint


@pytest.mark.ros
def test_setpoints_outside_the_tube_range_are_clamped_and_reported(driver):
    driver.logs.clear()
    # Beyond the limits but inside the plausibility margin (5 mm): clamped and reported.
    driver.stream(lambda t: [0.129, 0.086, 0.11, 0.11, 0.11, 0.11], 1.5)
    assert driver.wait_log("(SETPOINT_CLAMPED): tube_1_1=0.1290, tube_1_2=0.0860"), driver.logs
    mean = driver.latest_mean()
    assert mean[0] == pytest.approx(L_MAX, abs=0.1e-3)
    assert mean[1] == pytest.approx(L_MIN, abs=0.1e-3)
    for m in driver.lengths[-300:]:
        assert min(m.lengths) >= L_MIN - NOISE_BOUND_M
        assert max(m.lengths) <= L_MAX + NOISE_BOUND_M
    assert driver.spin_until(lambda: driver.tube_status("tube_1_1").startswith("clamped_high"), 3.0)
    assert driver.tube_status("tube_1_2").startswith("clamped_low")
    assert int(driver.summary()["code"]) >= DriverStatus.SETPOINT_CLAMPED


@pytest.mark.ros
def test_supply_loss_vents_every_tube_reports_and_recovers(driver):
    driver.stream(lambda t: [0.115] * 6, 0.8)
    driver.logs.clear()
    ok, reason = driver.set_parameter("fault.supply_loss", True)
    assert ok, reason
    start = len(driver.pressures)
    driver.stream(lambda t: [0.115] * 6, 2.5)
    assert driver.wait_log("SUPPLY_LOSS: supply"), driver.logs
    assert driver.wait_code(DriverStatus.SUPPLY_LOSS)
    assert driver.summary()["_level"] == "2"  # ERROR
    np.testing.assert_allclose(driver.latest_mean(), L_MIN, atol=0.3e-3)
    during = driver.pressures[start:]
    assert during[-1].supply_pressure < 0.05e5
    for m in during:
        assert max(m.pressures) <= m.supply_pressure + 1e-6
        assert max(m.commanded_pressures) <= 2.0e5
    ok, reason = driver.set_parameter("fault.supply_loss", False)
    assert ok, reason
    driver.stream(lambda t: [0.115] * 6, 2.5)
    np.testing.assert_allclose(driver.latest_mean(), 0.115, atol=0.05e-3)
    assert driver.wait_log("supply pressure restored")


@pytest.mark.ros
def test_leak_and_stuck_sensor_faults_are_detected_and_reported_per_tube(driver):
    driver.stream(lambda t: [0.11] * 6, 0.5)
    driver.logs.clear()
    try:
        assert driver.set_parameter("fault.leak_tube", 4)[0]
        driver.stream(lambda t: [0.11] * 6, 2.0)
        assert driver.wait_log("LEAK_SUSPECTED on tube_2_2"), driver.logs
        assert driver.wait_code(DriverStatus.LEAK_SUSPECTED)
        assert "leak_suspected" in driver.tube_status("tube_2_2")
        assert driver.latest_mean()[4] == pytest.approx(0.11, abs=0.05e-3)  # the PI holds the length
        assert driver.set_parameter("fault.stuck_sensor_tube", 1)[0]
        stuck_ns = driver.node.get_clock().now().nanoseconds  # the driver applies a fault before it answers
        driver.stream(lambda t: [0.11] * 6, 1.5)
        assert driver.wait_log("SENSOR_STUCK on tube_1_2"), driver.logs
        assert driver.wait_code(DriverStatus.SENSOR_STUCK)
        assert driver.summary()["_level"] == "2"  # ERROR
        # The readings published after the fault was set (not the 100 newest received: at load 8-18 those
        # spanned 2.2-3.4 s and reached back before the set, the driver delivering ~30-45 readings/s).
        assert len({m.lengths[1] for m in driver.readings_since(stuck_ns, 100)}) == 1
    finally:
        assert driver.set_parameter("fault.leak_tube", -1)[0]
        assert driver.set_parameter("fault.stuck_sensor_tube", -1)[0]


@pytest.mark.ros
def test_invalid_fault_parameter_is_rejected_and_named(driver):
    ok, reason = driver.set_parameter("fault.leak_tube", 9)
    assert not ok
    assert "fault.leak_tube" in reason


def summary_message(driver: DriverClient) -> str:
    for array in reversed(driver.diagnostics):
        for status in array.status:
            if status.name == "driver_node: pneumatics":
                return status.message
    return ""


@pytest.mark.ros
def test_second_commander_holds_the_driver_and_is_named_within_1_s(driver):
    """Issue 11 finding 3: a second publisher of length setpoints made measured lengths jump 31 mm with
    nothing reported. With two matched publishers the driver holds (does not follow either) and reports
    DUPLICATE_COMMANDER naming both nodes within 1 s; with one again it tracks."""
    driver.stream(lambda t: [0.105] * 6, 1.0)
    second = rclpy.create_node("second_commander", context=driver.context)
    t_second = time.monotonic()
    intruder = second.create_publisher(TubeLengths, names.LENGTH_SETPOINT, 10)
    try:
        reported = driver.spin_until(lambda: driver.summary().get("code") == str(int(
            DriverStatus.DUPLICATE_COMMANDER)), 3.0)
        delay = time.monotonic() - t_second
        assert reported, driver.summary()
        assert delay < 1.0, f"reported after {delay:.2f} s"
        # The nodes' names follow as discovery completes (until then: _NODE_NAME_UNKNOWN_).
        named = "2 publishers on /cbha/tube_lengths/setpoint: /driver_node_test, /second_commander"
        assert driver.spin_until(lambda: named in summary_message(driver), 3.0), summary_message(driver)
        assert driver.wait_log("DUPLICATE_COMMANDER: 2 publishers on /cbha/tube_lengths/setpoint")
        held = driver.latest_mean()
        driver.stream(lambda t: [0.120] * 6, 1.5)  # commands from the first publisher: not followed
        np.testing.assert_allclose(driver.latest_mean(), held, atol=0.1e-3)
    finally:
        second.destroy_publisher(intruder)
        second.destroy_node()
    driver.stream(lambda t: [0.120] * 6, 1.5)  # one commander again: tracking
    np.testing.assert_allclose(driver.latest_mean(), 0.120, atol=0.1e-3)
    assert driver.summary().get("code") != str(int(DriverStatus.DUPLICATE_COMMANDER))


@pytest.mark.ros
def test_a_commander_outside_the_allow_list_is_refused(tmp_path, ros_domain):
    client = DriverClient(ros_domain, tmp_path / "driver_node.log", "driver.allowed_commanders:=[/ik_node]")
    try:
        assert client.spin_until(lambda: len(client.lengths) > 10, 20.0), client.log_text()
        start = client.latest_mean(10)
        client.stream(lambda t: [0.120] * 6, 1.5)
        assert client.wait_code(DriverStatus.DUPLICATE_COMMANDER), client.summary()
        expected = "/driver_node_test publishes on /cbha/tube_lengths/setpoint and is not in the allow-list"
        assert f"{expected} (/ik_node)" in summary_message(client)
        np.testing.assert_allclose(client.latest_mean(), start, atol=0.2e-3)  # not followed
    finally:
        assert client.close() == 0


@pytest.mark.ros
def test_bad_driver_parameters_are_refused_when_set_and_a_bad_set_applies_nothing(driver):
    """Issue 11 §4: deactivate_mode 'explode' was accepted and failed only at the next configure; a set with
    one good and one bad value applied the good one."""
    (ok, reason), = driver.set_parameters({"driver.deactivate_mode": "explode"})
    assert not ok and "'explode' is not one of hold, vent" in reason, reason
    results = driver.set_parameters({"fault.supply_loss": True, "driver.deactivate_mode": "explode"})
    assert [ok for ok, _ in results] == [False, False] and all("explode" in r for _, r in results), results
    # Valid value by value, invalid as a plant: an initial length outside the tubes' 90-125 mm.
    results = driver.set_parameters({"fault.leak_tube": 2, "driver.initial_length_m": 0.2})
    assert [ok for ok, _ in results] == [False, False], results
    assert "driver.initial_length_m" in results[0][1]
    assert driver.get_parameters(["fault.supply_loss", "fault.leak_tube", "driver.deactivate_mode",
                                  "driver.initial_length_m"]) == {
        "fault.supply_loss": False, "fault.leak_tube": -1, "driver.deactivate_mode": "hold",
        "driver.initial_length_m": 0.0}
    assert driver.set_parameters({"driver.deactivate_mode": "vent"}) == [(True, "")]
    assert driver.set_parameters({"driver.deactivate_mode": "hold"}) == [(True, "")]


@pytest.mark.ros
def test_lifecycle_without_autostart_publishes_only_when_active_and_vents_when_deactivated(
        tmp_path, ros_domain):
    client = DriverClient(ros_domain, tmp_path / "driver_node.log", "driver.autostart:=false",
                          "driver.deactivate_mode:=vent")
    try:
        assert client.state() == State.PRIMARY_STATE_UNCONFIGURED
        client.spin(0.5)
        assert client.lengths == []
        assert client.transition(Transition.TRANSITION_CONFIGURE)
        assert client.state() == State.PRIMARY_STATE_INACTIVE
        client.spin(0.5)
        assert client.lengths == []
        assert client.transition(Transition.TRANSITION_ACTIVATE)
        assert client.spin_until(lambda: len(client.lengths) > 20, 5.0)
        np.testing.assert_allclose(client.latest_mean(20), MID, atol=NOISE_BOUND_M)
        assert client.transition(Transition.TRANSITION_DEACTIVATE)
        client.spin(0.3)
        count = len(client.lengths)
        client.spin(1.0)  # venting: the model runs on, nothing is published
        assert len(client.lengths) == count
        assert client.transition(Transition.TRANSITION_ACTIVATE)
        assert client.spin_until(lambda: len(client.lengths) > count + 20, 5.0)
        np.testing.assert_allclose(client.latest_mean(20), L_MIN, atol=NOISE_BOUND_M)
    finally:
        assert client.close() == 0


@pytest.mark.ros
def test_out_of_range_start_parameter_exits_with_code_2_and_says_why(tmp_path, ros_domain):
    log = tmp_path / "driver_node.log"
    cmd = [find_executable("driver_node"), "--ros-args", "-p", "pneumatics.regulator_tau_s:=-1.0"]
    proc = spawn(cmd, ros_domain, log)
    assert proc.wait(20.0) == 2
    assert "pneumatics.regulator_tau_s" in log.read_text()


def measure_rates() -> None:
    """Print the stream rate at 200 and 500 Hz and the setpoint -> measured tracking across DDS.

    The setpoint is l = 107.5 mm + 15 mm·sin(0.52 t) published at 100 Hz by this process; the error is each
    measured length minus that function at the measurement's header stamp (same machine clock).
    """
    import tempfile

    from helpers.domains import DomainLease

    lease = DomainLease()
    for rate in (200.0, 500.0):
        with tempfile.TemporaryDirectory() as tmp:
            client = DriverClient(lease.take(), Path(tmp) / "driver.log", f"driver.sensor_rate_hz:={rate}")
            try:
                client.spin_until(lambda c=client: len(c.lengths) > 10, 20.0)
                first = len(client.lengths)
                t0 = client.node.get_clock().now().nanoseconds * 1e-9
                start = time.monotonic()
                client.stream(lambda t: [MID + 0.015 * math.sin(0.52 * t)] * 6, 8.0)
                elapsed = time.monotonic() - start
                got = client.lengths[first:]
                stamps = np.array([m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in got])
                gaps = np.diff(stamps)
                settled = stamps - t0 > 1.0
                desired = MID + 0.015 * np.sin(0.52 * (stamps - t0))
                error = np.array([m.lengths[0] for m in got]) - desired
                err = error[settled]
                print(f"sensor_rate_hz={rate:.0f}: received {len(got) / elapsed:.1f} msg/s, stamp interval "
                      f"median {np.median(gaps) * 1e3:.2f} ms, p99 {np.percentile(gaps, 99) * 1e3:.2f} ms, "
                      f"max {gaps.max() * 1e3:.2f} ms; tracking over DDS: mean {np.mean(err) * 1e3:+.4f} mm, "
                      f"rms {np.sqrt(np.mean(err**2)) * 1e3:.4f} mm, "
                      f"max |e| {np.max(np.abs(err)) * 1e3:.4f} mm")
            finally:
                client.close()
    lease.release()


if __name__ == "__main__":
    measure_rates()
