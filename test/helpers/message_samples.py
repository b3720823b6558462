"""Deterministic, fully populated instances of every cbha_msgs type, built by rosidl introspection.

Two processes that call ``sample_message(cls, seed)`` with the same seed build identical messages, so
a receiver can compare what arrived with what the sender built, field for field. Every field of every
nested type gets a value that differs from its default, so a dropped or mis-ordered field shows up.
"""

from __future__ import annotations

import importlib
import random
from typing import Any

CBHA_TYPES = ("TubeLengths", "TubePressures", "TipPose", "TrajectorySetpoint", "IKStatus", "TipWaypoint",
              "TrajectoryOutcome")


def message_class(name: str) -> type:
    return getattr(importlib.import_module("cbha_msgs.msg"), name)


def _value(type_name: str, rng: random.Random) -> Any:
    if type_name in ("double", "float"):
        return rng.uniform(-1e3, 1e3) if type_name == "double" else float(rng.randint(-1000, 1000)) / 8
    if type_name == "boolean":
        return True
    if type_name == "string":
        return f"s{rng.randint(0, 10**6)}"
    if type_name.startswith("uint"):
        return rng.randint(1, 2 ** int(type_name[4:]) - 1)
    if type_name.startswith("int"):
        half = 2 ** (int(type_name[3:]) - 1)
        return rng.choice([rng.randint(-half, -1), rng.randint(1, half - 1)])
    if type_name == "octet":
        return bytes([rng.randint(1, 255)])
    raise ValueError(f"no sample rule for field type {type_name!r}")


def _fill(msg: Any, rng: random.Random) -> Any:
    for field, type_name in msg.get_fields_and_field_types().items():
        if type_name.startswith("sequence<"):
            inner = type_name[len("sequence<") : -1]
            values = [_value(inner, rng) for _ in range(rng.randint(1, 7))]
            if inner == "boolean":
                values = [bool(rng.getrandbits(1)) for _ in values] + [True]
            setattr(msg, field, values)
        elif "/" in type_name:
            pkg, name = type_name.split("/")
            sub = getattr(importlib.import_module(f"{pkg}.msg"), name)()
            setattr(msg, field, _fill(sub, rng))
        else:
            setattr(msg, field, _value(type_name, rng))
    return msg


def sample_message(name: str, seed: int) -> Any:
    """A fully populated ``cbha_msgs/msg/<name>``, the same for the same seed in any process."""
    return _fill(message_class(name)(), random.Random(f"{name}:{seed}"))


def as_plain(msg: Any) -> Any:
    """Message -> nested dict/list of plain values, for an equality with a readable diff."""
    if hasattr(msg, "get_fields_and_field_types"):
        return {f: as_plain(getattr(msg, f)) for f in msg.get_fields_and_field_types()}
    if isinstance(msg, list | tuple) or type(msg).__name__ == "array":
        return [as_plain(v) for v in msg]
    if hasattr(msg, "tolist"):
        return msg.tolist()
    return msg
