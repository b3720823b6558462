"""Offline validation numbers against hand-built bags whose error is known in closed form.

Truths used (independent of the kinematics code):
* all six tubes equal to l: both segments straight, tip at (0, 0, 2 l) (paper, remark after eq. 2);
* segment 1 bent with β = 90° (tubes l, l - e, l + e), segment 2 straight: constant-curvature arc
  with κ from eq. 1, tip = (0, (1 - cos θ)/κ + s2 sin θ, sin θ/κ + s2 cos θ), θ = κ s1.
"""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest

from cbha_kinematics.bag.errors import BagError
from cbha_kinematics.bag.synthetic import MessageFactory, write_bag
from cbha_kinematics.bag.validate import PAPER_TABLE2, validate_bag
from cbha_kinematics.names import (
    IK_STATUS,
    LENGTH_MEASURED,
    LENGTH_SETPOINT,
    PRESSURES,
    SETPOINT,
    TOPIC_TYPES,
)

T0 = 1_700_000_000 * 10**9
F = MessageFactory()


def ns(t_s: float) -> int:
    return T0 + round(t_s * 1e9)


def item(topic: str, t_s: float, msg) -> tuple[str, str, int, bytes]:
    """Log time 1 ms after the stamp, as a recorder receiving it would log it."""
    return topic, TOPIC_TYPES[topic], ns(t_s) + 1_000_000, F.serialize(msg)


# x amplitude 5 mm, z offset 2 mm, 8 s period: linear interpolation of the 100 Hz setpoints is exact
# to A W^2 dt^2 / 8 = 4e-8 m, below the 1e-7 m tolerance.
A, DZ, W = 0.005, 0.002, 2 * math.pi / 8.0


def l_of(t: float) -> float:
    return 0.105 + 0.008 * math.sin(0.5 * t)


@pytest.fixture(scope="module")
def straight_bag(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, np.ndarray]:
    items = []
    for i in range(401):  # setpoints at 100 Hz over [1, 5] s
        t = 1.0 + i * 0.01
        items.append(item(SETPOINT, t, F.setpoint(ns(t), (A * math.sin(W * t), 0.0, 2 * l_of(t) + DZ))))
    meas_t = [0.00125 + i * 0.005 for i in range(1200)]  # 200 Hz over [0, 6] s, between setpoint stamps
    for t in meas_t:
        items.append(item(LENGTH_MEASURED, t, F.tube_lengths(ns(t), [l_of(t)] * 6)))
    items.sort(key=lambda x: x[2])
    path = tmp_path_factory.mktemp("val") / "straight"
    write_bag(path, items)
    return path, np.array(meas_t)


def test_straight_arm_error_equals_closed_form(straight_bag) -> None:
    path, meas_t = straight_bag
    r = validate_bag(path)
    inside = meas_t[(meas_t >= 1.0) & (meas_t <= 5.0)]
    ex = A * np.sin(W * inside)  # desired - actual per axis
    e = np.sqrt(ex**2 + DZ**2)
    assert r.samples == len(inside)  # only the interval where both streams exist
    assert r.mean_error_m == pytest.approx(e.mean(), abs=1e-7)
    assert r.max_error_m == pytest.approx(e.max(), abs=1e-7)
    assert r.rms_error_m == pytest.approx(np.sqrt(np.mean(e**2)), abs=1e-7)
    assert r.per_axis["x"].rms_m == pytest.approx(np.sqrt(np.mean(ex**2)), abs=1e-7)
    assert r.per_axis["x"].max_abs_m == pytest.approx(np.abs(ex).max(), abs=1e-7)
    assert r.per_axis["y"].max_abs_m == pytest.approx(0.0, abs=1e-9)
    assert r.per_axis["z"].bias_m == pytest.approx(DZ, abs=1e-7)
    assert r.per_axis["z"].mean_abs_m == pytest.approx(DZ, abs=1e-7)
    assert r.interval_s[1] - r.interval_s[0] == pytest.approx(inside[-1] - inside[0], abs=1e-6)
    # The tubes' measured range: l(t) over the whole bag, all six tubes alike.
    all_l = 0.105 + 0.008 * np.sin(0.5 * meas_t)
    assert r.tube_min_m == pytest.approx([all_l.min()] * 6, abs=1e-12)
    assert r.tube_range_use == pytest.approx([(all_l.max() - all_l.min()) / 0.035] * 6, abs=1e-9)
    assert r.rates[LENGTH_MEASURED].rate_hz == pytest.approx(200.0, rel=1e-6)


