"""The parameter schema (cbha_kinematics/schema/*.yaml): its parser, the config files and the docs held to it.

No ROS needed: the schema and its checks are core (rclpy-free).
"""

from __future__ import annotations

import dataclasses
import math
import re
import subprocess
import sys
import textwrap

import pytest
from helpers.ros_env import REPO

from cbha_kinematics import names, parameters
from cbha_kinematics.geometry import ManipulatorGeometry
from cbha_kinematics.parameters import ParameterSpec, check_params_file


@pytest.fixture
def schema_dir(tmp_path, monkeypatch):
    """A scratch schema directory (the loader's cache is cleared before and after)."""
    monkeypatch.setattr(parameters, "SCHEMA_DIR", tmp_path)
    parameters._load.cache_clear()
    (tmp_path / "shared.yaml").write_text('"/**": {}\n')
    yield tmp_path
    parameters._load.cache_clear()


def write_node(directory, body: str, node: str = "demo_node") -> None:
    (directory / f"{node}.yaml").write_text(f"{node}:\n" + textwrap.indent(textwrap.dedent(body), "  "))


def test_every_node_of_the_suite_has_a_schema_and_every_entry_is_valid():
    assert set(names.NODES) <= set(parameters.node_names())
    for node in parameters.node_names():
        for spec in parameters.schema(node).values():
            assert spec.description, spec.name
            assert spec.check(spec.default) is None, spec.name


def test_parser_reads_groups_types_bounds_and_choices(schema_dir):
    write_node(schema_dir, """
        rate_hz:
          type: double
          default_value: 100          # an int for a double: a double
          description: "cycle rate [Hz]"
          validation:
            bounds<>: [1.0, 500.0]
        ik:
          task:
            type: string
            default_value: position
            description: "the task"
            read_only: true
            validation:
              one_of<>: [[position, pose]]
          gains:
            type: double_array
            default_value: [1.0, 2.0]
            description: "K"
            validation:
              bounds<>: [0.0, 10.0]
    """)
    specs = parameters.node_schema("demo_node")
    assert list(specs) == ["rate_hz", "ik.task", "ik.gains"]
    rate = specs["rate_hz"]
    assert rate.default == 100.0 and isinstance(rate.default, float) and rate.type_name == "double"
    assert (rate.minimum, rate.maximum, rate.read_only) == (1.0, 500.0, False)
    assert specs["ik.task"].choices == ("position", "pose") and specs["ik.task"].read_only
    assert specs["ik.gains"].type_name == "double_array"
    assert parameters.defaults("demo_node", "ik") == {"task": "position", "gains": (1.0, 2.0)}
    assert parameters.defaults("demo_node") == {"rate_hz": 100.0}


BOUNDS_01, BOUNDS_10 = "validation: {bounds<>: [0.0, 1.0]}\n", "validation: {bounds<>: [1.0, 0.0]}\n"


@pytest.mark.parametrize("entry, message", [
    ("type: double\ndefault_value: 1.0\n", "description is required"),
    ("type: double\ndefault_value: 1.0\ndescription: x\ncolour: red\n", "unknown key"),
    ("type: float\ndefault_value: 1.0\ndescription: x\n", "unknown type"),
    ("type: int\ndefault_value: 1.5\ndescription: x\n", "is not a int"),
    ("type: double\ndefault_value: 9.0\ndescription: x\n" + BOUNDS_01, "above the maximum"),
    ("type: double\ndefault_value: 0.5\ndescription: x\n" + BOUNDS_10, "must be [min, max]"),
    ("type: string\ndefault_value: c\ndescription: x\nvalidation: {one_of<>: [[a, b]]}\n", "not one of a, b"),
    ("type: double\ndescription: x\n", "needs default_value or default_from"),
])
def test_parser_rejects_a_bad_entry_naming_it(schema_dir, entry, message):
    write_node(schema_dir, "bad:\n" + textwrap.indent(entry, "  "))
    with pytest.raises(ValueError, match=re.escape(message)) as info:
        parameters.node_schema("demo_node")
    assert "bad" in str(info.value)


def test_default_from_takes_the_value_from_its_home_in_code(schema_dir):
    write_node(schema_dir, """
        topics:
          type: string_array
          default_from: cbha_kinematics.names:TOPIC_TYPES
          description: "topics"
    """)
    assert parameters.node_schema("demo_node")["topics"].default == list(names.TOPIC_TYPES)


