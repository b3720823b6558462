"""The errors of the bag tools; each names the file and the problem: ``str(e)`` = ``"<path>: <problem>"``.

All are ``BagError`` (a ``ValueError``); the CLI prints them on one line and exits 2, never a traceback.

* ``BagNotFoundError``   the path does not exist (also a ``FileNotFoundError``);
* ``NotABagError``       the path exists but is no rosbag2 bag or MCAP file (wrong kind of file, a directory
                         named ``.mcap``, no ``.mcap`` in the directory, not the MCAP magic);
* ``BagMetadataError``   metadata.yaml is missing, unreadable, not UTF-8, not YAML or not rosbag2 metadata;
* ``BagTruncatedError``  the MCAP file has no summary/footer (a killed recorder): ``cbha bag repair`` helps;
* ``BagCorruptError``    the file's records or chunks are damaged (CRC mismatch, bad lengths, undecodable);
* ``BagContentError``    the bag reads, but lacks what the tool needs (topics, types, stored geometry).

Pure: no rclpy.
"""

from __future__ import annotations

from pathlib import Path

__all__ = [
    "BagContentError",
    "BagCorruptError",
    "BagError",
    "BagMetadataError",
    "BagNotFoundError",
    "BagTruncatedError",
    "NotABagError",
]


class BagError(ValueError):
    """A bag that cannot be read, repaired or used: ``path`` (file or directory) and ``problem``."""

    def __init__(self, path: str | Path, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{path}: {problem}")


class BagNotFoundError(BagError, FileNotFoundError):
    """The bag path does not exist."""

    def __init__(self, path: str | Path, problem: str = "bag not found") -> None:
        super().__init__(path, problem)

    def __str__(self) -> str:  # FileNotFoundError's own __str__ would print (errno, strerror)
        return f"{self.path}: {self.problem}"


class NotABagError(BagError):
    """The path is not a rosbag2 bag or an MCAP file."""


class BagMetadataError(BagError):
    """metadata.yaml is missing or unusable."""


class BagTruncatedError(BagError):
    """The MCAP file ends early (no summary or footer): its recorder was killed."""


class BagCorruptError(BagError):
    """Damaged records or chunks."""


class BagContentError(BagError):
    """A readable bag without what the tool needs."""
