"""`cbha bag trim` copies a time window / topic subset of a bag, byte for byte, into a valid v8 bag."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest
import yaml
from test_bag_metadata import check_jazzy_v8

from cbha_kinematics.bag.synthetic import synthetic_run, write_bag
from cbha_kinematics.bag.trim import trim_bag


def _messages(bag: Path) -> list[tuple[str, int, bytes]]:
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as r:
        return [(c.topic, t, bytes(raw)) for c, t, raw in r.messages()]


def test_trim_keeps_exactly_the_window_and_topics_asked_for(tmp_path: Path) -> None:
    items = list(synthetic_run(3.0))
    write_bag(tmp_path / "src", items, custom_data={"cbha.run_name": "src"})
    t0 = min(t for _, _, t, _ in items)
    lo, hi = t0 + 1_000_000_000, t0 + 2_000_000_000
    want = sorted(
        (topic, t, d) for topic, _, t, d in items if lo <= t <= hi and topic != "/cbha/joint_states"
    )
    report = trim_bag(
        tmp_path / "src", tmp_path / "cut", start_s=1.0, end_s=2.0, exclude=["/cbha/joint_states"]
    )
    assert sorted(_messages(tmp_path / "cut")) == want
    assert sum(report.message_counts.values()) == len(want)
    info = check_jazzy_v8(tmp_path / "cut")
    assert info["custom_data"] == {"cbha.run_name": "src"}
    src_meta = yaml.safe_load((tmp_path / "src" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    qos = {
        t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"]
        for t in src_meta["topics_with_message_count"]
    }
    for t in info["topics_with_message_count"]:
        assert t["topic_metadata"]["offered_qos_profiles"] == qos[t["topic_metadata"]["name"]]


def test_trim_rejects_unknown_topics_and_empty_windows(tmp_path: Path) -> None:
    write_bag(tmp_path / "src", synthetic_run(1.0))
    with pytest.raises(ValueError, match=r"topic\(s\) \['/nope'\] not in"):
        trim_bag(tmp_path / "src", tmp_path / "a", topics=["/nope"])
    with pytest.raises(ValueError, match="must be after"):
        trim_bag(tmp_path / "src", tmp_path / "b", start_s=2.0, end_s=1.0)
    proc = subprocess.run(
        ["cbha", "bag", "trim", str(tmp_path / "src"), str(tmp_path / "src")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and "exists already" in proc.stderr
