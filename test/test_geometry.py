"""ManipulatorGeometry and validate_lengths: defaults from config/, the Table-1 derivation, input errors."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

from cbha_kinematics.geometry import (
    PLAUSIBILITY_MARGIN_M,
    ManipulatorGeometry,
    tube_label,
    validate_lengths,
    validate_lengths_batch,
    validate_plausible_lengths,
)


def test_default_geometry_comes_from_config_yaml():
    g = ManipulatorGeometry.default()
    assert g.segment_count == 2
    assert g.tube_count == 6
    assert g.tube_circle_radius_m == (0.0309, 0.0309)
    assert g.lower.tolist() == [0.090] * 6
    assert g.upper.tolist() == [0.125] * 6
    assert g.torsion_free is True
    assert g.mount_pitch_rad == 0.0


def test_default_radius_matches_table_1_derivation():
    # Table 1: volume 1.52e5 mm^3 at 90 mm, 2.046e5 mm^3 at 125 mm; average segment diameter 107.8 mm.
    area_mm2 = 0.5 * (1.52e5 / 90.0 + 2.046e5 / 125.0)
    tube_d_mm = 2.0 * math.sqrt(area_mm2 / math.pi)
    r_mm = 107.8 / 2.0 - tube_d_mm / 2.0
    assert 1650.0 < area_mm2 < 1670.0
    assert abs(tube_d_mm - 46.0) < 0.1
    assert abs(ManipulatorGeometry.default().tube_circle_radius_m[0] * 1e3 - r_mm) < 0.1


def test_home_lengths_are_mid_range_and_equal():
    g = ManipulatorGeometry()
    np.testing.assert_allclose(g.home_lengths(), [0.1075] * 6)


def test_base_transform_is_pitch_about_y():
    g = ManipulatorGeometry(mount_pitch_rad=math.radians(48.0), mount_offset_m=(0.1, 0.0, 0.3))
    H = g.base_transform
    # the arm's z axis tilts toward +x by 48 degrees
    np.testing.assert_allclose(H[:3, 2], [math.sin(math.radians(48)), 0.0, math.cos(math.radians(48))])
    np.testing.assert_allclose(H[:3, 3], [0.1, 0.0, 0.3])
    np.testing.assert_allclose(H[:3, :3] @ H[:3, :3].T, np.eye(3), atol=1e-15)
    assert g.has_mount and not ManipulatorGeometry().has_mount


def test_from_parameters_accepts_lists_and_per_tube_limits():
    g = ManipulatorGeometry.from_parameters(
        {"segment_count": 1, "tube_circle_radius_m": [0.02], "tube_length_min_m": [0.08, 0.09, 0.1],
         "tube_length_max_m": 0.13, "torsion_free": False}
    )  # fmt: skip
    assert g.tube_count == 3
    assert g.lower.tolist() == [0.08, 0.09, 0.1]
    assert g.upper.tolist() == [0.13] * 3
    assert g.torsion_free is False


@pytest.mark.parametrize(
    ("params", "fragment"),
    [
        ({"segment_count": 0}, "segment_count"),
        ({"tube_circle_radius_m": [0.03, -0.01]}, "tube_circle_radius_m[1]"),
        ({"tube_length_min_m": 0.13}, "tube_length_max_m"),
        ({"tube_length_min_m": 0.0}, "tube_length_min_m"),
        ({"mount_pitch_rad": float("nan")}, "mount_pitch_rad"),
        ({"radius": 0.03}, "unknown geometry parameter"),
        ({"tube_circle_radius_m": [0.03, 0.03, 0.03]}, "tube_circle_radius_m"),
    ],
)
def test_bad_geometry_parameters_name_the_parameter(params, fragment):
    with pytest.raises(ValueError, match=fragment.replace("[", r"\[").replace("]", r"\]")):
        ManipulatorGeometry.from_parameters(params)


def test_tube_labels_are_segment_major():
    assert [tube_label(i) for i in range(6)] == ["l11", "l12", "l13", "l21", "l22", "l23"]


@pytest.mark.parametrize(
    ("lengths", "fragment"),
    [
        ([0.1] * 5, "expected 6 tube lengths"),
        ([0.1] * 7, "expected 6 tube lengths"),
        ([0.1, float("nan"), 0.1, 0.1, 0.1, 0.1], "l12 .* not finite"),
        ([0.1, 0.1, 0.1, float("inf"), 0.1, 0.1], "l21 .* not finite"),
        ([0.1, 0.1, 0.1, 0.1, 0.0, 0.1], "l22 .* must be > 0"),
        ([0.1, 0.1, -0.1, 0.1, 0.1, 0.1], "l13 .* must be > 0"),
        ([0.1, 0.1, 0.1, 0.1, 0.1, 0.130], "l23 = 130.000 mm is outside the tube limits"),
        ([0.089, 0.1, 0.1, 0.1, 0.1, 0.1], "l11 = 89.000 mm is outside"),
        ("abc", "lengths"),
    ],
)
def test_validate_lengths_names_the_offending_tube(lengths, fragment):
    with pytest.raises(ValueError, match=fragment):
        validate_lengths(lengths, ManipulatorGeometry())


def test_validate_lengths_uses_the_given_name_and_can_skip_limits():
    g = ManipulatorGeometry()
    with pytest.raises(ValueError, match=r"^measured:"):
        validate_lengths([0.2] * 6, g, name="measured")
    out = validate_lengths([0.2] * 6, g, check_limits=False)
    assert out.dtype == np.float64 and out.shape == (6,)


def test_validate_lengths_batch_names_row_and_tube():
    g = ManipulatorGeometry()
    L = np.full((4, 6), 0.1)
    L[2, 4] = np.nan
    with pytest.raises(ValueError, match="row 2, l22"):
        validate_lengths_batch(L, g)
    with pytest.raises(ValueError, match=r"shape \(N, 6\)"):
        validate_lengths_batch(np.ones((3, 5)), g)


def test_plausibility_rule_is_the_limits_plus_a_margin_and_rejects_with_a_reason():
    """Issue 11 finding 2: one rule for lengths from outside. Inside limits ± 5 mm: accepted unchanged
    (never clamped here); beyond: ValueError naming the tube, the value and the range."""
    g = ManipulatorGeometry()
    assert PLAUSIBILITY_MARGIN_M == 0.005
    edge = np.array([0.085, 0.130, 0.0851, 0.1299, 0.1, 0.1])
    np.testing.assert_array_equal(validate_plausible_lengths(edge, g), edge)
    for bad, text in (([1.0, *[0.1] * 5], "l11 = 1000.000 mm is outside the plausible range [85.000, 130.0"),
                      ([0.1, 0.1, 0.1, 0.001, 0.1, 0.1], "l21 = 1.000 mm is outside the plausible range"),
                      ([0.1] * 5 + [0.1301], "l23 = 130.100 mm"),
                      ([-0.01, *[0.1] * 5], "must be > 0 m")):
        with pytest.raises(ValueError, match=re.escape(text)):
            validate_plausible_lengths(bad, g, name="measured")
