"""Submission files: the one JSON spelling every submission is written in, its atomic write and its file name."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

from badwam_bench.paths import replacing


def dumps(submission: dict[str, Any]) -> str:
    """The canonical JSON of a submission (sorted keys, no NaN), so a rebuilt file compares byte for byte."""
    return json.dumps(submission, indent=2, sort_keys=True, ensure_ascii=False, allow_nan=False) + "\n"


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same folder and a rename (``paths.replacing``)."""
    with replacing(Path(path)) as tmp, open(tmp, "w", encoding="utf-8", newline="\n") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())


def default_filename(name: str) -> str:
    """The file an entry ``name`` is submitted as: its name with anything but [A-Za-z0-9._-] replaced."""
    return re.sub(r"[^A-Za-z0-9._-]", "_", name) + ".json"
