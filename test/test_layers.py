"""One-way layers: core (no rclpy) <- ROS layer (nodes/) <- application (cli/); packages list their modules.

Read from the source (every import statement, also those inside functions), not by importing: an import
inside a function that a test never calls still counts.
"""

from __future__ import annotations

import ast
import importlib

import pytest
from helpers.ros_env import REPO

PACKAGE_DIR = REPO / "cbha_kinematics"
# Modules that need a ROS runtime (rclpy and the generated message packages); the core imports none of them.
ROS_ROOTS = {"rclpy", "rcl_interfaces", "builtin_interfaces", "cbha_msgs", "std_msgs", "std_srvs",
             "geometry_msgs", "sensor_msgs", "visualization_msgs", "diagnostic_msgs", "nav_msgs", "tf2_msgs",
             "launch", "launch_ros"}


def imports(path, package: str | None = None) -> set[str]:
    """Every module name an import statement of ``path`` names (absolute; relative ones resolved against
    ``package``, by default the path's own package)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    if package is None:
        package = ".".join(path.relative_to(REPO).with_suffix("").parts[:-1])
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*parts, base] if base else parts)
            found.add(base)
            found |= {f"{base}.{a.name}" for a in node.names}
    return found


def modules(under: str = "") -> list:
    return sorted(p for p in (PACKAGE_DIR / under).rglob("*.py") if "__pycache__" not in p.parts)


def layer(path) -> str:
    first = path.relative_to(PACKAGE_DIR).parts[0]
    return first if first in ("nodes", "cli") else "core"


def test_core_imports_neither_ros_nor_the_layers_above():
    bad = []
    for path in modules():
        if layer(path) != "core":
            continue
        for name in imports(path):
            upward = name.startswith(("cbha_kinematics.nodes", "cbha_kinematics.cli"))
            if name.split(".")[0] in ROS_ROOTS or upward:
                bad.append(f"{path.relative_to(PACKAGE_DIR)} imports {name}")
    assert not bad, "\n".join(bad)


def test_ros_layer_does_not_import_the_application_layer():
    upward = [f"{path.relative_to(PACKAGE_DIR)} imports {name}" for path in modules("nodes")
              for name in sorted(imports(path)) if name.startswith("cbha_kinematics.cli")]
    assert not upward, "\n".join(upward)


def test_import_resolution_sees_relative_and_function_level_imports(tmp_path):
    """The checker itself: relative imports and imports inside a function are found, fully named."""
    source = tmp_path / "m.py"
    source.write_text("from .geometry import X\nfrom ..cli import main\n"
                      "def f():\n    import rclpy.node\n    from cbha_kinematics import names\n")
    found = imports(source, package="cbha_kinematics.bag")
    assert {"cbha_kinematics.bag.geometry", "cbha_kinematics.cli.main", "rclpy.node",
            "cbha_kinematics.names"} <= found, sorted(found)


@pytest.mark.parametrize("package", ["cbha_kinematics", "cbha_kinematics.bag", "cbha_kinematics.nodes",
                                     "cbha_kinematics.cli"])
def test_every_package_lists_its_public_modules_in_all(package):
    directory = REPO.joinpath(*package.split("."))
    present = {p.stem for p in directory.glob("*.py") if not p.stem.startswith("_")}
    present |= {p.parent.name for p in directory.glob("*/__init__.py")}
    if package == "cbha_kinematics":
        present -= {"nodes", "cli"}  # the ROS and application layers: not part of the core's star-import
    listed = importlib.import_module(package).__all__
    init = directory / "__init__.py"
    assert not set(present) - set(listed), f"add {sorted(set(present) - set(listed))} to __all__ in {init}"
    assert not set(listed) - present, f"{init}: __all__ names no module {sorted(set(listed) - present)}"
    assert list(listed) == sorted(listed), "keep __all__ sorted"


def test_the_package_declares_its_type_hints():
    assert (PACKAGE_DIR / "py.typed").is_file()
    assert "py.typed" in (REPO / "setup.py").read_text()
