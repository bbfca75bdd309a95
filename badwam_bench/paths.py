"""Checks on the paths the CLI reads and writes, done before any work so a bad path is one line, not a traceback.

Permission bits do not say whether a folder can be created (root may "write" to ``/proc``), so a
folder that does not exist yet is probed by creating and removing a temporary folder in its
deepest existing ancestor; nothing is left behind.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from badwam_bench.errors import BadInputError


def _creatable(folder: Path, option: str, path: Path) -> None:
    probe = folder
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir():
        raise BadInputError(f"{option} {path}: cannot create it ({probe} is a file, not a folder)")
    try:
        os.rmdir(tempfile.mkdtemp(dir=probe, prefix=".badwam-probe-"))
    except OSError as exc:
        raise BadInputError(f"{option} {path}: cannot create it ({probe} is not a writable folder: {exc.strerror})") from None


def check_output_file(path: Path, option: str) -> None:
    """``path`` can be written: an existing writable file, or a new file whose folder exists or can be made."""
    path = Path(path)
    if path.is_dir():
        raise BadInputError(f"{option} {path} is a folder; give a file path")
    if path.exists():
        if not os.access(path, os.W_OK):
            raise BadInputError(f"{option} {path} is not writable")
        return
    _creatable(path.parent if str(path.parent) else Path("."), option, path)


def check_output_dir(path: Path, option: str) -> None:
    """``path`` is (or can become) a writable folder."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise BadInputError(f"{option} {path} is a file; give a folder")
    _creatable(path, option, path)


def check_input_file(path: Path, option: str) -> None:
    """``path`` is an existing readable file."""
    path = Path(path)
    if not path.exists():
        raise BadInputError(f"{option} {path} does not exist")
    if path.is_dir():
        raise BadInputError(f"{option} {path} is a folder; give a file")
    if not os.access(path, os.R_OK):
        raise BadInputError(f"{option} {path} is not readable")


def check_input_dir(path: Path, option: str) -> None:
    """``path`` is an existing readable folder."""
    path = Path(path)
    if not path.is_dir():
        raise BadInputError(f"{option} {path} " + ("is a file; give a folder" if path.exists() else "does not exist"))
    if not os.access(path, os.R_OK | os.X_OK):
        raise BadInputError(f"{option} {path} is not readable")