def test_table2_has_the_papers_three_rows_and_this_run(straight_bag) -> None:
    path, _ = straight_bag
    r = validate_bag(path)
    table = r.table()
    assert [row[3] for row in PAPER_TABLE2] == [30.0, 2.31, 3.51]
    for name, _, _, err in PAPER_TABLE2:
        assert name in table and f"{err:.2f}" in table
    assert f"{r.mean_error_m * 1e3:.2f}" in table.splitlines()[6]


def _bent_tip(l: float, e: float, r: float) -> np.ndarray:  # noqa: E741
    """Segment 1 tubes (l, l - e, l + e): β = 90°, κ by eq. 1; segment 2 straight of length l."""
    l1, l2, l3 = l, l - e, l + e
    s1 = (l1 + l2 + l3) / 3
    beta = math.atan2(math.sqrt(3) * (l3 - l2), l2 + l3 - 2 * l1)
    assert beta == pytest.approx(math.pi / 2)
    kappa = 2 * math.sqrt(l1**2 + l2**2 + l3**2 - l1 * l2 - l2 * l3 - l3 * l1) / ((l1 + l2 + l3) * r)
    th = kappa * s1
    return np.array(
        [0.0, (1 - math.cos(th)) / kappa + l * math.sin(th), math.sin(th) / kappa + l * math.cos(th)]
    )


OFFSET = np.array([0.001, -0.002, 0.0005])


def _bent_bag(path: Path, custom_data: dict[str, str] | None, desired: np.ndarray) -> None:
    l, e = 0.107, 0.006  # noqa: E741
    items = [item(SETPOINT, 0.01 * i, F.setpoint(ns(0.01 * i), desired)) for i in range(101)]
    lengths = [l, l - e, l + e, l, l, l]
    items += [item(LENGTH_MEASURED, 0.005 * i, F.tube_lengths(ns(0.005 * i), lengths)) for i in range(201)]
    items.sort(key=lambda x: x[2])
    write_bag(path, items, custom_data=custom_data)


def test_bent_arm_error_per_axis_and_geometry_from_the_bag(tmp_path: Path) -> None:
    truth = _bent_tip(0.107, 0.006, 0.0309)
    _bent_bag(tmp_path / "bent", None, truth + OFFSET)
    r = validate_bag(tmp_path / "bent")
    assert r.mean_error_m == pytest.approx(np.linalg.norm(OFFSET), abs=1e-9)
    assert [r.per_axis[a].bias_m for a in "xyz"] == pytest.approx(OFFSET.tolist(), abs=1e-9)
    # The recorder stores the run's geometry; validation uses it (r = 40 mm here), unless overridden.
    truth40 = _bent_tip(0.107, 0.006, 0.040)
    geometry = {
        "segment_count": 2,
        "tube_circle_radius_m": [0.04, 0.04],
        "tube_length_min_m": 0.09,
        "tube_length_max_m": 0.125,
        "mount_pitch_rad": 0.0,
        "torsion_free": True,
    }
    _bent_bag(tmp_path / "bent40", {"cbha.geometry": json.dumps(geometry)}, truth40 + OFFSET)
    r40 = validate_bag(tmp_path / "bent40")
    assert "custom_data" in r40.geometry_source
    assert r40.mean_error_m == pytest.approx(np.linalg.norm(OFFSET), abs=1e-9)
    from cbha_kinematics.config import default_config_path

    r_cfg = validate_bag(tmp_path / "bent40", params_file=str(default_config_path()))
    assert r_cfg.mean_error_m == pytest.approx(np.linalg.norm(truth40 + OFFSET - truth), abs=1e-9)