def test_spec_check_covers_type_array_elements_finiteness_and_choices():
    gains = ParameterSpec("ik.gains", [1.0, 2.0], "K", 0.0, 10.0)
    assert gains.check([0.0, 10.0]) is None
    assert "above the maximum" in gains.check([1.0, 11.0])
    assert "not finite" in gains.check([1.0, math.nan])
    assert "expected double_array" in gains.check([1, 2])  # ints: rclpy would refuse the type too
    mode = ParameterSpec("driver.deactivate_mode", "hold", "mode", choices=("hold", "vent"))
    assert mode.check("vent") is None
    assert mode.check("explode") == "driver.deactivate_mode: 'explode' is not one of hold, vent"
    assert "expected bool" in ParameterSpec("flag", True, "f").check(1)


def test_config_files_are_valid_against_the_schema():
    for path in sorted((REPO / "config").glob("*.yaml")):
        if "ros__parameters" not in path.read_text():
            continue  # a data file (waypoints), not a params file
        assert check_params_file(path) == [], path


def test_params_file_check_finds_typos_wrong_types_and_unknown_nodes(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(textwrap.dedent("""
        /**:
          ros__parameters:
            geometry: {segment_count: 2, tube_lenght_min_m: 0.09}
        ik_node:
          ros__parameters:
            ik: {rate_hzz: 100.0, gains: [1.0, 1.0, 40.0, 40.0, -1.0]}
            feedback: psychic
        driver_node:
          ros__parameters:
            pneumatics: {kp_pa_per_m: 1.1e7}
        ik_nodee:
          ros__parameters: {}
    """))
    problems = "\n".join(check_params_file(bad))
    for expected in ("geometry.tube_lenght_min_m: not a declared parameter",
                     "ik.rate_hzz: not a declared parameter", "ik.gains: -1.0 is below the minimum",
                     "feedback: 'psychic' is not one of",
                     "pneumatics.kp_pa_per_m: expected double, got string",
                     "section 'ik_nodee': no node of that name"):
        assert expected in problems, problems


def test_core_defaults_come_from_the_schema():
    """The dataclasses' defaults are the schema's (derived), and equal independent sources: Table 1 of the
    paper for the chamber volumes, the geometry dataclass (held equal: its defaults are per segment)."""
    from cbha_kinematics.ik import IKConfig
    from cbha_kinematics.ik_loop import LoopSettings
    from cbha_kinematics.pneumatics import Faults, PneumaticsConfig

    ik = parameters.node_schema("ik_node")
    assert IKConfig().rate_hz == ik["ik.rate_hz"].default
    assert IKConfig().gains == tuple(ik["ik.gains"].default)
    assert LoopSettings().rate_hz == ik["ik.rate_hz"].default
    assert LoopSettings().setpoint_timeout_s == ik["setpoint_timeout_s"].default
    driver = parameters.node_schema("driver_node")
    assert PneumaticsConfig().seed == driver["pneumatics.seed"].default
    assert Faults().leak_tube == driver["fault.leak_tube"].default == -1
    # Table 1: 1.52e5 mm^3 at 90 mm, 2.046e5 mm^3 at 125 mm.
    assert PneumaticsConfig().volume_min_m3 == pytest.approx(1.52e5 * 1e-9)
    assert PneumaticsConfig().volume_max_m3 == pytest.approx(2.046e5 * 1e-9)
    g, shared = ManipulatorGeometry(), parameters.shared_schema()
    assert shared["geometry.segment_count"].default == g.segment_count
    assert shared["geometry.tube_circle_radius_m"].default == list(g.tube_circle_radius_m)
    assert shared["geometry.tube_length_min_m"].default == float(min(g.tube_length_min_m))
    assert shared["geometry.tube_length_max_m"].default == float(max(g.tube_length_max_m))
    assert shared["geometry.mount_pitch_rad"].default == g.mount_pitch_rad
    assert shared["geometry.torsion_free"].default == g.torsion_free
    assert shared["geometry.mount_offset_m"].default == list(g.mount_offset_m)
    assert shared["geometry.tube_length_offset_m"].default == list(g.tube_length_offset_m)
    fields_ = {f"geometry.{f.name}" for f in dataclasses.fields(ManipulatorGeometry) if f.init}
    assert fields_ == set(shared), "every geometry field is a shared parameter and vice versa"


def test_docs_parameter_tables_are_generated_from_the_schema():
    result = subprocess.run([sys.executable, str(REPO / "scripts/gen_parameter_docs.py"), "--check"],
                            capture_output=True, text=True, check=False)
    assert result.returncode == 0, result.stderr
    text = (REPO / "docs/nodes.md").read_text()
    for node in parameters.node_names():
        for name in parameters.node_schema(node):
            assert f"| `{name}` |" in text, f"{node} {name} not in docs/nodes.md"
