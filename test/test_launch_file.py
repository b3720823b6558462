"""launch/cbha_sim.launch.py is right for a real Jazzy install (launch/launch_ros do not exist here).

Two checks without the launch packages: the file's syntax tree (what it imports, declares and names), and
running it against minimal stand-ins for launch/launch_ros that record the Node actions it creates, so
the executables, parameter files and per-node overrides it would hand to each process are checked
against setup.py, the installed share/ directory and the parameters the nodes declare.
"""

from __future__ import annotations

import ast
import importlib.util
import sys
import types
from pathlib import Path

import pytest
from ament_index_python.packages import get_package_share_directory
from helpers.ros_env import REPO

from cbha_kinematics.names import COMPOSABLE_NODES, NODES, SUITE_PROCESS
from cbha_kinematics.nodes.driver_node import PARAMETERS as DRIVER_PARAMETERS
from cbha_kinematics.nodes.ik_node import PARAMETERS as IK_PARAMETERS
from cbha_kinematics.nodes.recorder_node import PARAMETERS as RECORDER_PARAMETERS
from cbha_kinematics.nodes.trajectory_node import PARAMETERS as TRAJECTORY_PARAMETERS

LAUNCH_FILE = REPO / "launch/cbha_sim.launch.py"
PACKAGE = "cbha_kinematics"
ARGUMENTS = {"params_file", "gains_preset", "bag_name", "autostart_trajectory"}


def setup_executables() -> set[str]:
    tree = ast.parse((REPO / "setup.py").read_text())
    for node in ast.walk(tree):
        names = [getattr(t, "id", "") for t in getattr(node, "targets", [])]
        if isinstance(node, ast.Assign) and "CONSOLE_SCRIPTS" in names:
            return {entry.split("=")[0].strip() for entry in ast.literal_eval(node.value)}
    raise AssertionError("setup.py has no CONSOLE_SCRIPTS")


