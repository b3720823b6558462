"""Rewrite the wheel builder's paths in the venv's *Export.cmake files (docs/install.md, step 2).

The ROS wheels' exported cmake targets name /opt/python/cp311-cp311/... include dirs that do not
exist here; cmake then fails with "Imported target ... includes non-existent path".
"""

import sys
import sysconfig
from pathlib import Path

import numpy

BUILDER_PYTHON_INCLUDE = "/opt/python/cp311-cp311/include/python3.11"
BUILDER_NUMPY_INCLUDE = "/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include"


def main(venv: str) -> int:
    replacements = {
        BUILDER_NUMPY_INCLUDE: numpy.get_include(),
        BUILDER_PYTHON_INCLUDE: sysconfig.get_paths()["include"],
    }
    fixed = 0
    for path in Path(venv, "share").glob("*/cmake/*.cmake"):
        text = path.read_text()
        new = text
        for old, repl in replacements.items():
            new = new.replace(old, repl)
        if new != text:
            path.write_text(new)
            fixed += 1
    print(f"fix_cmake_paths: rewrote builder paths in {fixed} cmake files")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
