"""cbha_msgs over real Fast DDS: every type published by one OS process arrives field-for-field equal.

The sender (test/helpers/publish_samples.py, a separate process) and this test build the same
fully populated message from a shared seed (rosidl introspection fills every field, nested ones too),
so the comparison is against what was sent, not against a literal.
"""

from __future__ import annotations

import random

import pytest
import rclpy
from helpers.message_samples import CBHA_TYPES, as_plain, message_class, sample_message
from helpers.ros_env import PYTHON, REPO, spawn, stop, wait_until
from rclpy.qos import QoSProfile, ReliabilityPolicy

from cbha_kinematics.status import IKStatusCode


@pytest.mark.ros
def test_every_cbha_message_crosses_processes_unchanged(tmp_path, ros_domain):
    seed = random.randrange(1 << 30)
    publisher = spawn(
        [PYTHON, str(REPO / "test/helpers/publish_samples.py"), str(seed)],
        ros_domain,
        tmp_path / "publisher.log",
    )
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain)
    node = None
    try:
        node = rclpy.create_node("cbha_sample_receiver", context=context)
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(node)
        received: dict[str, object] = {}
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        for name in CBHA_TYPES:
            node.create_subscription(
                message_class(name),
                f"/cbha_test/{name}",
                lambda msg, n=name: received.setdefault(n, msg),
                qos,
            )
        ok = wait_until(
            lambda: len(received) == len(CBHA_TYPES), 20.0, spin=lambda: executor.spin_once(timeout_sec=0.05)
        )
        assert ok, (
            f"received only {sorted(received)}; publisher log:\n{(tmp_path / 'publisher.log').read_text()}"
        )
        for name in CBHA_TYPES:
            assert as_plain(received[name]) == as_plain(sample_message(name, seed)), name
    finally:
        if node is not None:
            node.destroy_node()  # out of the graph now: a later test may lease this domain
        rclpy.try_shutdown(context=context)
        stop(publisher)


def test_samples_populate_every_field_away_from_defaults():
    """The comparison above is only meaningful if no field keeps its default value."""
    for name in CBHA_TYPES:
        sample, default = as_plain(sample_message(name, 7)), as_plain(message_class(name)())

        def leaves(tree, path=""):
            if isinstance(tree, dict):
                for key, value in tree.items():
                    yield from leaves(value, f"{path}.{key}")
            else:
                yield path, tree

        defaults = dict(leaves(default))
        for path, value in leaves(sample):
            assert value != defaults[path], f"{name}{path} kept its default {value!r}"


def test_status_codes_mirror_the_message_constants():
    msg_cls = message_class("IKStatus")
    constants = {k: v for k, v in vars(msg_cls).items() if k.isupper() and isinstance(v, int)}
    assert constants == {code.name: code.value for code in IKStatusCode}


def test_every_message_field_has_a_unit_or_meaning_comment():
    """Each field of every .msg file carries a comment, or sits in a group of fields under one."""
    for name in CBHA_TYPES:
        lines = [line.strip() for line in (REPO / "cbha_msgs/msg" / f"{name}.msg").read_text().splitlines()]

        def is_field(line: str) -> bool:
            return bool(line) and not line.startswith("#") and "=" not in line

        for i, line in enumerate(lines):
            if not is_field(line) or "#" in line or line.startswith("std_msgs/Header"):
                continue
            j = i - 1
            while j >= 0 and is_field(lines[j]):
                j -= 1
            assert j >= 0 and lines[j].startswith("#"), f"{name}.msg line {i + 1} has no comment: {line}"
