"""Publishing a board: validate every submission (the board, JSON alone), match it against a results store when one
is given, verify it by re-running a seeded sample of its episodes (``verify``), then write it."""

from __future__ import annotations

from pathlib import Path

from badwam_bench.leaderboard import Submission, load_submissions, write_board
from badwam_bench.version import VERIFY_SAMPLE


def checked_submissions(folder: Path, db: Path | None = None) -> tuple[list[Submission], list[str]]:
    """Every ``*.json`` in ``folder``, validated, and (with ``db``) matched against that results store."""
    subs, errors = load_submissions(folder)
    if db is not None:
        from badwam_bench.publishing.matching import match_store

        subs, mismatched = match_store(subs, db)
        errors = sorted(errors + mismatched, key=lambda line: line.split(": ", 1)[0])
    return subs, errors


def publish(submissions: Path, out: Path, db: Path | None = None, check_only: bool = False,
            verify_sample: int = VERIFY_SAMPLE, verify_seed: int = 0, workers: int = 2,
            progress: bool = True) -> tuple[list[Submission], list[str]]:
    """Validate every submission; unless ``check_only`` or any is bad, verify the board by re-running
    ``verify_sample`` sampled episodes of each entry (0 skips it, and the account says so), then write it to ``out``."""
    subs, errors = checked_submissions(submissions, db)
    if errors or check_only:
        return subs, errors
    account: dict = {"sample": 0, "note": "not verified: written with --verify-sample 0"}
    if verify_sample:
        from badwam_bench.publishing.verify import verify

        checked, errors = verify(subs, verify_sample, verify_seed, workers, progress)
        if errors:
            return subs, errors
        account = checked.summary(subs, verify_sample, verify_seed)
    write_board(subs, out, account)
    return subs, errors
