"""Child process: publish sample_message(type, seed) for every cbha_msgs type, repeatedly, until killed.

Usage: python publish_samples.py SEED   (ROS_DOMAIN_ID from the environment)
"""

from __future__ import annotations

import sys

import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy

from helpers.message_samples import CBHA_TYPES, message_class, sample_message


def main() -> None:
    seed = int(sys.argv[1])
    rclpy.init()
    node = rclpy.create_node("cbha_sample_publisher")
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    pubs = {
        name: node.create_publisher(message_class(name), f"/cbha_test/{name}", qos) for name in CBHA_TYPES
    }
    msgs = {name: sample_message(name, seed) for name in CBHA_TYPES}
    node.create_timer(0.05, lambda: [pubs[n].publish(msgs[n]) for n in CBHA_TYPES])
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
