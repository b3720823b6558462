"""`cbha run --set NODE:NAME=VALUE`: VALUE is read as YAML (as ROS reads `-p name:=value`) and written into
a params file of the child's own (section /**/NODE) so that ROS reads the same typed value again."""

from __future__ import annotations

import math

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from cbha_kinematics.cli.process_group import ros_args, write_overrides_file
from cbha_kinematics.cli.run_command import parse_overrides

scalars = st.one_of(
    st.booleans(),
    st.integers(-10**9, 10**9),
    st.floats(allow_nan=False, allow_infinity=False),
    st.text(alphabet="abcdefghij_", min_size=1, max_size=8).filter(
        lambda s: s not in ("y", "n") and not isinstance(yaml.safe_load(s), bool)
    ),
)


def test_values_are_typed_as_yaml():
    parsed = parse_overrides(["trajectory_node:trajectory.hold.position_m=[0.01, 0.0, 0.2]",
                              "ik_node:ik.rate_hz=500.0", "driver_node:fault.supply_loss=true",
                              "trajectory_node:trajectory.name=hold"])
    assert parsed["trajectory_node"]["trajectory.hold.position_m"] == [0.01, 0.0, 0.2]
    assert parsed["ik_node"]["ik.rate_hz"] == 500.0 and isinstance(parsed["ik_node"]["ik.rate_hz"], float)
    assert parsed["driver_node"]["fault.supply_loss"] is True
    assert parsed["trajectory_node"]["trajectory.name"] == "hold"


@given(value=st.one_of(scalars, st.lists(st.floats(allow_nan=False, allow_infinity=False), max_size=4)))
@settings(deadline=None)  # writes a file per example: slow on a loaded machine
def test_overrides_file_reads_back_as_the_same_typed_value(tmp_path_factory, value):
    path = write_overrides_file(tmp_path_factory.mktemp("o") / "ik_node.yaml", "ik_node", {"ik.x": value})
    back = yaml.safe_load(path.read_text())["/**/ik_node"]["ros__parameters"]["ik"]["x"]
    assert type(back) is type(value)
    if isinstance(value, float):
        assert back == value or (math.isnan(back) and math.isnan(value))
    else:
        assert back == value


def test_ros_args_order_and_namespace():
    assert ros_args(["a.yaml", "b.yaml"], "/arm1") == [
        "--ros-args", "--params-file", "a.yaml", "--params-file", "b.yaml", "-r", "__ns:=/arm1"]


@pytest.mark.parametrize("bad", ["ik_node", "ik_node:rate", "nobody:x=1", "ik_node:x=[1, 2"])
def test_bad_items_are_named(bad):
    with pytest.raises(ValueError, match="--set"):
        parse_overrides([bad])


def test_an_interrupt_during_an_rclpy_call_is_raised_after_it_not_inside_it():
    """Ctrl-C inside `deferred()` (where rclpy's pybind11 calls run) surfaces once the block ends."""
    import os
    import signal

    import pytest

    from cbha_kinematics.cli.process_group import DeferredInterrupt

    interrupt = DeferredInterrupt()
    previous = signal.signal(signal.SIGINT, interrupt.handler)
    try:
        reached_end_of_block = False
        with pytest.raises(KeyboardInterrupt), interrupt.deferred():
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(1000):  # the handler runs here and must not raise
                pass
            reached_end_of_block = True
        assert reached_end_of_block
        with pytest.raises(KeyboardInterrupt):  # outside a deferred block it raises at once
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(1000):
                pass
    finally:
        signal.signal(signal.SIGINT, previous)
