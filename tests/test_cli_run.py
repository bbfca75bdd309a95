"""`badwam-bench run` and `report` end to end on a shipped WAM: store, resume, reproducibility, bad input."""

import sqlite3

from tests.conftest import run_cli

SMALL = ("--model", "joint", "--tasks", "reach-v3,push-v3", "--episodes", "2", "--budget", "4", "--workers", "2")


def test_run_twice_same_numbers_and_resume_skips(tmp_path):
    db = tmp_path / "r.sqlite"
    first = run_cli("run", *SMALL, "--attack", "none,spsa", "--db", str(db))
    assert first.returncode == 0, first.stderr
    assert "joint none" in first.stdout and "joint spsa" in first.stdout and "mean" in first.stdout
    conn = sqlite3.connect(db)
    assert conn.execute("SELECT count(*) FROM episodes").fetchone()[0] == 8
    assert conn.execute("SELECT min(queries), max(queries) FROM replans JOIN configs ON replans.config = configs.key "
                        "WHERE configs.json LIKE '%\"attack\": \"spsa\"%'").fetchone() == (5, 5)
    conn.close()
    assert "8 episodes run, 0 already" in first.stderr
    again = run_cli("run", *SMALL, "--attack", "none,spsa", "--db", str(db))
    assert again.returncode == 0 and again.stdout == first.stdout
    assert "0 episodes run, 8 already" in again.stderr
    fresh = run_cli("run", *SMALL, "--attack", "none,spsa", "--db", str(tmp_path / "fresh.sqlite"))
    assert fresh.stdout == first.stdout
    report = run_cli("report", "--db", str(db), "--format", "csv")
    assert report.returncode == 0, report.stderr
    assert report.stdout.startswith("table,") and "Per-task success" in report.stdout


def test_killed_run_resumes_to_the_uninterrupted_table(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    args = ("run", "--model", "joint", "--tasks", "reach-v3,push-v3", "--episodes", "3", "--attack", "spsa",
            "--budget", "2", "--workers", "1", "--batch-size", "1")
    reference = run_cli(*args, "--db", str(tmp_path / "ref.sqlite"))
    assert reference.returncode == 0, reference.stderr
    db = tmp_path / "killed.sqlite"
    proc = subprocess.Popen([sys.executable, "-c", "from badwam_bench.cli import main; main()", *args, "--db", str(db)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 300
    stored = 0
    while time.time() < deadline and proc.poll() is None:
        if db.exists():
            try:
                conn = sqlite3.connect(db, timeout=1)
                stored = conn.execute("SELECT count(*) FROM episodes").fetchone()[0]
                conn.close()
            except sqlite3.OperationalError:
                stored = 0
            if stored >= 1:
                break
        time.sleep(0.2)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert 1 <= stored < 6
    resumed = run_cli(*args, "--db", str(db))
    assert resumed.returncode == 0, resumed.stderr
    assert resumed.stdout == reference.stdout
    assert f"{6 - stored} episodes run, {stored} already" in resumed.stderr
    conn = sqlite3.connect(db)
    assert conn.execute("SELECT count(*), count(DISTINCT task || seed) FROM episodes").fetchone() == (6, 6)
    conn.close()
