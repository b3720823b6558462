"""suite_node: several nodes in one process (`cbha run`'s default), each with its own name and parameters.

Truth: what was written into each node's own section of the params files, read back over the nodes'
parameter services; the node list as argparse rejects it. The closed loop composed is covered by
test_closed_loop (the `cbha run` tests) and test_simtime (a composed and a separate run record the same
commands, message for message).
"""

from __future__ import annotations

import subprocess
import sys
import threading
import time

import pytest
from helpers.ros_env import REPO, child_env, close_node, spawn, stop, wait_until

from cbha_kinematics.cli.process_group import find_executable, ros_args, write_overrides_file
from cbha_kinematics.names import COMPOSABLE_NODES
from cbha_kinematics.nodes.suite_node import node_factory, parse_nodes


def test_the_node_list_is_put_in_start_order_and_bad_lists_are_named():
    assert parse_nodes("trajectory_node, fk_node,driver_node") == \
        ["driver_node", "fk_node", "trajectory_node"]
    assert parse_nodes(",".join(reversed(COMPOSABLE_NODES))) == list(COMPOSABLE_NODES)
    with pytest.raises(ValueError, match="unknown node 'recorder_node'"):
        parse_nodes("fk_node,recorder_node")  # the recorder is never composed
    with pytest.raises(ValueError, match="named twice"):
        parse_nodes("fk_node,fk_node")
    with pytest.raises(ValueError, match="no node named"):
        parse_nodes(" , ")
    with pytest.raises(ValueError, match="cannot hold 'view_node'"):
        node_factory("view_node")


def test_an_unknown_node_is_refused_before_rclpy_starts(ros_domain):
    result = subprocess.run([find_executable("suite_node"), "--nodes", "ik_node,recorder_node"],
                            capture_output=True, text=True, env=child_env(ros_domain), timeout=60)
    assert result.returncode == 2, result
    assert "unknown node 'recorder_node'" in result.stderr, result.stderr


class ParameterProbe:
    """A test-process node that reads other nodes' parameters (GetParameters) and the node names."""

    def __init__(self, domain: int) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self._rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node("suite_probe", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # the context was shut down under the spin
                return

    def names(self) -> set[str]:
        return {f"{ns.rstrip('/')}/{n}" for n, ns in self.node.get_node_names_and_namespaces()}

    def get(self, node: str, name: str) -> object:
        """The value of parameter ``name`` on ``node``; None when the node does not declare it (rclpy
        answers a request with an undeclared name with no values)."""
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import parameter_value_to_python

        from cbha_kinematics.nodes.common import call_service

        client = self.node.create_client(GetParameters, f"{node}/get_parameters")
        try:
            assert client.wait_for_service(timeout_sec=30.0), f"{node}/get_parameters not available"
            response = call_service(client, GetParameters.Request(names=[name]), wait_until, 30.0)
            assert response is not None, f"no answer from {node}/get_parameters"
            return parameter_value_to_python(response.values[0]) if response.values else None
        finally:
            self.node.destroy_client(client)

    def close(self) -> None:
        close_node(self._rclpy, self.context, self.executor, self.node, self.thread)


@pytest.mark.ros
def test_composed_nodes_keep_their_own_names_and_parameter_sections(tmp_path, ros_domain):
    """One suite_node process with fk_node and ik_node under /arm7: each node is in the graph under its own
    name, reads its own section of a per-node overrides file (ik 50 Hz, fk markers at 5 Hz) and does not
    see the other's parameters; SIGINT stops the process cleanly."""
    files = [REPO / "config/cbha.yaml",
             write_overrides_file(tmp_path / "ik.yaml", "ik_node", {"ik.rate_hz": 50.0}),
             write_overrides_file(tmp_path / "fk.yaml", "fk_node", {"marker_rate_hz": 5.0})]
    cmd = [find_executable("suite_node"), "--nodes", "ik_node,fk_node", *ros_args(files, "/arm7")]
    proc = spawn(cmd, ros_domain, tmp_path / "suite_node.log")
    probe = ParameterProbe(ros_domain)
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not {"/arm7/ik_node", "/arm7/fk_node"} <= probe.names():
            assert proc.poll() is None, (tmp_path / "suite_node.log").read_text()
            time.sleep(0.1)
        assert {"/arm7/ik_node", "/arm7/fk_node"} <= probe.names(), probe.names()
        assert probe.get("/arm7/ik_node", "ik.rate_hz") == 50.0
        assert probe.get("/arm7/fk_node", "marker_rate_hz") == 5.0
        assert probe.get("/arm7/ik_node", "marker_rate_hz") is None  # fk's parameter is not ik's
        assert probe.get("/arm7/fk_node", "ik.rate_hz") is None
        # the shared section of config/cbha.yaml (the geometry) reaches both
        assert probe.get("/arm7/ik_node", "geometry.segment_count") == 2
        assert probe.get("/arm7/fk_node", "geometry.segment_count") == 2
    finally:
        probe.close()
        code = stop(proc, timeout_s=15)
    log = (tmp_path / "suite_node.log").read_text()
    assert code == 0, log
    assert "Traceback" not in log, log


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-v"]))
