"""The leaderboard: submissions (one JSON file per defense, detector or model) -> validated -> ranked -> rendered.

It reads JSON alone: no model, simulator or results store is imported, so a board checks and renders on a machine
without torch or MuJoCo. Stages, one module each: ``protocol`` (what v3 requires, and the cascade rule),
``records`` (the outcome codec), ``files`` (the submission files' spelling), ``validation`` (schema, protocol,
consistency, the variant a submission claims), ``ranking`` (robust success per track, paired-test ranks),
``markdown`` and ``html`` (rendering, byte-for-byte deterministic). The run side that writes submissions and
re-runs their episodes is ``badwam_bench.publishing``: ``cascade``, ``submit``, ``matching``, ``verify`` and
``publish``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from badwam_bench.leaderboard.files import default_filename, dumps, write_atomic
from badwam_bench.leaderboard.html import render_html
from badwam_bench.leaderboard.markdown import render_markdown
from badwam_bench.leaderboard.protocol import KINDS, SCHEMA_VERSION, SUITES
from badwam_bench.leaderboard.validation import Submission, first_problem, load_submissions, schema

__all__ = ["KINDS", "SCHEMA_VERSION", "SUITES", "Submission", "default_filename", "dumps", "first_problem",
           "load_submissions", "render_html", "render_markdown", "schema", "write_atomic", "write_board"]


def write_board(subs: list[Submission], out: Path, account: dict[str, Any]) -> None:
    """Write ``out/README.md``, ``out/index.html`` and ``out/verification.json`` (``account``: what was re-run)."""
    markdown, page = render_markdown(subs), render_html(subs)
    write_atomic(Path(out) / "README.md", markdown)
    write_atomic(Path(out) / "index.html", page)
    write_atomic(Path(out) / "verification.json", json.dumps(account, indent=2, sort_keys=True) + "\n")