def test_status_counts_limit_hits_pressures_and_loop_rates(tmp_path: Path) -> None:
    items = [item(SETPOINT, 0.01 * i, F.setpoint(ns(0.01 * i), (0, 0, 0.21))) for i in range(11)]
    lengths = [[0.105] * 6 for _ in range(21)]
    for i in (3, 4, 5):
        lengths[i][0] = 0.090  # l11 at its lower limit three times
    for i in (7, 8):
        lengths[i][5] = 0.125  # l23 at its upper limit twice
    items += [item(LENGTH_MEASURED, 0.005 * i, F.tube_lengths(ns(0.005 * i), lengths[i])) for i in range(21)]
    cmd = [[0.105] * 6 for _ in range(11)]
    cmd[2][1] = 0.0899  # l12 commanded below the limit once
    items += [item(LENGTH_SETPOINT, 0.01 * i, F.tube_lengths(ns(0.01 * i), cmd[i])) for i in range(11)]
    codes = [0] * 7 + [5, 5, 6]
    periods = [0.010, 0.011, 0.009, 0.010, 0.012, 0.010, 0.010, 0.008, 0.010, 0.010]
    items += [
        item(IK_STATUS, 0.01 * i, F.ik_status(ns(0.01 * i), codes[i], 0.0, periods[i], 1e-4 * (i + 1)))
        for i in range(10)
    ]
    peak = [1.0e5, 1.2e5, 1.9e5, 0.5e5, 1.1e5, 1.3e5]
    for i in range(4):
        p = [v * (0.5 + 0.5 * (i == 2)) for v in peak]
        items.append(item(PRESSURES, 0.005 * i, F.pressures(ns(0.005 * i), p, p, 1.8e5 + 1e4 * i)))
    items.sort(key=lambda x: x[2])
    write_bag(tmp_path / "stats", items)
    r = validate_bag(tmp_path / "stats")
    assert r.ik_status_counts == {"OK": 7, "TUBE_LIMIT": 2, "RATE_LIMITED": 1}
    assert r.limit_hits_measured == {"lower": [3, 0, 0, 0, 0, 0], "upper": [0, 0, 0, 0, 0, 2]}
    assert r.limit_hits_commanded == {"lower": [0, 1, 0, 0, 0, 0], "upper": [0] * 6}
    assert r.peak_pressure_pa == pytest.approx(peak)
    assert r.peak_supply_pressure_pa == pytest.approx(2.1e5)
    assert r.ik_cycle["period_mean_s"] == pytest.approx(np.mean(periods))
    assert r.ik_cycle["compute_max_s"] == pytest.approx(1e-3)
    assert r.message_counts == {
        SETPOINT: 11,
        LENGTH_MEASURED: 21,
        LENGTH_SETPOINT: 11,
        IK_STATUS: 10,
        PRESSURES: 4,
    }
    assert r.duration_s == pytest.approx(0.1, abs=1e-9)  # log times span 0 .. 0.1 s


