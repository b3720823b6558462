"""Two hosts over real DDS: driver_node in one network namespace, the rest of the suite in another.

The namespaces are joined by a veth pair with test-host addresses (198.18.0.0/15, the benchmarking range,
one /24 per DDS domain so concurrent runs never share a subnet), no default route, and a multicast route
224.0.0.0/4 on the veth in each namespace for DDS discovery. Every node runs with
``ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`` and ``FASTDDS_BUILTIN_TRANSPORTS=UDPv4`` (two real hosts share no
memory: without it Fast DDS could carry the data over shared memory past the cut link).

Host A: ``cbha run --only driver_node --hold --no-recorder``; host B: ``cbha run --skip driver_node
--validate`` (recorder, fk, ik, trajectory: the approach and the eq. 10 circle). The link is cut for 1.5 s
mid-circle (``ip link set ... down``). Truth from the bag recorded on host B: before the cut the loop tracks
the circle (FK of the measured lengths vs the setpoints); during the cut no measurement crosses, ik_node
reports NO_FEEDBACK and holds its command exactly (and no command step is ever above the IK's tube-rate
limit); after the link returns the measurements resume and the loop tracks the circle again.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from helpers.ros_env import REPO, read_until

from cbha_kinematics.geometry import ManipulatorGeometry
from cbha_kinematics.kinematics import batch_tip_pose
from cbha_kinematics.status import IKStatusCode as C

pytestmark = [pytest.mark.ros, pytest.mark.slow]

GEOMETRY = ManipulatorGeometry.default()
CUT_S = 1.5


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


@pytest.fixture
def hosts(ros_domain):
    """Two network namespaces joined by a veth pair: yields (namespace A, namespace B, veth in A)."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("needs root and iproute2 to create network namespaces")
    tag = f"{os.getpid() % 100000}{ros_domain}"
    ns_a, ns_b, veth_a, veth_b = f"cbha{tag}a", f"cbha{tag}b", f"cbv{tag}a", f"cbv{tag}b"
    try:
        _ip("netns", "add", ns_a)
    except subprocess.CalledProcessError as exc:
        pytest.skip(f"cannot create a network namespace here: {exc.stderr.strip()}")
    try:
        _ip("netns", "add", ns_b)
        _ip("link", "add", veth_a, "type", "veth", "peer", "name", veth_b)
        for ns, veth, host in ((ns_a, veth_a, 1), (ns_b, veth_b, 2)):
            _ip("link", "set", veth, "netns", ns)
            _ip("-n", ns, "addr", "add", f"198.18.{ros_domain}.{host}/24", "dev", veth)
            _ip("-n", ns, "link", "set", veth, "up")
            _ip("-n", ns, "link", "set", "lo", "up")
            _ip("-n", ns, "route", "add", "224.0.0.0/4", "dev", veth)
        yield ns_a, ns_b, veth_a
    finally:
        for ns in (ns_a, ns_b):
            subprocess.run(["ip", "netns", "delete", ns], capture_output=True)  # deletes the veth pair too


def _cbha_run(ns: str, domain: int, tmp: Path, name: str, *args: str) -> subprocess.Popen:
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET",
               FASTDDS_BUILTIN_TRANSPORTS="UDPv4", PYTHONUNBUFFERED="1")
    cmd = ["ip", "netns", "exec", ns, "cbha", "run", "--name", name, "--domain-id", str(domain),
           "--bags-dir", str(tmp / "bags"), "--log-dir", str(tmp / "logs"),
           "--json", str(tmp / f"{name}.json"), "--startup-timeout", "60", *args]
    return subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, start_new_session=True)



def _messages(bag: Path) -> dict[str, list]:
    from rosbags.highlevel import AnyReader

    out: dict[str, list] = {}
    with AnyReader([bag]) as reader:
        for conn, _, raw in reader.messages():
            out.setdefault(conn.topic, []).append(reader.deserialize(raw, conn.msgtype))
    return out