def test_launch_file_syntax_imports_and_declarations():
    tree = ast.parse(LAUNCH_FILE.read_text(), filename=str(LAUNCH_FILE))
    functions = {n.name: n for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert "generate_launch_description" in functions
    assert not functions["generate_launch_description"].args.args, "launch calls it with no arguments"

    imported = {(n.module or "").split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    imported |= {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    # cbha_kinematics: this package, installed beside the launch file (its names module)
    stock = {"__future__", "os", "pathlib", "tempfile", "launch", "launch_ros", "ament_index_python"}
    assert imported <= stock | {"cbha_kinematics"}, (
        f"imports beyond a stock Jazzy install and this package: {imported}")

    declared = {c.args[0].value for c in ast.walk(tree) if isinstance(c, ast.Call)
                and getattr(c.func, "id", "") == "DeclareLaunchArgument"}
    assert declared >= ARGUMENTS
    launched = {a.name for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)
                and n.module == "cbha_kinematics.names" for a in n.names}
    assert {"NODES", "GAIN_PRESETS"} <= launched, "node list and presets: the ones `cbha run` uses"
    assert set(NODES) == {e for e in setup_executables() if e.endswith("_node")} - {SUITE_PROCESS}
    assert NODES[0] == "recorder_node", "the recorder must start first to record the whole run"


# --- stand-ins for launch / launch_ros: record what the launch file builds --------------------------
class _Action:
    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


class _LaunchConfiguration:
    def __init__(self, name: str):
        self.name = name

    def perform(self, context) -> str:
        return context.values[self.name]


def _stub_modules() -> dict[str, types.ModuleType]:
    launch = types.ModuleType("launch")
    launch.LaunchDescription = type("LaunchDescription", (_Action,), {})
    launch.LaunchContext = object
    actions = types.ModuleType("launch.actions")
    actions.DeclareLaunchArgument = type("DeclareLaunchArgument", (_Action,), {})
    actions.OpaqueFunction = type("OpaqueFunction", (_Action,), {})
    substitutions = types.ModuleType("launch.substitutions")
    substitutions.LaunchConfiguration = _LaunchConfiguration
    launch_ros = types.ModuleType("launch_ros")
    ros_actions = types.ModuleType("launch_ros.actions")
    ros_actions.Node = type("Node", (_Action,), {})
    return {"launch": launch, "launch.actions": actions, "launch.substitutions": substitutions,
            "launch_ros": launch_ros, "launch_ros.actions": ros_actions}


@pytest.fixture
def launch_nodes(monkeypatch):
    """Run the launch file on stand-ins; returns f(**launch_args) -> {node name: Node kwargs}."""
    for name, module in _stub_modules().items():
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location("cbha_sim_launch", LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    description = module.generate_launch_description()
    entities = description.args[0]
    defaults = {a.args[0]: a.kwargs["default_value"] for a in entities
                if type(a).__name__ == "DeclareLaunchArgument"}
    (opaque,) = [a for a in entities if type(a).__name__ == "OpaqueFunction"]

    def run(**arguments: str) -> dict[str, dict]:
        unknown = set(arguments) - set(defaults)
        assert not unknown, f"not launch arguments: {unknown}"
        context = types.SimpleNamespace(values={**defaults, **arguments})
        # keyed by node name; the composed process (which must not rename its nodes) by its executable
        return {n.kwargs.get("name", n.kwargs["executable"]): n.kwargs
                for n in opaque.kwargs["function"](context)}

    return run, defaults


def test_every_node_gets_the_installed_params_file(launch_nodes):
    run, defaults = launch_nodes
    share = Path(get_package_share_directory(PACKAGE))
    installed = share / "config/cbha.yaml"
    assert Path(defaults["params_file"]) == installed
    assert installed.read_bytes() == (REPO / "config/cbha.yaml").read_bytes()

    nodes = run()
    assert set(nodes) == {e for e in setup_executables() if e.endswith("_node")} - {SUITE_PROCESS}
    for name, kwargs in nodes.items():
        assert kwargs["package"] == PACKAGE and kwargs["executable"] == name
        files = [p for p in kwargs["parameters"] if isinstance(p, str)]
        assert files == [str(installed)], f"{name} gets {files}"
    assert nodes["trajectory_node"]["parameters"][-1] == {"autostart": False}
    assert nodes["recorder_node"]["parameters"][-1] == {"bag_path": "", "params_file": str(installed)}


def test_launch_arguments_reach_the_nodes(launch_nodes, tmp_path):
    run, _ = launch_nodes
    share = Path(get_package_share_directory(PACKAGE))
    mine = tmp_path / "mine.yaml"
    mine.write_text((REPO / "config/cbha.yaml").read_text())
    nodes = run(params_file=str(mine), gains_preset="paper", bag_name="circle_01",
                autostart_trajectory="true")
    paper = share / "config/paper_gains.yaml"
    assert paper.is_file()
    for name, kwargs in nodes.items():
        files = [p for p in kwargs["parameters"] if isinstance(p, str)]
        assert files == [str(mine), str(paper)], f"{name} gets {files}"
    assert nodes["trajectory_node"]["parameters"][-1] == {"autostart": True}
    assert {kwargs["namespace"] for kwargs in nodes.values()} == {"/cbha"}
    assert {kwargs["namespace"] for kwargs in run(namespace="/arm2").values()} == {"/arm2"}
    assert nodes["recorder_node"]["parameters"][-1] == {"bag_path": "bags/circle_01",
                                                        "params_file": str(mine)}
    # a preset given as a path is used as is
    ik_files = [p for p in run(gains_preset=str(mine))["ik_node"]["parameters"] if isinstance(p, str)]
    assert ik_files[-1] == str(mine)

    with pytest.raises(ValueError, match="autostart_trajectory"):
        run(autostart_trajectory="yes")
    with pytest.raises(FileNotFoundError, match=r"no_such\.yaml"):
        run(params_file=str(tmp_path / "no_such.yaml"))


def test_per_node_overrides_are_parameters_the_nodes_declare(launch_nodes):
    run, _ = launch_nodes
    nodes = run()
    assert set(nodes["trajectory_node"]["parameters"][-1]) <= {s.name for s in TRAJECTORY_PARAMETERS}
    declared = {s.name for s in RECORDER_PARAMETERS}
    assert set(nodes["recorder_node"]["parameters"][-1]) <= declared, declared


def test_every_node_is_respawned(launch_nodes):
    """Issue 11 finding 7: a node that dies is restarted by launch (as `cbha run --respawn`)."""
    run, _ = launch_nodes
    for name, kwargs in run().items():
        assert kwargs.get("respawn") is True and kwargs.get("respawn_delay", 0) > 0, name


def test_use_sim_time_puts_every_node_on_the_lockstep_clock(launch_nodes, tmp_path):
    """use_sim_time:=true: every node on /clock, the periods from the rates of the params file (written
    here: ik 50 Hz, trajectory 25 Hz, driver 400 Hz), the clock running from the start."""
    import yaml

    run, defaults = launch_nodes
    assert defaults["use_sim_time"] == "false"
    assert all("use_sim_time" not in k["parameters"][-1] for k in run().values()
               if isinstance(k["parameters"][-1], dict))
    doc = yaml.safe_load((REPO / "config/cbha.yaml").read_text())
    doc["/**/ik_node"]["ros__parameters"]["ik"]["rate_hz"] = 50.0
    doc["/**/trajectory_node"]["ros__parameters"]["rate_hz"] = 25.0
    doc["/**/driver_node"]["ros__parameters"]["driver"]["sensor_rate_hz"] = 400.0
    mine = tmp_path / "rates.yaml"
    mine.write_text(yaml.safe_dump(doc))
    nodes = run(params_file=str(mine), use_sim_time="true", realtime_factor="1.5")
    last = {name: kwargs["parameters"][-1] for name, kwargs in nodes.items()}
    assert all(p["use_sim_time"] is True for p in last.values())
    driver, ik = last["driver_node"], last["ik_node"]
    assert driver["sim.command_period_s"] == pytest.approx(1 / 50.0)
    assert driver["sim.realtime_factor"] == 1.5 and driver["sim.pause_at_s"] < 0  # runs from the start
    assert ik["lockstep.setpoint_period_s"] == pytest.approx(1 / 25.0)
    assert ik["lockstep.measurement_period_s"] == pytest.approx(1 / 400.0)
    assert last["trajectory_node"]["autostart"] is False  # the other overrides stay
    assert set(driver) - {"use_sim_time"} <= {s.name for s in DRIVER_PARAMETERS}
    assert set(ik) - {"use_sim_time"} <= {s.name for s in IK_PARAMETERS}
    with pytest.raises(ValueError, match="use_sim_time"):
        run(use_sim_time="1")
    with pytest.raises(ValueError, match="realtime_factor"):
        run(use_sim_time="true", realtime_factor="-2")



def _flatten(tree: dict, prefix: str = "") -> dict[str, object]:
    """A params-file section as dotted names -> values (what a parameter dict holds)."""
    flat: dict[str, object] = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            flat.update(_flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def test_use_composition_puts_the_control_nodes_in_one_process_with_own_sections(launch_nodes):
    """use_composition:=true: the recorder its own node, the four control nodes in one suite_node process
    (not renamed); the per-node overrides reach only their node, through a section of their own in a
    params file (a dict given to a process would apply to every node in it)."""
    import yaml

    run, defaults = launch_nodes
    assert defaults["use_composition"] == "false"
    nodes = run(use_composition="true", use_sim_time="true", autostart_trajectory="true")
    assert set(nodes) == {"recorder_node", SUITE_PROCESS}
    suite = nodes[SUITE_PROCESS]
    assert suite["executable"] == SUITE_PROCESS and "name" not in suite and suite["namespace"] == "/cbha"
    assert suite["arguments"] == ["--nodes", ",".join(COMPOSABLE_NODES)]
    assert suite["respawn"] is True
    assert all(isinstance(p, str) for p in suite["parameters"]), "no dict: it would reach every node"
    assert suite["parameters"][0] == defaults["params_file"]
    sections: dict[str, dict] = {}
    for path in suite["parameters"][1:]:
        for key, value in yaml.safe_load(Path(path).read_text()).items():
            sections[key] = value["ros__parameters"]
    separate = run(use_sim_time="true", autostart_trajectory="true")  # the same overrides, node by node
    for name in COMPOSABLE_NODES:
        expected = {k: list(v) if isinstance(v, tuple) else v
                    for k, v in separate[name]["parameters"][-1].items()}
        assert _flatten(sections[f"/**/{name}"]) == expected, name
    with pytest.raises(ValueError, match="use_composition"):
        run(use_composition="yes")
