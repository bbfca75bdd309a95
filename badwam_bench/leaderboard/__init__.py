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
from badwam_bench.version import VERIFY_SAMPLE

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


def generate(submissions: Path, out: Path, db: Path | None = None, check_only: bool = False,
             verify_sample: int = VERIFY_SAMPLE, verify_seed: int = 0, workers: int = 2,
             progress: bool = True) -> tuple[list[Submission], list[str]]:
    """Validate every submission; unless ``check_only`` or any is bad, verify the board by re-running
    ``verify_sample`` sampled episodes of each entry (``badwam_bench.verify``; 0 skips it, and the account says so),
    then write ``out/README.md``, ``out/index.html`` and ``out/verification.json``."""
    import json

    subs, errors = load_submissions(submissions, db)
    if errors or check_only:
        return subs, errors
    account: dict = {"sample": 0, "note": "not verified: written with --verify-sample 0"}
    if verify_sample:
        from badwam_bench.verify import verify

        checked, errors = verify(subs, verify_sample, verify_seed, workers, progress)
        if errors:
            return subs, errors
        account = checked.summary(subs, verify_sample, verify_seed)
    markdown, page = render_markdown(subs), render_html(subs)
    write_atomic(Path(out) / "README.md", markdown)
    write_atomic(Path(out) / "index.html", page)
    write_atomic(Path(out) / "verification.json", json.dumps(account, indent=2, sort_keys=True) + "\n")
    return subs, errors
