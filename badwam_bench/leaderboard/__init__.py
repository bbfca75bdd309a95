"""The leaderboard: submissions (one JSON file per defense, detector or model) -> validated -> ranked -> rendered.

Stages, one module each: ``protocol`` (what v3 requires, and the cascade rule), ``records`` (the outcome codec they share),
``cascade`` (running an entry's protocol), ``submission`` (built from a results store by
``badwam-bench submit``), ``validation`` (schema, protocol, consistency), ``matching`` (the numbers
against a store), ``ranking`` (robust success per track, paired-test ranks), ``markdown`` and
``html`` (rendering, byte-for-byte deterministic, from the submissions alone).
"""

from __future__ import annotations

from pathlib import Path

from badwam_bench.leaderboard.html import render_html
from badwam_bench.leaderboard.markdown import render_markdown
from badwam_bench.leaderboard.protocol import KINDS, SCHEMA_VERSION, SUITES
from badwam_bench.leaderboard.submission import build_submission, default_filename, dumps, resolve_kind, write_atomic
from badwam_bench.leaderboard.validation import Submission, first_problem, schema
from badwam_bench.leaderboard.validation import load_submissions as load_valid

__all__ = ["KINDS", "SCHEMA_VERSION", "SUITES", "Submission", "build_submission", "default_filename", "dumps",
           "first_problem", "generate", "load_submissions", "render_html", "render_markdown", "resolve_kind", "schema",
           "write_atomic"]


def load_submissions(folder: Path, db: Path | None = None) -> tuple[list[Submission], list[str]]:
    """Every ``*.json`` in ``folder``, validated, and (with ``db``) matched against that results store."""
    subs, errors = load_valid(folder)
    if db is not None:
        from badwam_bench.leaderboard.matching import match_store

        subs, mismatched = match_store(subs, db)
        errors = sorted(errors + mismatched, key=lambda line: line.split(": ", 1)[0])
    return subs, errors


def generate(submissions: Path, out: Path, db: Path | None = None, check_only: bool = False) -> tuple[list[Submission], list[str]]:
    """Validate every submission; unless ``check_only`` or any is bad, write ``out/README.md`` and ``out/index.html``."""
    subs, errors = load_submissions(submissions, db)
    if errors or check_only:
        return subs, errors
    markdown, page = render_markdown(subs), render_html(subs)
    write_atomic(Path(out) / "README.md", markdown)
    write_atomic(Path(out) / "index.html", page)
    return subs, errors
