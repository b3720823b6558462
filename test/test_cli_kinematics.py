"""`cbha fk | ik | track | workspace`: JSON contract and human output, run in-process through cli.main."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cbha_kinematics import kinematics as kin
from cbha_kinematics.cli.main import main
from cbha_kinematics.geometry import ManipulatorGeometry

G = ManipulatorGeometry.default()


def run_json(capsys, *argv):
    rc = main([*argv, "--json"])
    out = capsys.readouterr().out
    return rc, json.loads(out)


def test_fk_json_keys_and_values(capsys):
    lengths = [0.1, 0.11, 0.12, 0.105, 0.105, 0.105]
    rc, data = run_json(capsys, "fk", *map(str, lengths))
    assert rc == 0
    H = np.array(data["transform"])
    np.testing.assert_allclose(H, kin.tip_transform(lengths, G), atol=1e-15)
    np.testing.assert_allclose(data["position"], H[:3, 3], atol=1e-15)
    np.testing.assert_allclose(data["z_axis"], H[:3, 2], atol=1e-15)
    assert np.linalg.norm(data["z_axis"]) == pytest.approx(1.0)
    np.testing.assert_allclose(data["tilt"], kin.tip_pose(lengths, G)[:2], atol=1e-15)


def test_fk_mm_equals_metres_and_straight_pose(capsys):
    _, a = run_json(capsys, "fk", "--mm", *["100"] * 6)
    _, b = run_json(capsys, "fk", *["0.1"] * 6)
    assert a["position"] == b["position"]
    np.testing.assert_allclose(a["position"], [0, 0, 0.2], atol=1e-15)


def test_fk_human_output_in_mm(capsys):
    assert main(["fk", "--mm", *["100"] * 6]) == 0
    out = capsys.readouterr().out
    assert "z =   200.000 mm" in out


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["fk", "0.1", "0.1", "0.1"], "expected 6 tube lengths"),
        (["fk", "--mm", "130", "100", "100", "100", "100", "100"], "l11 = 130.000 mm is outside"),
        (["fk", "--mm", "100", "100", "nan", "100", "100", "100"], "l13"),
    ],
)
def test_fk_bad_input_is_a_clear_error(capsys, argv, fragment):
    assert main(argv) == 2
    assert fragment in capsys.readouterr().err


def test_ik_json_round_trip(capsys):
    lengths = [0.095, 0.12, 0.11, 0.115, 0.1, 0.092]
    target = kin.tip_pose(lengths, G)[2:]
    rc, data = run_json(capsys, "ik", *(f"{v * 1e3:.12f}" for v in target), "--mm")
    assert rc == 0 and data["converged"] is True
    assert data["position_error"] <= 1e-9
    np.testing.assert_allclose(kin.tip_pose(data["lengths"], G)[2:], target, atol=1e-9)


def test_ik_unreachable_exit_code_and_report(capsys):
    rc, data = run_json(capsys, "ik", "0", "0", "0.3")
    assert rc == 1 and data["converged"] is False
    assert data["position_error"] == pytest.approx(0.051, abs=1e-9)  # tubes stop 0.5 mm inside the limits
    assert len(data["active_limits"]) == 6


def test_track_default_meets_targets_and_paper_gains_are_worse(capsys):
    rc, ours = run_json(capsys, "track")
    assert rc == 0
    for key in ("mean_error_m", "max_error_m", "rms_error_m", "tube_min_m", "tube_max_m"):
        assert math.isfinite(ours[key])
    assert ours["mean_error_m"] <= 1e-5 and ours["max_error_m"] <= 5e-5
    assert ours["tube_min_m"] >= 0.090 and ours["tube_max_m"] <= 0.125
    rc, paper = run_json(capsys, "track", "--gains", "paper")
    assert rc == 0 and paper["mean_error_m"] > 10 * ours["mean_error_m"]


def test_track_refuses_unreachable_trajectory(capsys):
    rc = main(["track", "--param", "radius_m=0.2"])
    assert rc == 2
    assert "UNREACHABLE" in capsys.readouterr().err


def test_workspace_json_and_plot(capsys, tmp_path):
    png = tmp_path / "ws.png"
    rc, data = run_json(
        capsys, "workspace", "--samples", "2000", "--plot", str(png), "--trajectory", "circle"
    )
    assert rc == 0 and data["samples"] == 2000
    assert png.stat().st_size > 10_000
    # all tubes equal 125 mm is the highest point: z never exceeds 250 mm; shortest straight is 180 mm
    assert data["z_range_m"][1] <= 0.250 and data["z_range_m"][0] < 0.180
