"""Runs that share one store: a new file created by many openers at once, episodes claimed so none runs twice."""

from __future__ import annotations

import os
import re
import socket
import sqlite3
import subprocess
import sys
import time
from multiprocessing import get_context
from pathlib import Path

from badwam_bench.running.claims import Claims
from badwam_bench.results.store import Store
from tests.conftest import run_cli


def _open_at(args: tuple[str, float]) -> str:
    path, start = args
    time.sleep(max(0.0, start - time.time()))
    try:
        with Store(path) as store:
            store.add_config("k", {"model": "joint"})
        return "ok"
    except Exception as exc:  # the outcome under test: any error at all is a failure
        return f"{type(exc).__name__}: {exc}"


def test_many_processes_creating_one_new_store_at_once_all_succeed(tmp_path: Path) -> None:
    with get_context("spawn").Pool(8) as pool:
        outcomes = []
        for i in range(5):
            start = time.time() + 1.0
            outcomes += pool.map(_open_at, [(str(tmp_path / f"s{i}.sqlite"), start)] * 8)
    assert outcomes == ["ok"] * 40
    with sqlite3.connect(tmp_path / "s0.sqlite") as db:
        assert db.execute("SELECT count(*) FROM configs").fetchone() == (1,)


RUN = ("run", "--model", "joint", "--tasks", "reach-v3", "--episodes", "2", "--detectors", "none", "--workers", "1")


def _claimed(db: Path) -> int:
    try:
        with sqlite3.connect(db, timeout=1) as conn:
            return conn.execute("SELECT count(*) FROM claims").fetchone()[0]
    except sqlite3.OperationalError:
        return 0  # no store or no schema yet


def test_a_second_run_computes_only_what_the_first_has_not_claimed(tmp_path: Path) -> None:
    """The first run claims its 2 clean episodes; the second, started once those claims are in the store, asks for
    the clean and the random episodes: it computes the 2 random ones and waits for (or finds) the clean ones."""
    db = tmp_path / "shared.sqlite"
    cli = [sys.executable, "-c", "from badwam_bench.cli.commands import main; main()", *RUN, "--db", str(db)]
    first = subprocess.Popen([*cli, "--attack", "none"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300
    while _claimed(db) < 2 and first.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)  # until the first run's claims are in the store
    second = subprocess.Popen([*cli, "--attack", "none,random"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True)
    outputs = [p.communicate(timeout=600) for p in (first, second)]
    assert [p.returncode for p in (first, second)] == [0, 0], [err for _, err in outputs]
    ran = [int(re.search(r"(\d+) episodes run", err).group(1)) for _, err in outputs]
    assert ran == [2, 2], [err.splitlines()[-1] for _, err in outputs]  # each clean and random episode ran once
    assert outputs[0][0].strip() and outputs[0][0].strip().splitlines()[0] in outputs[1][0]
    with sqlite3.connect(db) as conn:
        assert conn.execute("SELECT count(*) FROM episodes").fetchone() == (4,)
        assert conn.execute("SELECT count(*) FROM claims").fetchone() == (0,)  # released
    rerun = run_cli(*RUN, "--attack", "none,random", "--db", str(db))
    assert rerun.returncode == 0 and "0 episodes run, 4 already in" in rerun.stderr


def _claims_of(store: Store) -> list[tuple]:
    return list(store.conn.execute("SELECT task, seed, owner FROM claims ORDER BY task, seed"))


def test_a_claim_goes_to_one_run_and_frees_when_its_owner_is_gone(tmp_path: Path) -> None:
    pairs = [("reach-v3", 0), ("reach-v3", 1)]
    with Store(tmp_path / "r.sqlite") as store:
        first, second = Claims(store.path), Claims(store.path)
        assert store.claim(first, "k", pairs) == (pairs, [])
        assert store.claim(second, "k", pairs) == ([], pairs)  # live owner: wait, do not recompute
        dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
        here_dead = f"{socket.gethostname()}/{int(dead.stdout)}/x"
        elsewhere = "another-host/1/x"
        store.conn.execute("UPDATE claims SET owner = ? WHERE seed = 0", (here_dead,))
        store.conn.execute("UPDATE claims SET owner = ?, expires = ? WHERE seed = 1", (elsewhere, time.time() + 60))
        assert store.claim(second, "k", pairs) == ([("reach-v3", 0)], [("reach-v3", 1)])  # a killed run's: free at once
        store.conn.execute("UPDATE claims SET expires = ? WHERE seed = 1", (time.time() - 1,))
        assert store.claim(second, "k", pairs) == (pairs, [])  # a lease not renewed: free (seed 0 was its own already)
        assert {owner for *_, owner in _claims_of(store)} == {second.owner}


def test_a_live_run_renews_its_leases_and_releases_them(tmp_path: Path) -> None:
    with Store(tmp_path / "r.sqlite") as store:
        with Claims(store.path, lease=1.0, renew=0.1) as claims:
            store.claim(claims, "k", [("reach-v3", 0)])
            (granted,), = store.conn.execute("SELECT expires FROM claims")
            deadline = time.monotonic() + 60
            while store.conn.execute("SELECT expires FROM claims").fetchone()[0] < granted + 0.5:
                assert time.monotonic() < deadline, "the lease was never renewed"
                time.sleep(0.02)  # until renewals moved the lease half a lease past its first expiry
            assert store.claim(Claims(store.path), "k", [("reach-v3", 0)]) == ([], [("reach-v3", 0)])
        assert _claims_of(store) == []
    assert os.path.exists(tmp_path / "r.sqlite")


def test_a_store_the_process_really_cannot_write_is_one_line_and_still_readable(tmp_path: Path) -> None:
    """An immutable file (``chattr +i``): even root cannot write it, unlike a file without write permission."""
    import shutil

    import pytest

    from tests.conftest import assert_one_line_error

    db = tmp_path / "r.sqlite"
    run = ("run", "--model", "joint", "--attack", "none", "--tasks", "reach-v3", "--episodes", "1", "--detectors", "none")
    assert run_cli(*run, "--db", str(db)).returncode == 0
    if shutil.which("chattr") is None or subprocess.run(["chattr", "+i", str(db)], capture_output=True).returncode:
        pytest.skip("this filesystem cannot make a file immutable")
    try:
        before = db.read_bytes()
        assert_one_line_error(run_cli(*run, "--attack", "random", "--db", str(db)), f"--db {db} is not writable")
        report = run_cli("report", "--db", str(db))
        assert report.returncode == 0 and "reach-v3" in report.stdout
        assert db.read_bytes() == before
    finally:
        subprocess.run(["chattr", "-i", str(db)], check=True)
