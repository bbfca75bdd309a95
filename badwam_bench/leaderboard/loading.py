"""Reading a submission file strictly: JSON that Python's parser would accept but no honest submission holds is refused.

``json.loads`` takes NaN and Infinity, lone surrogates (``\\ud800``), integers of any length (until
Python's 4,300-digit guard raises) and nesting until the recursion limit. Each is refused here with
one line naming the file's field, before validation sees the data. Only a regular file is read: a symbolic link
(which could point anywhere, such as /etc/passwd), a folder or a named pipe named ``*.json`` is refused unread.
"""

from __future__ import annotations

import json
import math
import os
import stat
from pathlib import Path
from typing import Any

MAX_DEPTH = 32
"""Deepest nesting a submission needs is 5 (results / record / roc / fpr / value); 32 leaves room."""
MAX_INT_DIGITS = 18
"""No count in a submission needs more digits than this."""


class _Refused:
    """A parsed value the loader will refuse, with what it was."""

    def __init__(self, what: str):
        self.what = what


def _constant(text: str) -> _Refused:
    return _Refused(f"is {text}, not a finite number")


def _integer(text: str) -> int | _Refused:
    return _Refused(f"is an integer of {len(text.lstrip('-'))} digits") if len(text.lstrip("-")) > MAX_INT_DIGITS else int(text)


def _real(text: str) -> float | _Refused:
    value = float(text)
    return value if math.isfinite(value) else _Refused(f"is {text}, which overflows a float")


def _depth(text: str) -> int:
    """Deepest bracket nesting outside strings (scanned before parsing, so deep input never reaches the parser)."""
    depth = deepest = 0
    in_string = escaped = False
    for char in text:
        if in_string:
            if escaped:
                escaped = False
            elif char == "\\":
                escaped = True
            elif char == '"':
                in_string = False
        elif char == '"':
            in_string = True
        elif char in "[{":
            depth += 1
            deepest = max(deepest, depth)
            if deepest > MAX_DEPTH:
                return deepest
        elif char in "]}":
            depth -= 1
    return deepest


def _first_refused(value: Any, where: str) -> str | None:
    """What the first refused value in ``value`` is, and where ('results/3/value'), or None."""
    if isinstance(value, _Refused):
        return f"field {where or 'top level'} {value.what}"
    if isinstance(value, str):
        try:
            value.encode("utf-8")
        except UnicodeEncodeError:
            return f"field {where or 'top level'} holds a lone surrogate (not a Unicode character)"
        return None
    if isinstance(value, dict):
        for key, item in value.items():
            path = f"{where}/{key}" if where else str(key)
            problem = _first_refused(key, f"{where} (a key)".strip()) or _first_refused(item, path)
            if problem:
                return problem
    if isinstance(value, list):
        for i, item in enumerate(value):
            problem = _first_refused(item, f"{where}/{i}" if where else str(i))
            if problem:
                return problem
    return None


_KINDS = ((stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a named pipe"), (stat.S_ISSOCK, "a socket"),
          (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"))


def _not_regular(mode: int) -> str:
    what = next((name for test, name in _KINDS if test(mode)), "a special file")
    return f"is not a regular file ({what}); a submission is one JSON file in the folder"


def _read_regular(path: Path) -> tuple[bytes, str | None]:
    """The bytes of ``path`` if it is a regular file (a symbolic link is not followed), else (b'', why not)."""
    try:
        info = os.lstat(path)
        if stat.S_ISLNK(info.st_mode):
            target = os.readlink(path)
            shown = repr(target) if len(target) <= 60 else repr(target[:57]) + "..."
            return b"", (f"is a symbolic link (to {shown}), not a regular file; copy the submission into the folder "
                         f"instead of linking it")
        if not stat.S_ISREG(info.st_mode):
            return b"", _not_regular(info.st_mode)
        # O_NOFOLLOW and the second check: the path may have been swapped for a link or a pipe since lstat
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0))
    except OSError as exc:
        return b"", f"cannot be read ({exc.strerror or exc})"
    try:
        with os.fdopen(fd, "rb") as handle:
            mode = os.fstat(handle.fileno()).st_mode
            return (handle.read(), None) if stat.S_ISREG(mode) else (b"", _not_regular(mode))
    except OSError as exc:
        return b"", f"cannot be read ({exc.strerror or exc})"


def load_json(path: Path) -> tuple[Any, str | None]:
    """(data, None) for a well-formed submission file, or (None, one line saying what is wrong and where)."""
    raw, problem = _read_regular(Path(path))
    if problem:
        return None, problem
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        return None, f"not UTF-8 text ({exc.reason} at byte {exc.start})"
    if _depth(text) > MAX_DEPTH:
        return None, f"JSON nested deeper than {MAX_DEPTH} levels"
    try:
        data = json.loads(text, parse_constant=_constant, parse_int=_integer, parse_float=_real)
    except json.JSONDecodeError as exc:
        return None, f"not valid JSON (line {exc.lineno} column {exc.colno}: {exc.msg})"
    problem = _first_refused(data, "")
    return (None, problem) if problem else (data, None)
