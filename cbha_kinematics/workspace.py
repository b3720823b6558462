"""Sampled workspace of the arm (the paper's Fig. 5): batch FK of random tube lengths inside the limits."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .geometry import ManipulatorGeometry
from .kinematics import batch_tip_pose


@dataclass(frozen=True)
class Workspace:
    """N sampled configurations and their tip poses χ (N, 5), frame of ``kinematics.tip_pose``."""

    lengths: np.ndarray  # (N, tube_count) [m]
    poses: np.ndarray  # (N, 5) [θx, θy, x, y, z]

    @property
    def points(self) -> np.ndarray:
        """(N, 3) tip positions [m]."""
        return self.poses[:, 2:]

    def summary(self) -> dict[str, Any]:
        """Bounds of the sampled tip positions (SI), JSON-ready."""
        p = self.points
        radial = np.hypot(p[:, 0], p[:, 1])
        tilt = np.hypot(self.poses[:, 0], self.poses[:, 1])
        return {
            "samples": int(p.shape[0]),
            "x_range_m": [float(p[:, 0].min()), float(p[:, 0].max())],
            "y_range_m": [float(p[:, 1].min()), float(p[:, 1].max())],
            "z_range_m": [float(p[:, 2].min()), float(p[:, 2].max())],
            "max_radial_m": float(radial.max()),
            "max_tilt_rad": float(tilt.max()),
        }


def sample_workspace(geometry: ManipulatorGeometry, samples: int = 20000, *, seed: int = 0) -> Workspace:
    """Uniform random tube lengths inside the limits -> batch FK (vectorised)."""
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
        raise ValueError(f"samples must be an integer >= 1, got {samples!r}")
    rng = np.random.default_rng(seed)
    L = rng.uniform(geometry.lower, geometry.upper, size=(int(samples), geometry.tube_count))
    return Workspace(L, batch_tip_pose(L, geometry))


def plot_workspace(
    workspace: Workspace, path: str | Path, *, trajectory_points: np.ndarray | None = None, title: str = ""
) -> Path:
    """PNG with a 3D scatter and the xy / xz projections (mm), optional trajectory overlay."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = workspace.points * 1e3
    q = None if trajectory_points is None else np.asarray(trajectory_points) * 1e3
    fig = plt.figure(figsize=(13, 4.5))
    ax3 = fig.add_subplot(1, 3, 1, projection="3d")
    ax3.scatter(p[:, 0], p[:, 1], p[:, 2], s=0.5, c=p[:, 2], cmap="viridis", alpha=0.4)
    ax3.set_xlabel("x [mm]")
    ax3.set_ylabel("y [mm]")
    ax3.set_zlabel("z [mm]")
    for k, (i, j, names) in enumerate(((0, 1, ("x", "y")), (0, 2, ("x", "z")))):
        ax = fig.add_subplot(1, 3, k + 2)
        ax.scatter(p[:, i], p[:, j], s=0.5, alpha=0.3, color="tab:blue", label="sampled tip")
        if q is not None:
            ax.plot(q[:, i], q[:, j], color="tab:red", lw=1.5, label="trajectory")
            ax.legend(loc="best", fontsize=8)
        ax.set_xlabel(f"{names[0]} [mm]")
        ax.set_ylabel(f"{names[1]} [mm]")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
    if q is not None:
        ax3.plot(q[:, 0], q[:, 1], q[:, 2], color="tab:red", lw=1.5)
    fig.suptitle(title or f"CBHA workspace: {p.shape[0]} samples (cf. paper Fig. 5)")
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
