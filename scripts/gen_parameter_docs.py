#!/usr/bin/env python3
"""Write the parameter tables of docs/nodes.md from the schema (cbha_kinematics/schema/*.yaml).

    python scripts/gen_parameter_docs.py          # rewrite the tables in place
    python scripts/gen_parameter_docs.py --check  # exit 1 if a table is out of date (test_parameter_schema)

Each table sits between ``<!-- parameters:NAME begin -->`` and ``<!-- parameters:NAME end -->`` (NAME: a
node, or ``shared`` for the geometry every node declares); values config/cbha.yaml sets differently are
shown beside the defaults.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

from cbha_kinematics import config, parameters

DOC = Path(__file__).resolve().parent.parent / "docs" / "nodes.md"
BLOCK = re.compile(r"(<!-- parameters:(?P<name>\w+) begin -->\n)(?P<body>.*?)"
                   r"(<!-- parameters:(?P=name) end -->)", re.S)


def table(name: str) -> str:
    """The table of one node (or 'shared'), with config/cbha.yaml's values beside differing defaults."""
    node = parameters.node_names()[0] if name == parameters.SHARED else name
    configured = config.load_parameters(node, config.config_dir() / config.DEFAULT_CONFIG_NAME)
    if name == parameters.SHARED:
        return parameters.markdown_table(parameters.shared_schema().values(), configured)
    return parameters.markdown_table(parameters.node_schema(name).values(), configured)


def render(text: str) -> str:
    """``text`` with every marked table regenerated (ValueError naming an unknown table)."""
    known = {parameters.SHARED, *parameters.node_names()}

    def fill(match: re.Match[str]) -> str:
        name = match.group("name")
        if name not in known:
            raise ValueError(f"{DOC}: no schema for table {name!r} (known: {', '.join(sorted(known))})")
        return match.group(1) + table(name) + match.group(4)

    return BLOCK.sub(fill, text)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--check", action="store_true", help="only check; exit 1 when a table is out of date")
    args = parser.parse_args(argv)
    text = DOC.read_text()
    present = {m.group("name") for m in BLOCK.finditer(text)}
    missing = sorted({parameters.SHARED, *parameters.node_names()} - present)
    if missing:
        print(f"{DOC}: no parameter table for {', '.join(missing)}", file=sys.stderr)
        return 1
    new = render(text)
    if new == text:
        return 0
    if args.check:
        print(f"{DOC}: parameter tables are out of date: run python scripts/gen_parameter_docs.py",
              file=sys.stderr)
        return 1
    DOC.write_text(new)
    print(f"{DOC}: parameter tables rewritten")
    return 0


if __name__ == "__main__":
    sys.exit(main())
