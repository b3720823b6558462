"""PNG figures of a validated run, after the paper's Figs. 6-8, plus pressures and error (mm / bar axes).

fig6_path.png (desired vs actual path, x-y), fig7_tip_coordinates.png (x, y, z over time),
fig8_tube_lengths.png (six tube lengths over time, with the limits), pressures.png, error.png.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from cbha_kinematics.bag.validate import ValidationReport

MAX_POINTS = 2500  # per line: enough for a 60 s run, keeps plotting fast
TUBE_LABELS = ("l11", "l12", "l13", "l21", "l22", "l23")


def _every(n: int) -> slice:
    return slice(None, None, max(1, n // MAX_POINTS))


def write_plots(report: ValidationReport, directory: str | Path) -> list[Path]:
    """Write the five PNGs into ``directory`` (created); returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    s = report.series
    mm = 1e3
    t, des, act, err = s["t"], s["desired"] * mm, s["actual"] * mm, s["error"] * mm
    k = _every(len(t))
    files: list[Path] = []
    title = f"{Path(report.bag).name}: mean error {report.mean_error_m * mm:.2f} mm"

    def save(fig, name: str) -> None:
        fig.tight_layout()
        path = out / name
        fig.savefig(path, dpi=100)
        plt.close(fig)
        files.append(path)

    fig, ax = plt.subplots(figsize=(6, 6))
    ax.plot(des[k, 0], des[k, 1], "k--", label="desired")
    ax.plot(act[k, 0], act[k, 1], "r-", lw=1, label="actual (FK of measured lengths)")
    ax.set(xlabel="x (mm)", ylabel="y (mm)", title=f"Fig. 6: desired vs actual path\n{title}")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend()
    ax.grid(True, alpha=0.3)
    save(fig, "fig6_path.png")

    fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
    for i, (ax, name) in enumerate(zip(axes, "xyz", strict=True)):
        ax.plot(t[k], des[k, i], "k--", label="desired")
        ax.plot(t[k], act[k, i], "r-", lw=1, label="actual")
        ax.set_ylabel(f"{name} (mm)")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper right")
    axes[0].set_title("Fig. 7: tip coordinates over time")
    axes[-1].set_xlabel("time (s)")
    save(fig, "fig7_tip_coordinates.png")

    fig, ax = plt.subplots(figsize=(8, 5))
    lt, L = s["lengths_t"], s["lengths"] * mm
    kl = _every(len(lt))
    for i in range(L.shape[1]):
        ax.plot(lt[kl], L[kl, i], lw=1, label=TUBE_LABELS[i] if i < len(TUBE_LABELS) else f"tube {i}")
    ax.axhline(float(np.min(s["lower"])) * mm, color="grey", ls=":", label="limits")
    ax.axhline(float(np.max(s["upper"])) * mm, color="grey", ls=":")
    ax.set(xlabel="time (s)", ylabel="tube length (mm)", title="Fig. 8: measured tube lengths over time")
    ax.legend(ncol=4, fontsize=8)
    ax.grid(True, alpha=0.3)
    save(fig, "fig8_tube_lengths.png")

    fig, ax = plt.subplots(figsize=(8, 5))
    pt, P = s["pressures_t"], s["pressures"]
    if len(pt):
        kp = _every(len(pt))
        for i in range(P.shape[1]):
            ax.plot(
                pt[kp], P[kp, i] / 1e5, lw=1, label=TUBE_LABELS[i] if i < len(TUBE_LABELS) else f"tube {i}"
            )
        ax.plot(pt[kp], s["supply"][kp] / 1e5, "k-", lw=1.5, label="supply")
        ax.legend(ncol=4, fontsize=8)
    else:
        ax.text(0.5, 0.5, "no /cbha/tube_pressures in this bag", ha="center", transform=ax.transAxes)
    ax.set(xlabel="time (s)", ylabel="gauge pressure (bar)", title="Tube pressures over time")
    ax.grid(True, alpha=0.3)
    save(fig, "pressures.png")

    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(t[k], err[k], "k-", lw=1, label="|e|")
    for i, name in enumerate("xyz"):
        ax.plot(t[k], s["diff"][k, i] * mm, lw=0.8, label=f"e_{name}")
    ax.axhline(report.mean_error_m * mm, color="r", ls="--", label=f"mean {report.mean_error_m * mm:.2f} mm")
    ax.set(xlabel="time (s)", ylabel="error desired - actual (mm)", title="Tip position error over time")
    ax.legend(ncol=5, fontsize=8)
    ax.grid(True, alpha=0.3)
    save(fig, "error.png")
    return files
