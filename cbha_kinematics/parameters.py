"""The declarative parameter schema: every node parameter is declared once, in cbha_kinematics/schema/.

One YAML file per node (``schema/<node>.yaml``) plus ``schema/shared.yaml`` (the ``/**`` parameters every
node declares: geometry), in the spirit of generate_parameter_library's YAML (moveit_servo's
``servo_parameters.yaml``)::

    ik_node:                      # the node name (= the file name)
      ik:                         # a group: parameters are named with dots (ik.rate_hz)
        rate_hz:
          type: double            # bool, int, double, string, or <type>_array
          default_value: 100.0
          description: "IK cycle (timer) rate [Hz]"
          read_only: false        # true: set at start (params file, -p), refused at run time
          validation:
            bounds<>: [1.0, 2000.0]      # closed range; for an array, of every element
            one_of<>: [[a, b]]           # strings: the allowed values

``default_from: module:ATTRIBUTE`` instead of ``default_value`` takes the default from the one place the
value lives in code (e.g. ``cbha_kinematics.names:TOPIC_TYPES``, or a dataclass field's default as
``cbha_kinematics.tracker:TrackerConfig.rate_hz``).

From this schema come the ROS ParameterDescriptors (nodes/common.py), the defaults of the core dataclasses
(IKConfig, LoopSettings, PneumaticsConfig, Faults: ``defaults(node, group)``), the parameter tables of
docs/nodes.md (scripts/gen_parameter_docs.py) and the check of config/*.yaml (test_parameter_schema.py).
Pure: no rclpy.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

from cbha_kinematics.config import flatten, load_yaml

SCHEMA_DIR = Path(__file__).resolve().parent / "schema"
SHARED = "shared"  # schema/shared.yaml: the '/**' parameters (geometry), declared by every node
_SCALAR_TYPES: dict[str, type | tuple[type, ...]] = {"bool": bool, "int": int, "double": float, "string": str}
TYPES = (*_SCALAR_TYPES, *(f"{t}_array" for t in _SCALAR_TYPES))
_ENTRY_KEYS = {"type", "default_value", "default_from", "description", "read_only", "validation"}
_VALIDATORS = {"bounds<>", "one_of<>"}


@dataclass(frozen=True)
class ParameterSpec:
    """One declared parameter: dotted name, default (its type is the parameter's), description, an optional
    closed range (of every element for arrays), the allowed strings, and whether it is read-only."""

    name: str
    default: Any
    description: str
    minimum: float | None = None
    maximum: float | None = None
    read_only: bool = False
    choices: tuple[str, ...] = ()

    @property
    def type_name(self) -> str:
        """The ROS parameter type: bool, int, double, string or <type>_array."""
        value = self.default
        if isinstance(value, list | tuple):
            element = value[0] if value else 0.0
            return f"{_type_of(element)}_array"
        return _type_of(value)

    def check(self, value: Any) -> str | None:
        """None when ``value`` is acceptable, else the reason: type, finiteness, range, allowed strings."""
        expected = self.type_name
        actual = _type_of_value(value)
        if actual != expected and not (expected.endswith("_array") and actual == "empty_array"):
            return f"{self.name}: expected {expected}, got {actual} {value!r}"
        values = value if isinstance(value, list | tuple) else [value]
        for v in values:
            if self.choices and v not in self.choices:
                return f"{self.name}: {v!r} is not one of {', '.join(self.choices)}"
            if isinstance(v, bool) or not isinstance(v, int | float):
                continue
            if not math.isfinite(v):
                return f"{self.name}: {v} is not finite"
            if self.minimum is not None and v < self.minimum:
                return f"{self.name}: {v} is below the minimum {self.minimum}"
            if self.maximum is not None and v > self.maximum:
                return f"{self.name}: {v} is above the maximum {self.maximum}"
        return None


def _type_of(value: Any) -> str:
    if isinstance(value, bool):
        return "bool"
    if isinstance(value, int):
        return "int"
    if isinstance(value, float):
        return "double"
    if isinstance(value, str):
        return "string"
    raise TypeError(f"not a ROS parameter value: {value!r}")


def _type_of_value(value: Any) -> str:
    """The ROS type of a value as set (a list's elements must share one type)."""
    if isinstance(value, list | tuple):
        if not value:
            return "empty_array"
        kinds = {_type_of(v) for v in value}
        return f"{kinds.pop()}_array" if len(kinds) == 1 else "mixed_array"
    try:
        return _type_of(value)
    except TypeError:
        return type(value).__name__


def _coerce(value: Any, type_name: str, where: str) -> Any:
    """A YAML default as the declared type (ints of a double are floats); ValueError when it is not one."""
    base = type_name.removesuffix("_array")
    if type_name not in TYPES:
        raise ValueError(f"{where}: unknown type {type_name!r} (one of {', '.join(TYPES)})")
    items = value if type_name.endswith("_array") else [value]
    if type_name.endswith("_array") and not isinstance(value, list | tuple):
        raise ValueError(f"{where}: default_value of a {type_name} must be a list, got {value!r}")
    out = []
    for item in items:
        if base == "double" and isinstance(item, int) and not isinstance(item, bool):
            item = float(item)
        if _type_of_value(item) != base:
            raise ValueError(f"{where}: default {item!r} is not a {base}")
        out.append(item)
    return out if type_name.endswith("_array") else out[0]


def _default(entry: Mapping[str, Any], where: str) -> Any:
    if "default_from" in entry:
        module, _, attribute = str(entry["default_from"]).partition(":")
        value: Any = importlib.import_module(module)
        for part in attribute.split("."):  # NAME or Class.field (a dataclass field's default)
            value = getattr(value, part)
        return list(value) if isinstance(value, Mapping | tuple | list) else value
    if "default_value" not in entry:
        raise ValueError(f"{where}: needs default_value or default_from")
    return entry["default_value"]


def _entry(name: str, entry: Mapping[str, Any], where: str) -> ParameterSpec:
    unknown = set(entry) - _ENTRY_KEYS
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {sorted(unknown)} (allowed: {sorted(_ENTRY_KEYS)})")
    if not entry.get("description"):
        raise ValueError(f"{where}: a description is required")
    validation = entry.get("validation") or {}
    if set(validation) - _VALIDATORS:
        raise ValueError(f"{where}: unknown validation {sorted(set(validation) - _VALIDATORS)}")
    bounds = validation.get("bounds<>")
    if bounds is not None and (len(bounds) != 2 or bounds[0] > bounds[1]):
        raise ValueError(f"{where}: bounds<> must be [min, max], got {bounds!r}")
    choices = tuple(validation.get("one_of<>", [[]])[0])
    spec = ParameterSpec(
        name=name,
        default=_coerce(_default(entry, where), str(entry.get("type")), where),
        description=" ".join(str(entry["description"]).split()),
        minimum=None if bounds is None else bounds[0],
        maximum=None if bounds is None else bounds[1],
        read_only=bool(entry.get("read_only", False)),
        choices=choices,
    )
    problem = spec.check(spec.default)
    if problem:
        raise ValueError(f"{where}: the default is invalid: {problem}")
    return spec


def _walk(tree: Mapping[str, Any], prefix: str, where: str) -> Iterable[ParameterSpec]:
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if not isinstance(value, Mapping):
            raise ValueError(f"{where}: {name} must be a parameter entry or a group, got {value!r}")
        if "type" in value:
            yield _entry(name, value, f"{where}: {name}")
        else:
            yield from _walk(value, name + ".", where)


@cache
def _load(group: str) -> tuple[ParameterSpec, ...]:
    path = SCHEMA_DIR / f"{group}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in SCHEMA_DIR.glob("*.yaml"))
        raise FileNotFoundError(f"no parameter schema {path.name} in {SCHEMA_DIR} (have: {', '.join(known)})")
    document = load_yaml(path.read_text()) or {}
    key = "/**" if group == SHARED else group
    if set(document) != {key}:
        raise ValueError(f"{path}: expected one top-level key {key!r}, got {sorted(document)}")
    return tuple(_walk(document[key] or {}, "", str(path)))


def node_names() -> list[str]:
    """Nodes that have a schema file."""
    return sorted(p.stem for p in SCHEMA_DIR.glob("*.yaml") if p.stem != SHARED)


def shared_schema() -> dict[str, ParameterSpec]:
    """The '/**' parameters every node declares (geometry.*)."""
    return {s.name: s for s in _load(SHARED)}


def _ros_value(value: Any) -> Any:
    """A core trajectory parameter as a ROS parameter value (numbers as doubles, sequences as lists)."""
    if isinstance(value, bool | str):
        return value
    if isinstance(value, int | float):
        return float(value)
    if isinstance(value, list | tuple):
        return [float(v) for v in value]
    return value


def trajectory_parameter_specs() -> list[ParameterSpec]:
    """trajectory.<name>.<key> for every core trajectory, defaults from the trajectory classes (their home).

    Waypoints have no default trajectory in the core: ``trajectory.waypoints.waypoints`` (flat
    [t, x, y, z, ...]) defaults to the core's two-point WaypointTrajectory, ``trajectory.waypoints.file``
    (a YAML/CSV waypoint file, wins when set) to ''.
    """
    from cbha_kinematics.trajectories import TRAJECTORIES, WaypointTrajectory, make_trajectory

    specs = []
    for name in TRAJECTORIES:
        if name == "waypoints":
            defaults: Mapping[str, Any] = {"waypoints": WaypointTrajectory().params["waypoints"], "file": ""}
        else:
            defaults = make_trajectory(name).params
        for key, value in defaults.items():
            specs.append(ParameterSpec(f"trajectory.{name}.{key}", _ros_value(value),
                                       f"{name} trajectory parameter {key} (SI; trajectories.py)"))
    return specs


# Parameters of a node that come from the core's registries rather than its schema file.
_GENERATED = {"trajectory_node": trajectory_parameter_specs}


def node_schema(node: str) -> dict[str, ParameterSpec]:
    """The parameters ``node`` declares itself (without the shared ones): its file's, then generated ones."""
    specs = list(_load(node))
    if node in _GENERATED:
        specs += _GENERATED[node]()
    return {s.name: s for s in specs}


def schema(node: str) -> dict[str, ParameterSpec]:
    """Everything ``node`` declares: the shared parameters and its own."""
    return {**shared_schema(), **node_schema(node)}


def defaults(node: str, group: str = "") -> dict[str, Any]:
    """Defaults of ``node``'s own parameters in ``group`` (prefix removed; '' = the ungrouped ones).

    The core dataclasses take their field defaults from here, e.g. ``defaults('ik_node', 'ik')['rate_hz']``.
    Lists come back as tuples (immutable dataclass defaults).
    """
    out: dict[str, Any] = {}
    for spec in _load(node):
        if group:
            if not spec.name.startswith(group + "."):
                continue
            key = spec.name[len(group) + 1:]
        else:
            key = spec.name
        if "." not in key:
            out[key] = tuple(spec.default) if isinstance(spec.default, list) else spec.default
    return out


def check_values(specs: Mapping[str, ParameterSpec], values: Mapping[str, Any]) -> list[str]:
    """Every problem of a whole set of values (undeclared names, wrong types, out of range), one line each."""
    problems = []
    for name, value in values.items():
        spec = specs.get(name)
        if spec is None:
            problems.append(f"{name}: not a declared parameter")
            continue
        problem = spec.check(value)
        if problem:
            problems.append(problem)
    return problems



def check_params_file(path: str | Path) -> list[str]:
    """Every problem of a ROS 2 params file against the schema, one line each ([] = it is valid).

    A ``/**`` key must be a shared parameter, a key of a node's section (``ik_node``, ``/**/ik_node``, a
    namespaced ``/arm1/ik_node``) one that node declares (ROS
    silently ignores an undeclared one, so a typo would otherwise go unnoticed); every value must have the
    declared type and lie in its range. Sections of nodes without a schema are reported.
    """
    path = Path(path)
    document = load_yaml(path.read_text()) or {}
    if not isinstance(document, Mapping):
        return [f"{path}: expected a mapping of node names to 'ros__parameters'"]
    problems = []
    for section, body in document.items():
        node = str(section).rstrip("/").split("/")[-1]  # ik_node, /ik_node, /**/ik_node, /arm1/ik_node
        if section == "/**":
            specs = shared_schema()
        elif node in node_names():
            specs = schema(node)
        else:
            problems.append(f"{path}: section {section!r}: no node of that name has a schema "
                            f"(known: {', '.join(node_names())})")
            continue
        if not isinstance(body, Mapping) or not isinstance(body.get("ros__parameters"), Mapping):
            problems.append(f"{path}: section {section!r} must hold a 'ros__parameters' mapping")
            continue
        flat = flatten(body["ros__parameters"])
        problems += [f"{path}: {section}: {problem}" for problem in check_values(specs, flat)]
    return problems


# --- documentation -------------------------------------------------------------------------------
def _doc_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f"'{value}'" if value == "" else value
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_doc_value(v) for v in value) + "]"
    return f"{value:g}" if isinstance(value, float) else str(value)


def markdown_table(specs: Iterable[ParameterSpec], configured: Mapping[str, Any] | None = None) -> str:
    """The Markdown parameter table of docs/nodes.md (scripts/gen_parameter_docs.py writes it there).

    ``configured``: the values a params file (config/cbha.yaml) sets; where one differs from the default it
    is shown beside it.
    """
    configured = configured or {}
    lines = ["| Parameter | Type | Default | Range | Set | Meaning |", "|---|---|---|---|---|---|"]
    for s in specs:
        default = f"`{_doc_value(s.default)}`"
        if s.name in configured and configured[s.name] != s.default:
            default += f" (cbha.yaml: `{_doc_value(configured[s.name])}`)"
        if s.choices:
            allowed = ", ".join(s.choices)
        elif s.minimum is not None and s.maximum is not None:
            allowed = f"[{_doc_value(s.minimum)}, {_doc_value(s.maximum)}]"
        else:
            allowed = ""
        when = "at start" if s.read_only else "run time"
        meaning = s.description.replace("|", "\\|")
        lines.append(f"| `{s.name}` | {s.type_name} | {default} | {allowed} | {when} | {meaning} |")
    return "\n".join(lines) + "\n"
