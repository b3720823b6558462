"""`cbha calibrate`: bags in, overlay out (loadable params YAML), JSON figures; bad bags are clear errors."""

from __future__ import annotations

import json

import pytest
import yaml

from cbha_kinematics import config, names
from cbha_kinematics.bag.synthetic import SUITE_RATES, synthetic_run, write_bag
from cbha_kinematics.cli.main import main
from cbha_kinematics.geometry import ManipulatorGeometry


def geometry_data(g: ManipulatorGeometry) -> dict[str, str]:
    params = {"segment_count": g.segment_count, "tube_circle_radius_m": list(g.tube_circle_radius_m),
              "tube_length_min_m": g.tube_length_min_m[0], "tube_length_max_m": g.tube_length_max_m[0]}
    return {"cbha.geometry": json.dumps(params)}


def test_calibrate_writes_an_overlay_for_the_model_nodes(tmp_path, capsys) -> None:
    g = ManipulatorGeometry()
    write_bag(tmp_path / "a", synthetic_run(3.0), custom_data=geometry_data(g))
    write_bag(tmp_path / "b", synthetic_run(2.0), custom_data=geometry_data(g))
    overlay = tmp_path / "overlay.yaml"
    assert main(["calibrate", str(tmp_path / "a"), "-o", str(overlay), "--held-out", str(tmp_path / "b"),
                 "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    # the synthetic tracker is FK of the lengths: nothing to correct, the fit stays at the nominal model
    assert report["before_rms_m"] < 1e-6 and report["after_rms_m"] < 1e-6
    assert report["parameters"]["tube_circle_radius_m"] == pytest.approx([0.0309, 0.0309], rel=1e-4)
    assert report["held_out"][0]["after_mean_m"] < 1e-6
    loaded = yaml.safe_load(overlay.read_text())
    assert set(loaded) == {"/**/ik_node", "/**/fk_node", "/**/trajectory_node"}
    assert "&id" not in overlay.read_text()
    params = config.load_parameters("ik_node", str(overlay))
    assert config.subtree(params, "geometry")["tube_length_offset_m"] == pytest.approx([0.0] * 6, abs=1e-5)
    # the synthetic commands are the measured lengths themselves and the tracker follows without delay
    assert report["response_delay_s"] == pytest.approx(0.0, abs=5e-4)
    assert report["actuation_delay_s"] == pytest.approx(0.0, abs=5e-4)
    assert params["plant_delay_s"] == pytest.approx(report["plant_delay_s"], abs=1e-6)


def test_a_tracker_that_follows_the_lengths_late_is_fitted_with_its_delay(tmp_path, capsys) -> None:
    g = ManipulatorGeometry()
    write_bag(tmp_path / "a", synthetic_run(8.0, tip_delay_s=0.03), custom_data=geometry_data(g))
    write_bag(tmp_path / "b", synthetic_run(4.0, tip_delay_s=0.03), custom_data=geometry_data(g))
    overlay = tmp_path / "overlay.yaml"
    assert main(["calibrate", str(tmp_path / "a"), "-o", str(overlay), "--held-out", str(tmp_path / "b"),
                 "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["response_delay_s"] == pytest.approx(0.03, abs=1e-3)
    assert report["plant_delay_s"] == pytest.approx(0.03, abs=1e-3)
    assert report["parameters"]["tube_circle_radius_m"] == pytest.approx([0.0309, 0.0309], rel=2e-3)
    held = report["held_out"][0]
    assert held["after_mean_m"] < held["before_mean_m"] / 5  # the held-out model error, delay-paired
    assert config.load_parameters("ik_node", str(overlay))["plant_delay_s"] == pytest.approx(0.03, abs=1e-3)
    assert "plant_delay_s" not in config.load_parameters("fk_node", str(overlay))


def test_bags_without_tracker_data_or_of_another_geometry_are_clear_errors(tmp_path, capsys) -> None:
    rates = {k: v for k, v in SUITE_RATES.items() if k != names.TIP_TRACKED}
    two = geometry_data(ManipulatorGeometry())
    write_bag(tmp_path / "plain", synthetic_run(2.0, rates=rates), custom_data=two)
    assert main(["calibrate", str(tmp_path / "plain"), "-o", str(tmp_path / "o.yaml")]) == 2
    assert f"no tracker data on {names.TIP_TRACKED}" in capsys.readouterr().err
    write_bag(tmp_path / "two", synthetic_run(2.0), custom_data=two)
    three = ManipulatorGeometry(segment_count=3)
    write_bag(tmp_path / "three", synthetic_run(2.0, geometry=three), custom_data=geometry_data(three))
    bags = [str(tmp_path / "two"), str(tmp_path / "three")]
    assert main(["calibrate", *bags, "-o", str(tmp_path / "o.yaml")]) == 2
    assert "a bag of another geometry" in capsys.readouterr().err
    assert not (tmp_path / "o.yaml").exists()
