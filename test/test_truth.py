"""Tracker truth in validation: the true error (tracker vs desired) and the CC model error, by stamp."""

from __future__ import annotations

import numpy as np
import pytest

from cbha_kinematics import names
from cbha_kinematics.bag.synthetic import SUITE_RATES, synthetic_run, write_bag
from cbha_kinematics.bag.validate import validate_bag
from cbha_kinematics.geometry import ManipulatorGeometry
from cbha_kinematics.kinematics import batch_tip_pose
from cbha_kinematics.truth import tracker_truth

G = ManipulatorGeometry()


def test_errors_are_taken_at_the_tracker_stamps() -> None:
    """Desired = FK + (2 mm, 0, 0); tracker = FK + (0, 1 mm, 0) at 120 Hz with every 10th frame missing."""
    t_len = np.arange(0.0, 4.0, 0.005)
    lengths = G.home_lengths() + 0.01 * np.sin(np.outer(t_len, [1, 2, 3, 1.5, 2.5, 0.5]))
    tip = batch_tip_pose(lengths, G)[:, 2:]
    t_tr = np.array([k / 120.0 for k in range(1, 470) if k % 10])
    tracked = np.column_stack([np.interp(t_tr, t_len, tip[:, j]) for j in range(3)])
    tracked += np.array([0.0, 1e-3, 0.0])
    truth = tracker_truth(t_tr, tracked, t_len, tip + np.array([2e-3, 0.0, 0.0]), t_len, lengths, G)
    assert truth["tracker_mean_error_m"] == pytest.approx(np.hypot(2e-3, 1e-3), rel=1e-3)
    assert truth["model_mean_error_m"] == pytest.approx(1e-3, rel=2e-3)  # interpolation of a smooth path
    assert truth["tracker_rate_hz"] == pytest.approx(120.0)
    assert truth["tracker_gaps"] == 46
    assert tracker_truth(np.zeros(0), np.zeros((0, 3)), t_len, tip, t_len, lengths, G) == {}


def test_validate_reports_tracker_truth_only_when_the_bag_has_tracker_data(tmp_path) -> None:
    write_bag(tmp_path / "with", synthetic_run(3.0, offset_m=(0.0, 0.0, 0.001)))
    report = validate_bag(tmp_path / "with").to_json_dict()
    assert report["tracker_mean_error_m"] == pytest.approx(1e-3, abs=2e-5)  # desired is 1 mm above
    assert report["model_max_error_m"] < 1e-5  # synthetic tracker = FK of the lengths
    assert "true tip error" in validate_bag(tmp_path / "with").table()
    rates = {k: v for k, v in SUITE_RATES.items() if k != names.TIP_TRACKED}
    write_bag(tmp_path / "without", synthetic_run(3.0, rates=rates))
    plain = validate_bag(tmp_path / "without")
    assert "tracker_mean_error_m" not in plain.to_json_dict()
    assert "true tip error" not in plain.table()
