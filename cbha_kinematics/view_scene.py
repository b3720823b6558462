"""The live view's 3D scene as plain data (rclpy- and foxglove-free): backbone, tubes coloured by pressure,
desired path and tip trail as ``foxglove.SceneEntity``-shaped dicts (docs/view.md).

Points come from ``kinematics.backbone_points`` / ``kinematics.tube_points`` (world frame [m]); a colour is
RGBA in [0, 1]. ``nodes/view_node.py`` turns the dicts into foxglove messages.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from cbha_kinematics import names

BACKBONE_THICKNESS_M = 0.004
TUBE_THICKNESS_M = 0.003
PATH_THICKNESS_M = 0.002
BACKBONE_COLOR = (0.9, 0.9, 0.9, 1.0)
DESIRED_PATH_COLOR = (0.2, 0.8, 0.2, 1.0)
TIP_TRAIL_COLOR = (1.0, 0.8, 0.1, 1.0)
UNKNOWN_PRESSURE_COLOR = (0.5, 0.5, 0.5, 1.0)  # no (finite) pressure yet


def pressure_color(pressure_pa: float, full_scale_pa: float) -> tuple[float, float, float, float]:
    """Blue (0 Pa) -> red (``full_scale_pa``, e.g. the supply pressure), clipped; grey if unknown."""
    if not (np.isfinite(pressure_pa) and np.isfinite(full_scale_pa) and full_scale_pa > 0.0):
        return UNKNOWN_PRESSURE_COLOR
    f = float(np.clip(pressure_pa / full_scale_pa, 0.0, 1.0))
    return (f, 0.2, 1.0 - f, 1.0)


def _line(points: Any, color: tuple[float, ...], thickness: float) -> dict[str, Any]:
    return {"points": [tuple(float(c) for c in p) for p in np.asarray(points, dtype=float).reshape(-1, 3)],
            "color": color, "thickness": thickness}


def scene_entities(
    backbone: np.ndarray, tubes: np.ndarray, pressures_pa: Sequence[float] | None, full_scale_pa: float,
    desired_path: Sequence[Sequence[float]] = (), tip_trail: Sequence[Sequence[float]] = (),
    frame_id: str = names.WORLD_FRAME,
) -> list[dict[str, Any]]:
    """SceneEntity dicts: ``backbone`` (one line strip through every segment), ``tubes`` (one strip per tube,
    coloured by its pressure), ``desired_path`` and ``tip_trail`` (line strips, omitted when < 2 points).

    ``backbone`` (segments, m, 3) and ``tubes`` (tubes, m, 3) as the kinematics functions return them;
    ``pressures_pa`` one per tube (or None before the first pressures message).
    """
    if pressures_pa is not None and len(pressures_pa) != len(tubes):
        raise ValueError(f"{len(pressures_pa)} pressures for {len(tubes)} tubes")
    tube_lines = [
        _line(t, pressure_color(pressures_pa[i] if pressures_pa is not None else float("nan"), full_scale_pa),
              TUBE_THICKNESS_M)
        for i, t in enumerate(tubes)]
    entities = [
        {"id": "backbone", "frame_id": frame_id,
         "lines": [_line(backbone, BACKBONE_COLOR, BACKBONE_THICKNESS_M)]},
        {"id": "tubes", "frame_id": frame_id, "lines": tube_lines},
    ]
    for entity_id, path, color in (("desired_path", desired_path, DESIRED_PATH_COLOR),
                                   ("tip_trail", tip_trail, TIP_TRAIL_COLOR)):
        if len(path) >= 2:
            entities.append({"id": entity_id, "frame_id": frame_id,
                             "lines": [_line(path, color, PATH_THICKNESS_M)]})
    return entities
