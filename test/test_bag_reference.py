"""The committed reference bag (bags/reference, recorded by the suite with `cbha run`) is what the README
examples use: small, a valid Jazzy v8 bag with every cbha topic, readable to the last message, and it
validates through the same command the README shows.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

from test_bag_metadata import check_jazzy_v8

from cbha_kinematics.bag.reader import bag_info, iter_messages
from cbha_kinematics.bag.validate import validate_bag
from cbha_kinematics.names import OPTIONAL_TOPICS, TOPIC_TYPES

REFERENCE = Path(__file__).resolve().parents[1] / "bags" / "reference"


def test_reference_bag_is_small_and_a_jazzy_v8_bag() -> None:
    assert REFERENCE.is_dir(), f"{REFERENCE} missing: record it with `cbha run --name reference`"
    size = sum(p.stat().st_size for p in REFERENCE.rglob("*") if p.is_file())
    assert size <= 2_000_000, f"bags/reference is {size} bytes (limit 2 MB)"
    info = check_jazzy_v8(REFERENCE)
    assert info["custom_data"] and "cbha.geometry" in info["custom_data"]


def test_reference_bag_has_every_topic_and_reads_to_the_last_message() -> None:
    info = bag_info(REFERENCE)
    counts = info.counts()
    always = set(TOPIC_TYPES) - OPTIONAL_TOPICS  # the reference run uses the default (lumped) plant
    assert always <= set(counts)
    assert all(counts[t] > 0 for t in always), counts
    read: dict[str, int] = {}
    for topic, msgtype, _, _ in iter_messages(REFERENCE):
        assert msgtype == TOPIC_TYPES[topic]
        read[topic] = read.get(topic, 0) + 1
    assert read == counts


def test_readme_validate_example_runs_on_the_reference_bag() -> None:
    proc = subprocess.run(
        ["cbha", "validate", str(REFERENCE), "--json"], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    report = validate_bag(REFERENCE)
    assert doc["mean_error_m"] == report.mean_error_m
    assert 0 < report.mean_error_m <= report.rms_error_m <= report.max_error_m
    assert report.samples > 0.5 * report.message_counts["/cbha/tube_lengths/measured"]
