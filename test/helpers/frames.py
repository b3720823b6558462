"""Frames of TF messages composed with scipy's quaternion maths: the tests' truth for /tf chains."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation


def compose_transforms(transforms: Iterable[Any]) -> np.ndarray:
    """Product of geometry_msgs/TransformStamped messages (in chain order) as one (4, 4) transform."""
    H = np.eye(4)
    for t in transforms:
        step = np.eye(4)
        q = t.transform.rotation
        step[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
        step[:3, 3] = [t.transform.translation.x, t.transform.translation.y, t.transform.translation.z]
        H = H @ step
    return H
