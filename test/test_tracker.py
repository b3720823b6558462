"""The simulated tip tracker: noise spread, latency, dropout rate, interpolation of the truth."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cbha_kinematics.tracker import TipTracker, TrackerConfig


def moving_truth(tracker: TipTracker, t_end: float, step: float = 0.005) -> None:
    """Truth x = (t, 2t, 0.2) m, a rotation of t rad about z, recorded every ``step`` s."""
    for t in np.arange(0.0, t_end + 1e-12, step):
        tracker.record(float(t), np.array([t, 2 * t, 0.2]), Rotation.from_rotvec([0, 0, t]).as_matrix())


def test_frames_are_the_truth_latency_earlier_with_the_configured_noise_and_dropouts() -> None:
    config = TrackerConfig(seed=7)
    tracker = TipTracker(config, history_s=200.0)
    moving_truth(tracker, 100.0)
    frames, errors = [], []
    rate = config.rate_hz
    for k in range(1, int(99.0 * rate)):
        now = k / rate
        frame = tracker.measure(now)
        if frame is None:
            continue
        # the stamp is the capture time, one latency before the publication
        assert frame.stamp_s == pytest.approx(now - 0.008, abs=1e-12)
        t = frame.stamp_s
        errors.append(frame.position - np.array([t, 2 * t, 0.2]))
        frames.append(frame)
    errors = np.array(errors)
    n = int(99.0 * rate) - 1
    # dropouts ~ Binomial(n, 0.01): 11880 frames -> 119 ± 11
    dropped = n - len(frames)
    assert dropped == tracker.dropped
    assert abs(dropped - 0.01 * n) < 4 * math.sqrt(0.01 * 0.99 * n)
    # isotropic noise of 0.1 mm per axis, unbiased
    assert np.all(np.abs(errors.mean(axis=0)) < 5e-6)
    np.testing.assert_allclose(errors.std(axis=0), 1e-4, rtol=0.05)
    # orientation: the truth's yaw at the capture time, within a few noise sigmas
    angles = [(Rotation.from_quat(f.quaternion) * Rotation.from_rotvec([0, 0, f.stamp_s]).inv()).magnitude()
              for f in frames]
    assert np.percentile(angles, 99) < 5e-3


def test_no_frame_before_the_truth_covers_the_capture_time() -> None:
    tracker = TipTracker(TrackerConfig(dropout_probability=0.0, noise_std_m=0.0))
    assert tracker.measure(1.0) is None
    moving_truth(tracker, 0.1)
    assert tracker.measure(0.005) is None  # captured at -3 ms: before the first truth
    frame = tracker.measure(0.1)
    assert frame is not None
    # interpolated (exact on a line)
    np.testing.assert_allclose(frame.position, [0.092, 0.184, 0.2], atol=1e-12)


def test_bad_configuration_is_rejected() -> None:
    with pytest.raises(ValueError, match=r"tracker\.dropout_probability"):
        TrackerConfig(dropout_probability=1.0).validated()
    with pytest.raises(ValueError, match=r"tracker\.rate_hz"):
        TrackerConfig(rate_hz=0.0).validated()
    with pytest.raises(ValueError, match="unknown tracker parameter"):
        TrackerConfig.from_parameters({"jitter": 1})
    tracker = TipTracker(TrackerConfig())
    tracker.record(1.0, np.zeros(3), np.eye(3))
    with pytest.raises(ValueError, match="older than the newest"):
        tracker.record(0.5, np.zeros(3), np.eye(3))
