"""trajectory_node over real Fast DDS (the installed executable as a separate OS process).

Truth: the paper's eq. 10 written out here, and the core's trajectories (``trajectory_from_parameters`` /
``load_waypoints`` of the same parameters, ``check_reachable``): every setpoint must equal the
trajectory sampled at its own trajectory_time, with header.stamp - trajectory_time = the start time.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from helpers.ros_env import REPO, spawn, stop, wait_until
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter
from std_srvs.srv import Trigger

from cbha_kinematics import names
from cbha_kinematics.cli.process_group import find_executable
from cbha_kinematics.config import load_parameters, subtree
from cbha_kinematics.geometry import ManipulatorGeometry
from cbha_kinematics.nodes.common import DIAGNOSTICS_QOS, STREAM_QOS, call_service, stamp_to_nanoseconds
from cbha_kinematics.trajectories import check_reachable, load_waypoints, trajectory_from_parameters
from cbha_msgs.msg import TrajectorySetpoint

PARAMS_FILE = REPO / "config/cbha.yaml"
WAYPOINTS_FILE = REPO / "config/waypoints_example.yaml"
START, STOP, SELECT = "/cbha/trajectory/start", "/cbha/trajectory/stop", "/cbha/trajectory/select"


def configured_trajectory(name: str = "circle", **overrides: object):
    """The trajectory the node builds from the params file (+ overrides), built by the core."""
    params = subtree(load_parameters("trajectory_node", PARAMS_FILE), f"trajectory.{name}")
    params.update(overrides)
    return trajectory_from_parameters(name, params)


class Probe:
    """Test-side node: collects setpoints and diagnostics, calls the Trigger services and sets parameters."""

    def __init__(self, domain: int) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node("trajectory_test_probe", context=self.context)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.setpoints: list[TrajectorySetpoint] = []
        self.diagnostics: dict[str, str] = {}
        self.level = -1
        self.node.create_subscription(TrajectorySetpoint, names.SETPOINT, self.setpoints.append, STREAM_QOS)
        self.node.create_subscription(DiagnosticArray, names.DIAGNOSTICS, self._on_diag, DIAGNOSTICS_QOS)
        self.clients = {name: self.node.create_client(Trigger, name) for name in (START, STOP, SELECT)}
        self.params = self.node.create_client(SetParameters, "/cbha/trajectory_node/set_parameters")

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name.startswith("trajectory_node"):
                self.diagnostics = {kv.key: kv.value for kv in status.values}
                self.level = status.level[0] if isinstance(status.level, bytes) else status.level

    def spin(self) -> None:
        self.executor.spin_once(timeout_sec=0.01)

    def wait(self, predicate, timeout_s: float = 15.0) -> bool:
        return wait_until(predicate, timeout_s, self.spin)

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.spin()

    def _complete(self, future, what: str):
        assert self.wait(future.done, 30.0), f"{what}: no answer"
        return future.result()

    def call(self, service: str) -> Trigger.Response:
        client = self.clients[service]
        assert self.wait(client.service_is_ready, 30.0), f"{service} never appeared"
        return self._complete(client.call_async(Trigger.Request()), service)

    def set(self, **values: object) -> list:
        """SetParameters (``a__b=v`` sets ``a.b``): the same values again if an answer is lost."""
        assert self.wait(self.params.service_is_ready, 30.0)
        params = [Parameter(k.replace("__", "."), value=v).to_parameter_msg() for k, v in values.items()]
        request = SetParameters.Request(parameters=params)
        response = call_service(self.params, request, self.wait, 30.0)
        assert response is not None, "set_parameters: no answer"
        return response.results

    def close(self) -> None:
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def trajectory_run(tmp_path, ros_domains):
    """Start trajectory_node (params file + overlay params file) on its own DDS domain -> (probe, proc, log).

    Overrides go in a second params file's trajectory_node section: `-p` overrides are wildcard (/**)
    entries, which never beat the node's own section of config/cbha.yaml.
    """
    started: list[tuple[Probe, object]] = []

    def run(**overrides: object):
        domain = ros_domains()
        log = tmp_path / f"trajectory_node_{domain}.log"
        overlay = tmp_path / f"overlay_{domain}.yaml"
        tree: dict = {}
        for dotted, value in overrides.items():
            *parents, leaf = dotted.split("__")
            node = tree
            for key in parents:
                node = node.setdefault(key, {})
            node[leaf] = value
        overlay.write_text(yaml.safe_dump({"/**/trajectory_node": {"ros__parameters": tree}}))
        cmd = [find_executable("trajectory_node"), "--ros-args", "--params-file", str(PARAMS_FILE),
               "--params-file", str(overlay)]
        proc = spawn(cmd, domain, log)
        probe = Probe(domain)
        started.append((probe, proc))
        ready = probe.clients[START].service_is_ready
        assert probe.wait(ready, 30.0), f"no start service:\n{log.read_text()}"
        return probe, proc, log

    yield run
    for probe, proc in started:
        probe.close()
        stop(proc)


def assert_setpoints_follow(setpoints: list[TrajectorySetpoint], trajectory, name: str) -> int:
    """Each setpoint = trajectory.sample(its trajectory_time); stamp - trajectory_time is one start time."""
    starts = []
    for msg in setpoints:
        t = msg.trajectory_time
        sample = trajectory.sample(t)
        got_p = [msg.position.x, msg.position.y, msg.position.z]
        got_v = [msg.velocity.x, msg.velocity.y, msg.velocity.z]
        np.testing.assert_allclose(got_p, sample.position, rtol=0, atol=1e-12, err_msg=f"position at t={t}")
        np.testing.assert_allclose(got_v, sample.velocity, rtol=0, atol=1e-12, err_msg=f"velocity at t={t}")
        assert msg.trajectory_name == name and msg.header.frame_id == names.BASE_FRAME
        assert not msg.has_tilt
        starts.append(stamp_to_nanoseconds(msg.header.stamp) - round(t * 1e9))
    assert max(starts) - min(starts) <= 1000, "header.stamp - trajectory_time is not one start time"
    return min(starts)


@pytest.mark.ros
def test_default_is_the_paper_circle_started_and_stopped_by_services(trajectory_run):
    probe, proc, log = trajectory_run()
    probe.spin_for(0.3)
    assert probe.setpoints == [], "published before start (autostart is false by default)"

    trajectory = configured_trajectory("circle")
    before = time.time_ns()
    response = probe.call(START)
    after = time.time_ns()
    assert response.success, response.message
    report = check_reachable(trajectory, ManipulatorGeometry.default(str(PARAMS_FILE)))
    assert report.message in response.message
    assert probe.wait(lambda: len(probe.setpoints) >= 40), log.read_text()

    t0 = assert_setpoints_follow(probe.setpoints, trajectory, "circle")
    assert before <= t0 <= after, "the trajectory did not start (t = 0) at the start call"
    for msg in probe.setpoints:  # eq. 10 written out: 90 mm circle about (0, -5, 180) mm, 12 s per turn
        w = 2.0 * math.pi / 12.0
        t = msg.trajectory_time
        assert msg.position.x == pytest.approx(0.09 * math.cos(w * t), abs=1e-12)
        assert msg.position.y == pytest.approx(-0.005 + 0.09 * math.sin(w * t), abs=1e-12)
        assert msg.position.z == pytest.approx(0.18, abs=1e-12)
    assert probe.wait(lambda: probe.diagnostics.get("running") == "True"
                      and probe.diagnostics.get("trajectory") == "circle")

    stopped = probe.call(STOP)
    assert stopped.success and "stopped at t =" in stopped.message
    probe.spin_for(0.3)  # anything in flight arrives
    count = len(probe.setpoints)
    probe.spin_for(0.5)
    assert len(probe.setpoints) == count, "still publishing after stop"
    assert probe.wait(lambda: probe.diagnostics.get("running") == "False")
    assert proc.poll() is None


@pytest.mark.ros
@pytest.mark.parametrize("mode", ["hold", "loop", "stop"])
def test_end_of_trajectory_holds_loops_or_stops(trajectory_run, mode):
    duration = 0.4
    probe, proc, log = trajectory_run(trajectory__circle__duration_s=duration, lead_s=0.1,
                                      loop=mode == "loop", hold_at_end=mode == "hold")
    trajectory = configured_trajectory("circle", duration_s=duration)
    assert probe.call(START).success
    times = lambda: [m.trajectory_time for m in probe.setpoints]  # noqa: E731
    if mode == "stop":
        assert probe.wait(lambda: probe.diagnostics.get("finished") == "True"), log.read_text()
        count = len(probe.setpoints)
        probe.spin_for(0.5)
        assert len(probe.setpoints) == count > 0, "published after the end with loop and hold off"
        assert max(times()) <= duration
    elif mode == "hold":
        assert probe.wait(lambda: sum(t == duration for t in times()) >= 5), log.read_text()
        held = [m for m in probe.setpoints if m.trajectory_time == duration]
        for msg in held:  # the final point, at rest
            end = trajectory.sample(duration).position
            np.testing.assert_allclose([msg.position.x, msg.position.y, msg.position.z], end, atol=1e-12)
            assert (msg.velocity.x, msg.velocity.y, msg.velocity.z) == (0.0, 0.0, 0.0)
        moving = [m for m in probe.setpoints if m.trajectory_time < duration]
        assert_setpoints_follow(moving, trajectory, "circle")
    else:
        assert probe.wait(lambda: any(b < a for a, b in zip(times(), times()[1:], strict=False))
                          and len(probe.setpoints) >= 60), log.read_text()
        assert max(times()) <= duration
        for msg in probe.setpoints:
            sample = trajectory.sample(msg.trajectory_time)
            np.testing.assert_allclose([msg.position.x, msg.position.y, msg.position.z], sample.position,
                                       atol=1e-12)
    # lead_s: sampled (and stamped) 0.1 s ahead, so even the first setpoint is at t >= lead_s
    assert probe.setpoints[0].trajectory_time >= 0.1 or mode == "loop"
    assert proc.poll() is None


@pytest.mark.ros
def test_unreachable_trajectory_is_refused_then_select_and_start_a_valid_one(trajectory_run):
    probe, proc, log = trajectory_run(trajectory__circle__center_m=[0.0, -0.005, 0.30])
    unreachable = configured_trajectory("circle", center_m=[0.0, -0.005, 0.30])
    report = check_reachable(unreachable, ManipulatorGeometry.default(str(PARAMS_FILE)))
    assert not report.reachable

    response = probe.call(START)
    assert not response.success
    assert report.message in response.message  # which sample, and how far from the closest reachable point
    assert "UNREACHABLE" in response.message and "mm from the closest reachable point" in response.message
    probe.spin_for(0.3)
    assert probe.setpoints == []
    assert probe.wait(lambda: probe.level == 1), "no WARN in /diagnostics after a refused start"

    missing = probe.set(trajectory__name="waypoints", trajectory__waypoints__file="/no/such/waypoints.yaml")
    assert all(r.successful for r in missing)
    refused = probe.call(START)
    assert not refused.success and "waypoints file not found: /no/such/waypoints.yaml" in refused.message
    probe.spin_for(0.2)
    assert probe.setpoints == []

    [rejected] = probe.set(trajectory__name="no_such_trajectory")
    assert not rejected.successful and "unknown trajectory" in rejected.reason

    results = probe.set(trajectory__name="waypoints", trajectory__waypoints__file=str(WAYPOINTS_FILE))
    assert all(r.successful for r in results), results
    selected = probe.call(SELECT)
    assert selected.success, selected.message
    assert selected.message.startswith("selected waypoints")
    probe.spin_for(0.2)
    assert probe.setpoints == [], "select must not start"
    assert probe.call(START).success
    assert probe.wait(lambda: len(probe.setpoints) >= 30), log.read_text()
    assert_setpoints_follow(probe.setpoints, load_waypoints(WAYPOINTS_FILE), "waypoints")
    assert proc.poll() is None


@pytest.mark.ros
def test_autostart_plays_the_waypoint_file(trajectory_run):
    probe, proc, log = trajectory_run(autostart=True, trajectory__name="waypoints",
                                      trajectory__waypoints__file=str(WAYPOINTS_FILE))
    assert probe.wait(lambda: len(probe.setpoints) >= 30), log.read_text()
    assert_setpoints_follow(probe.setpoints, load_waypoints(WAYPOINTS_FILE), "waypoints")
    assert "autostart: started waypoints" in log.read_text()
    assert proc.poll() is None


@pytest.mark.ros
def test_hold_publishes_the_point_at_rest(trajectory_run):
    point = [0.03, -0.02, 0.2]
    probe, proc, log = trajectory_run(trajectory__name="hold", trajectory__hold__position_m=point,
                                      trajectory__hold__duration_s=0.2)
    response = probe.call(START)
    assert response.success, response.message
    assert probe.wait(lambda: sum(m.trajectory_time == 0.2 for m in probe.setpoints) >= 5), log.read_text()
    for msg in probe.setpoints:
        assert [msg.position.x, msg.position.y, msg.position.z] == pytest.approx(point, abs=1e-12)
        assert (msg.velocity.x, msg.velocity.y, msg.velocity.z) == (0.0, 0.0, 0.0)
        assert msg.trajectory_name == "hold"
    assert proc.poll() is None
