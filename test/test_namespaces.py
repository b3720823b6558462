"""Several arms on one ROS_DOMAIN_ID (`cbha run --namespace`), and a suite split over two `cbha run`s
(--only / --skip, --hold printing 'ready'), over real DDS.

Truth: the bags read straight with rosbags (not the project's reader), FK of each arm's measured lengths vs
the point that arm (and only that arm) was told to hold.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
from helpers.ros_env import REPO, child_env, read_until

from cbha_kinematics.geometry import ManipulatorGeometry
from cbha_kinematics.kinematics import batch_tip_pose

pytestmark = pytest.mark.ros

GEOMETRY = ManipulatorGeometry.default()
TARGETS = {"/arm1": [0.03, -0.01, 0.205], "/arm2": [-0.03, 0.02, 0.205]}


def cbha_run(tmp_path: Path, domain: int, tag: str, *extra: str) -> subprocess.Popen:
    cmd = ["cbha", "run", "--name", f"{tag}_{uuid.uuid4().hex[:6]}", "--domain-id", str(domain),
           "--bags-dir", str(tmp_path / "bags"), "--log-dir", str(tmp_path / "logs"),
           "--json", str(tmp_path / f"{tag}.json"), *extra]
    return subprocess.Popen(cmd, cwd=REPO, env=child_env(domain), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)


def reap(*procs: subprocess.Popen) -> None:
    for proc in procs:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def bag_contents(bag: Path) -> tuple[set[str], set[str], set[str], np.ndarray]:
    """(topics, diagnostics hardware ids, TF child frames, measured lengths of the last 0.5 s) of the MCAP."""
    from rosbags.highlevel import AnyReader

    hardware: set[str] = set()
    frames: set[str] = set()
    rows: list[tuple[int, np.ndarray]] = []
    with AnyReader([bag]) as reader:
        topics = {c.topic for c in reader.connections if c.msgcount}
        for conn, t, raw in reader.messages():
            if conn.topic == "/diagnostics":
                hardware |= {s.hardware_id for s in reader.deserialize(raw, conn.msgtype).status}
            elif conn.topic in ("/tf", "/tf_static"):
                frames |= {t.child_frame_id for t in reader.deserialize(raw, conn.msgtype).transforms}
            elif conn.topic.endswith("/tube_lengths/measured"):
                rows.append((t, np.array(reader.deserialize(raw, conn.msgtype).lengths)))
    end = rows[-1][0]
    return topics, hardware, frames, np.array([r for t, r in rows if t > end - 0.5e9])


def test_two_namespaced_arms_on_one_domain_hold_their_own_points_and_record_only_their_own_topics(
        tmp_path, ros_domain):
    runs = {}
    for ns, target in TARGETS.items():
        runs[ns] = cbha_run(tmp_path, ros_domain, ns.strip("/"), "--namespace", ns, "--approach", "1.5",
                            "--settle", "1.5", "--set", "trajectory_node:trajectory.name=hold",
                            "--set", f"trajectory_node:trajectory.hold.position_m={target}",
                            "--set", "trajectory_node:trajectory.hold.duration_s=1.0")
    try:
        outs = {ns: proc.communicate(timeout=150)[0] for ns, proc in runs.items()}
    finally:
        reap(*runs.values())
    for ns, proc in runs.items():
        assert proc.returncode == 0, outs[ns]
        assert f"namespace {ns}" in outs[ns]
    for ns, target in TARGETS.items():
        summary = json.loads((tmp_path / f"{ns.strip('/')}.json").read_text())
        assert summary["namespace"] == ns and all(v["clean"] for v in summary["stop"].values())
        topics, hardware, frames, lengths = bag_contents(Path(summary["bag"]))
        shared = ("/diagnostics", "/tf", "/tf_static")  # global topics: the recorder keeps this arm's part
        foreign = sorted(t for t in topics if not t.startswith(ns + "/") and t not in shared)
        assert not foreign, f"{ns}'s bag holds {foreign}"
        assert f"{ns}/setpoint" in topics and f"{ns}/tube_lengths/measured" in topics
        assert hardware == {ns.strip("/")}, f"{ns}'s bag holds diagnostics of {hardware}"
        # each arm's TF tree under its own prefix (world -> arm1/cbha_base -> ... -> arm1/cbha_tip)
        prefix = ns.strip("/") + "/"
        assert frames == {prefix + f for f in ("cbha_base", "cbha_segment_1", "cbha_tip")}, frames
        tip = batch_tip_pose(lengths, GEOMETRY)[:, 2:].mean(axis=0)
        # each arm holds its own point (the two are 60 mm apart: cross-talk would show)
        assert np.linalg.norm(tip - np.array(target)) < 1.5e-3, (ns, tip, outs[ns])


def test_a_suite_split_over_two_runs_with_only_and_skip_comes_up_and_holds_until_sigint(tmp_path, ros_domain):
    domain = ros_domain
    main = cbha_run(tmp_path, domain, "main", "--hold", "--skip", "ik_node,recorder_node", "--no-recorder")
    other = cbha_run(tmp_path, domain, "other", "--hold", "--only", "ik_node", "--no-recorder")
    try:
        out_main = "".join(read_until(main, "ready", 90, exact=True))
        out_other = "".join(read_until(other, "ready", 90, exact=True))
        assert "expected elsewhere on the network: ik_node" in out_main
        assert "driver_node, fk_node, trajectory_node" in out_other  # expected elsewhere
        time.sleep(1.0)  # both stay up
        assert main.poll() is None and other.poll() is None
        for proc in (main, other):
            proc.send_signal(signal.SIGINT)
        try:
            out_main += main.communicate(timeout=90)[0]
            out_other += other.communicate(timeout=90)[0]
        except subprocess.TimeoutExpired:
            logs = "\n".join(f"--- {log.name}:\n{log.read_text()[-1500:]}"
                             for log in (tmp_path / "logs").rglob("*.log"))
            raise AssertionError(f"not stopped 90 s after SIGINT:\n{out_main}\n{out_other}\n{logs}") from None
    finally:
        reap(main, other)
    assert main.returncode == 0, out_main
    assert other.returncode == 0, out_other
    # The three local control nodes of "main" share one process (cbha run's default); "other" has one node.
    main_summary = json.loads((tmp_path / "main.json").read_text())
    assert set(main_summary["stop"]) == {"suite_node"}, main_summary["stop"]
    assert main_summary["processes"] == {"suite_node": ["driver_node", "fk_node", "trajectory_node"]}
    assert set(json.loads((tmp_path / "other.json").read_text())["stop"]) == {"ik_node"}


def test_bad_only_and_skip_lists_are_named():
    from cbha_kinematics.cli.run_command import selected_nodes

    assert selected_nodes("ik_node, fk_node", "") == ("fk_node", "ik_node")
    assert selected_nodes("", "recorder_node") == ("driver_node", "fk_node", "ik_node", "trajectory_node")
    with pytest.raises(ValueError, match="unknown node"):
        selected_nodes("ik", "")
    with pytest.raises(ValueError, match="no node left"):
        selected_nodes("ik_node", "ik_node")


def test_frame_names_carry_the_namespace_except_in_the_default_one():
    from cbha_kinematics import names

    assert names.frame(names.BASE_FRAME, "/cbha") == "cbha_base"  # the single-arm default: plain names
    assert names.frame(names.TIP_FRAME, "/arm1") == "arm1/cbha_tip"
    assert names.frame("cbha_segment_1", "/lab/arm2/") == "lab/arm2/cbha_segment_1"  # tf2 ids: no leading /
    assert names.frame_prefix("/") == ""
