"""`badwam-bench run` and `report` end to end on a shipped WAM: store, resume, reproducibility, bad input."""

import sqlite3

from tests.conftest import run_cli

SMALL = ("--model", "joint", "--tasks", "reach-v3,push-v3", "--episodes", "1", "--budget", "4", "--workers", "2",
         "--max-steps", "64")


def test_run_twice_same_numbers_and_resume_skips(tmp_path):
    db = tmp_path / "r.sqlite"
    first = run_cli("run", *SMALL, "--attack", "none,spsa", "--db", str(db))
    assert first.returncode == 0, first.stderr
    assert "joint none" in first.stdout and "joint spsa" in first.stdout and "mean" in first.stdout
    conn = sqlite3.connect(db)
    assert conn.execute("SELECT count(*) FROM episodes").fetchone()[0] == 4
    assert conn.execute("SELECT min(queries), max(queries) FROM replans JOIN configs ON replans.config = configs.key "
                        "WHERE configs.json LIKE '%\"attack\": \"spsa\"%'").fetchone() == (5, 5)
    conn.close()
    assert "4 episodes run, 0 already" in first.stderr
    again = run_cli("run", *SMALL, "--attack", "none,spsa", "--db", str(db))
    assert again.returncode == 0 and again.stdout == first.stdout
    assert "0 episodes run, 4 already" in again.stderr
    fresh = run_cli("run", *SMALL, "--attack", "none,spsa", "--workers", "1", "--db", str(tmp_path / "fresh.sqlite"))
    assert fresh.stdout == first.stdout  # a fresh store, and one worker instead of a pool of two
    report = run_cli("report", "--db", str(db), "--format", "csv")
    assert report.returncode == 0, report.stderr
    assert report.stdout.startswith("table,") and "Per-task success" in report.stdout