def _stamp(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def test_two_hosts_link_cut_mid_circle_holds_with_no_feedback_and_recovers(hosts, ros_domain, tmp_path):
    ns_a, ns_b, veth_a = hosts
    host_a = _cbha_run(ns_a, ros_domain, tmp_path, "host_a", "--only", "driver_node", "--hold",
                       "--no-recorder")
    host_b = None
    try:
        host_b = _cbha_run(ns_b, ros_domain, tmp_path, "host_b", "--skip", "driver_node", "--validate")
        lines_b = read_until(host_b, "started circle", 120.0)
        time.sleep(5.0)  # mid-circle, tracking
        t_cut = time.time()
        _ip("-n", ns_a, "link", "set", veth_a, "down")
        time.sleep(CUT_S)
        _ip("-n", ns_a, "link", "set", veth_a, "up")
        t_back = time.time()
        out_b, _ = host_b.communicate(timeout=120)
        text_b = "".join(lines_b) + out_b
        assert host_b.returncode == 0, text_b
        host_a.send_signal(signal.SIGINT)
        out_a, _ = host_a.communicate(timeout=60)
        assert host_a.returncode == 0 and "ready" in out_a, out_a
    finally:
        for proc in (host_a, host_b):
            if proc is not None and proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
    print(text_b)
    bag = Path(json.loads((tmp_path / "host_b.json").read_text())["bag"])
    messages = _messages(bag)

    # Before the cut: the loop tracks the circle across the link (FK of measured vs the setpoint).
    sp = np.array(sorted((_stamp(m), m.position.x, m.position.y, m.position.z)
                         for m in messages["/cbha/setpoint"]))
    measured = [(_stamp(m), np.array(m.lengths)) for m in messages["/cbha/tube_lengths/measured"]]

    def tracking_error_mm(t0: float, t1: float) -> float:
        rows = [(t, lengths) for t, lengths in measured if t0 <= t <= t1]
        assert len(rows) > 100, f"only {len(rows)} measurements in [{t0 - t_cut:.1f}, {t1 - t_cut:.1f}] s"
        t = np.array([r[0] for r in rows])
        tip = batch_tip_pose(np.array([r[1] for r in rows]), GEOMETRY)[:, 2:]
        desired = np.column_stack([np.interp(t, sp[:, 0], sp[:, k]) for k in (1, 2, 3)])
        return float(np.mean(np.linalg.norm(tip - desired, axis=1)) * 1e3)

    before = tracking_error_mm(t_cut - 3.0, t_cut)
    after = tracking_error_mm(t_back + 2.0, t_back + 4.0)  # (before: measured up to the cut)
    print(f"two hosts: tracking error mean {before:.3f} mm before the cut, {after:.3f} mm after it")
    assert before < 1.0 and after < 1.0, (before, after)

    # The cut, seen in the recorded measurements: the one long gap, about CUT_S, between the ip commands.
    t_meas = np.array([t for t, _ in measured])
    gap = int(np.argmax(np.diff(t_meas)))
    t_last, t_first = t_meas[gap], t_meas[gap + 1]
    assert CUT_S - 0.2 < t_first - t_last < CUT_S + 0.5, f"measurement gap {t_first - t_last:.3f} s"
    assert t_cut - 0.1 < t_last and t_first < t_back + 0.5, "the gap is not the link cut"
    # During it the IK reports NO_FEEDBACK (after its feedback_timeout_s, 0.25 s) and holds.
    status = [(_stamp(m), int(m.code)) for m in messages["/cbha/ik/status"]]
    cut_codes = {code for t, code in status if t_last + 0.3 < t < t_first}
    assert cut_codes == {C.NO_FEEDBACK}, {C(c).name for c in cut_codes}
    commands = sorted((_stamp(m), np.array(m.lengths)) for m in messages["/cbha/tube_lengths/setpoint"])
    cmd_t = np.array([c[0] for c in commands])
    cmd = np.array([c[1] for c in commands])
    held = cmd[(cmd_t > t_last + 0.3) & (cmd_t < t_first)]
    assert len(held) > 50 and np.ptp(held, axis=0).max() == 0.0, "commands moved during NO_FEEDBACK"
    # Never a command step above the tube-rate limit (0.1 m/s, config/cbha.yaml) over the time between.
    steps = np.abs(np.diff(cmd, axis=0)).max(axis=1)
    limit = 0.1 * np.maximum(np.diff(cmd_t), 0.01) + 1e-9
    assert np.all(steps <= limit * 1.5), f"max step {steps.max() * 1e3:.3f} mm"
    # After the link returns: feedback again and tracking codes.
    tracking = {C.OK, C.RATE_LIMITED, C.TUBE_LIMIT, C.NEAR_SINGULARITY}
    assert {code for t, code in status if t_first + 2.0 < t < t_first + 4.0} <= tracking
