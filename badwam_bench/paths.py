"""Checks on the paths the CLI reads and writes, done before any work so a bad path is one line, not a traceback.

Permission bits do not say whether a folder can be created (root may "write" to ``/proc``), so a
folder that does not exist yet is probed by creating and removing a temporary folder in its
deepest existing ancestor; nothing is left behind.

Every file the CLI writes is written through ``replacing``: a temporary file beside it, renamed over it
once complete (a stopped write leaves the old file or none, never a partial one). A rename replaces a FIFO,
a device node or a folder as readily as a file, so ``check_replaceable`` refuses those first.
"""

from __future__ import annotations

import os
import stat
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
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


KINDS = ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
         (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))
"""What an existing output target may be instead of a regular file or a symlink, in words."""


def check_replaceable(path: Path, option: str = "") -> None:
    """Refuse an existing ``path`` that is neither a regular file nor a symlink (which a rename replaces, not follows):
    writing would replace a FIFO, a device node or a folder. Nothing existing at ``path`` is fine."""
    try:
        mode = os.lstat(path).st_mode
    except (FileNotFoundError, NotADirectoryError):  # nothing there (the folder checks say whether it can be made)
        return
    if stat.S_ISREG(mode) or stat.S_ISLNK(mode):
        return
    kind = next((words for test, words in KINDS if test(mode)), "not a regular file")
    raise BadInputError(f"{option + ' ' if option else ''}{path} is {kind}; refusing to replace it (give a path that "
                        "is a regular file or does not exist yet)")


@contextmanager
def replacing(path: Path, option: str = "") -> Iterator[Path]:
    """A temporary path beside ``path`` (same suffix, so a writer that picks its format by suffix still can) for the
    caller to write; renamed over ``path`` when the block ends, removed if it raises. Refuses what is not a file."""
    path = Path(path)
    check_replaceable(path, option)
    path.parent.mkdir(parents=True, exist_ok=True)  # check_output_file allowed a folder that can be made
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def check_output_file(path: Path, option: str) -> None:
    """``path`` can be written: an existing writable file, or a new file whose folder exists or can be made."""
    path = Path(path)
    if path.is_dir():
        raise BadInputError(f"{option} {path} is a folder; give a file path")
    check_replaceable(path, option)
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
