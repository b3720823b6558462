"""Simulated tip tracker (motion capture of the tip), a pure model: rate, noise, latency, dropouts.

The tracker is registered to the arm base (a rigid body on the base plate), so it reports the tip in the
``cbha_base`` frame. Frame k is captured at t_k (``rate_hz`` grid of the caller's timer); its message carries
the capture time as header stamp and leaves ``latency_s`` later, as motion-capture systems stamp their frames.
Each frame is lost with probability ``dropout_probability`` (independent frames), and its position carries
isotropic Gaussian noise (``noise_std_m`` per axis), its orientation a small random rotation
(``orientation_noise_std_rad`` per axis). The truth comes from the plant through ``record`` (a short history,
linearly interpolated, so the frame captured ``latency_s`` before a publication is exact in time).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np


@dataclass(frozen=True)
class TrackerConfig:
    """``tracker.*`` parameters of driver_node (docs/pneumatics.md, "Tip tracker")."""

    enabled: bool = True
    rate_hz: float = 120.0
    noise_std_m: float = 1.0e-4
    orientation_noise_std_rad: float = 1.0e-3
    latency_s: float = 0.008
    dropout_probability: float = 0.01
    seed: int = 1

    @classmethod
    def from_parameters(cls, params: Mapping[str, Any]) -> TrackerConfig:
        """From the ``tracker.*`` keys without the prefix (unknown keys: ValueError)."""
        names = {f.name: f for f in fields(cls)}
        unknown = sorted(set(params) - set(names))
        if unknown:
            raise ValueError(f"unknown tracker parameter(s): {', '.join(unknown)}")
        kinds = {"enabled": bool, "seed": int}
        return cls(**{k: kinds.get(k, float)(v) for k, v in params.items()}).validated()

    def validated(self) -> TrackerConfig:
        """Self, or ValueError naming the bad value."""
        if not (math.isfinite(self.rate_hz) and 0.0 < self.rate_hz <= 1000.0):
            raise ValueError(f"tracker.rate_hz must be in (0, 1000] Hz, got {self.rate_hz}")
        for name in ("noise_std_m", "orientation_noise_std_rad", "latency_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"tracker.{name} must be finite and >= 0, got {value}")
        if self.latency_s > 1.0:
            raise ValueError(f"tracker.latency_s must be <= 1 s, got {self.latency_s}")
        if not 0.0 <= self.dropout_probability < 1.0:
            raise ValueError(f"tracker.dropout_probability must be in [0, 1), got {self.dropout_probability}")
        return self


@dataclass(frozen=True)
class TrackedFrame:
    """One tracker frame: capture time [s], tip position [m] (3,), orientation quaternion (x, y, z, w)."""

    stamp_s: float
    position: np.ndarray
    quaternion: np.ndarray


class TipTracker:
    """Frames of the true tip with the configured imperfections (module docstring)."""

    def __init__(self, config: TrackerConfig, history_s: float | None = None) -> None:
        # scipy only once a tracker exists (driver.plant cosserat): the lumped driver starts without it.
        from scipy.spatial.transform import Rotation

        self._rotation = Rotation
        self.config = config.validated()
        self._rng = np.random.default_rng(config.seed)
        self._history: deque[tuple[float, np.ndarray, np.ndarray]] = deque()
        self._history_s = history_s if history_s is not None else config.latency_s + 0.5
        self.frames = 0
        self.dropped = 0

    def record(self, t_s: float, position: np.ndarray, rotation: np.ndarray) -> None:
        """The plant's true tip at time ``t_s`` [s] (position (3,) [m], rotation matrix (3, 3))."""
        if self._history and t_s <= self._history[-1][0]:
            if t_s < self._history[-1][0]:
                raise ValueError(f"tracker truth at {t_s} s is older than the newest one "
                                 f"({self._history[-1][0]} s)")
            self._history.pop()
        quaternion = self._rotation.from_matrix(rotation).as_quat()
        self._history.append((float(t_s), np.array(position, dtype=float), quaternion))
        while len(self._history) > 2 and self._history[1][0] < t_s - self._history_s:
            self._history.popleft()

    def truth_at(self, t_s: float) -> tuple[np.ndarray, np.ndarray] | None:
        """Interpolated true (position, quaternion) at ``t_s``; None outside the recorded history."""
        h = self._history
        if not h or t_s < h[0][0] - 1e-12 or t_s > h[-1][0] + 1e-12:
            return None
        for (t0, p0, q0), (t1, p1, q1) in zip(h, list(h)[1:], strict=False):
            if t0 <= t_s <= t1:
                w = 0.0 if t1 == t0 else (t_s - t0) / (t1 - t0)
                q1 = q1 if float(q0 @ q1) >= 0.0 else -q1
                q = (1.0 - w) * q0 + w * q1
                return p0 + w * (p1 - p0), q / np.linalg.norm(q)
        return h[-1][1].copy(), h[-1][2].copy()

    def measure(self, now_s: float) -> TrackedFrame | None:
        """The frame leaving the tracker at ``now_s``: captured at now − latency; None if dropped/unknown."""
        capture_s = now_s - self.config.latency_s
        truth = self.truth_at(capture_s)
        if truth is None:
            return None
        self.frames += 1
        if self._rng.random() < self.config.dropout_probability:
            self.dropped += 1
            return None
        c = self.config
        position, quaternion = truth
        position = position + self._rng.normal(0.0, c.noise_std_m, 3) if c.noise_std_m > 0 else position
        if c.orientation_noise_std_rad > 0.0:
            turn = self._rotation.from_rotvec(self._rng.normal(0.0, c.orientation_noise_std_rad, 3))
            quaternion = (self._rotation.from_quat(quaternion) * turn).as_quat()
        return TrackedFrame(capture_s, position, quaternion)