def test_cli_json_and_plots(straight_bag, tmp_path: Path) -> None:
    path, _ = straight_bag
    plots = tmp_path / "plots"
    proc = subprocess.run(
        ["cbha", "validate", str(path), "--json", "--plots", str(plots)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    for key in (
        "mean_error_m",
        "max_error_m",
        "rms_error_m",
        "duration_s",
        "message_counts",
        "per_axis",
        "ik_status_counts",
        "rates",
        "tube_range_use",
        "peak_pressure_pa",
    ):
        assert key in doc
    r = validate_bag(path)
    assert doc["mean_error_m"] == pytest.approx(r.mean_error_m, rel=1e-12)
    assert doc["message_counts"] == {SETPOINT: 401, LENGTH_MEASURED: 1200}
    names = {
        "fig6_path.png",
        "fig7_tip_coordinates.png",
        "fig8_tube_lengths.png",
        "pressures.png",
        "error.png",
    }
    assert {p.name for p in plots.iterdir()} == names
    for p in plots.iterdir():
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 5000


@pytest.mark.parametrize("frame_len", range(9))
@pytest.mark.parametrize("count", [0, 1, 6, 7])
def test_fast_tube_lengths_decoder_equals_the_generic_decoder(frame_len: int, count: int) -> None:
    """Every CDR alignment case: frame_id lengths 0..8, empty and odd-sized length arrays."""
    from cbha_kinematics.bag.reader import decode_tube_lengths

    store = F.store
    msg = F.t["cbha_msgs/msg/TubeLengths"](
        header=F.t["std_msgs/msg/Header"](stamp=F.time(ns(12.345678901)), frame_id="f" * frame_len),
        lengths=np.linspace(0.09, 0.125, count),
    )
    raw = bytes(store.serialize_cdr(msg, "cbha_msgs/msg/TubeLengths"))
    stamp, lengths = decode_tube_lengths(raw)
    back = store.deserialize_cdr(raw, "cbha_msgs/msg/TubeLengths")
    assert stamp == back.header.stamp.sec * 10**9 + back.header.stamp.nanosec == ns(12.345678901)
    assert lengths.tolist() == back.lengths.tolist()
    big_endian = bytes(store.serialize_cdr(msg, "cbha_msgs/msg/TubeLengths", little_endian=False))
    assert decode_tube_lengths(big_endian) is None  # left to the generic decoder


def test_lag_is_reported_as_a_diagnostic_not_subtracted(tmp_path: Path) -> None:
    """Desired path built 50 ms ahead of the arm: the lag is found, the headline error keeps it."""
    from cbha_kinematics.bag.synthetic import synthetic_run

    rates = {SETPOINT: 100.0, LENGTH_MEASURED: 200.0}
    write_bag(tmp_path / "lag", synthetic_run(4.0, rates=rates, lag_s=0.05))
    r = validate_bag(tmp_path / "lag")
    assert r.tracking_lag_s == pytest.approx(0.05, abs=0.0011)
    assert r.rms_error_lag_compensated_m < 1e-5 < r.rms_error_m


def test_validation_can_be_limited_to_one_trajectory(tmp_path: Path) -> None:
    """An approach move (10 mm off) then a 'circle' part (1 mm off): --trajectory circle sees only 1 mm."""
    items = []
    for i in range(201):
        t = 0.01 * i
        name, off = ("approach", 0.010) if t < 1.0 else ("circle", 0.001)
        items.append(item(SETPOINT, t, F.setpoint(ns(t), (off, 0.0, 0.21), name=name)))
    items += [
        item(LENGTH_MEASURED, 0.005 * i, F.tube_lengths(ns(0.005 * i), [0.105] * 6)) for i in range(401)
    ]
    items.sort(key=lambda x: x[2])
    write_bag(tmp_path / "two", items)
    circle = validate_bag(tmp_path / "two", trajectory="circle")
    assert circle.mean_error_m == pytest.approx(0.001, abs=1e-12)
    assert circle.trajectories == {"approach": 100, "circle": 101}
    everything = validate_bag(tmp_path / "two")
    assert everything.max_error_m == pytest.approx(0.010, abs=1e-12)
    with pytest.raises(BagError, match=r"no setpoints of trajectory 'line' .*'approach': 100"):
        validate_bag(tmp_path / "two", trajectory="line")


def test_a_sqlite3_rosbag2_bag_validates_like_the_mcap_one(straight_bag, tmp_path: Path) -> None:
    """Bags from a real `ros2 bag record` default to SQLite storage: same numbers as from MCAP."""
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import StoragePlugin, Writer

    from cbha_kinematics.bag.typestore import jazzy_typestore

    src, _ = straight_bag
    dst = tmp_path / "sqlite"
    with AnyReader([src]) as r, Writer(dst, version=8, storage_plugin=StoragePlugin.SQLITE3) as w:
        conns = {
            c.id: w.add_connection(c.topic, c.msgtype, typestore=jazzy_typestore()) for c in r.connections
        }
        for c, t, raw in r.messages():
            w.write(conns[c.id], t, raw)
    assert list(dst.glob("*.db3"))
    a, b = validate_bag(src), validate_bag(dst)
    assert (b.samples, b.mean_error_m, b.max_error_m) == (a.samples, a.mean_error_m, a.max_error_m)
