"""Hostile stores and output paths: claims that cannot block, locks that cannot drop an episode, outputs that cannot
replace a FIFO, a device node or a folder."""

from __future__ import annotations

import json
import os
import sqlite3
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from badwam_bench.running.claims import CLOCK_SKEW_SECONDS, LEASE_SECONDS, Claims
from badwam_bench.errors import BadInputError
from badwam_bench.results.store import Store
from tests.conftest import assert_one_line_error, run_cli
from tests.test_store import _episode

KEY = "k"
PAIR = ("reach-v3", 0)
OTHER = "another-host/1/x"  # a live owner on another host: only its lease says whether it still holds the episode
HORIZON = LEASE_SECONDS + CLOCK_SKEW_SECONDS
RUN = ("run", "--model", "joint", "--tasks", "reach-v3", "--episodes", "1", "--attack", "none", "--detectors", "none",
       "--workers", "1")


def _stopped_in_one_line(proc: subprocess.CompletedProcess, *needles: str) -> None:
    """A run stopped mid-way: non-zero exit, no traceback, its last line the error (progress lines may come first)."""
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("error: "), proc.stderr
    for needle in needles:
        assert needle in last, last


def _one_line(exc: BaseException, *needles: str) -> None:
    text = str(exc)
    assert "\n" not in text and "Traceback" not in text, text
    for needle in needles:
        assert needle in text, text


def _untyped_claims(path: Path) -> None:
    """Swap the store's claims table for one with the right columns and key but no types, which keeps any value."""
    with sqlite3.connect(path) as conn:
        conn.execute("DROP TABLE claims")
        conn.execute("CREATE TABLE claims (config, task, seed, owner, expires, PRIMARY KEY (config, task, seed))")


# --- claims -------------------------------------------------------------------------------------------------------

EXPIRES = st.one_of(
    st.floats(-1e7, 1e7).map(lambda d: ("offset", d)),
    st.floats(allow_nan=True, allow_infinity=True).map(lambda v: ("value", v)),
    st.integers(-(2**63), 2**63 - 1).map(lambda v: ("value", v)),
    st.text(max_size=30).map(lambda v: ("value", v)),
    st.binary(max_size=30).map(lambda v: ("value", v)),
    st.none().map(lambda v: ("value", v)),
)
OWNERS = st.one_of(st.just(OTHER), st.text(max_size=30), st.binary(max_size=10), st.integers(-(2**63), 2**63 - 1),
                   st.none())


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(expires=EXPIRES, owner=OWNERS)
def test_no_claims_row_blocks_past_one_lease_and_a_corrupt_one_is_one_line(tmp_path: Path, expires: tuple,
                                                                           owner: object) -> None:
    path = tmp_path / "claims.sqlite"
    if not path.exists():
        Store(path).close()
        _untyped_claims(path)
    kind, raw = expires
    with Store(path) as store:
        store.conn.execute("DELETE FROM claims")
        value = time.time() + raw if kind == "offset" else raw
        store.conn.execute("INSERT INTO claims VALUES (?, ?, ?, ?, ?)", (KEY, *PAIR, owner, value))
        stored = store.conn.execute("SELECT expires FROM claims").fetchone()[0]  # NaN is stored as NULL
        claims = Claims(path)
        now = time.time()
        valid = isinstance(owner, str) and isinstance(stored, (int, float))
        if not valid:
            with pytest.raises(BadInputError) as err:
                store.claim(claims, KEY, [PAIR])
            _one_line(err.value, str(path), "claims row")
            return
        if abs(stored - now) < 5 or abs(stored - now - HORIZON) < 5:
            assume(False)  # too close to an edge for the clock to settle which side it is on
        mine, theirs = store.claim(claims, KEY, [PAIR])
        held = owner == OTHER and now < stored <= now + HORIZON
        if not now < stored <= now + HORIZON:
            assert (mine, theirs) == ([PAIR], [])  # lapsed, or further ahead than a lease can be: free
        elif held:
            assert (mine, theirs) == ([], [PAIR])
        holder = store.conn.execute("SELECT owner, expires FROM claims").fetchone()
        if mine:
            assert holder[0] == claims.owner and holder[1] <= time.time() + LEASE_SECONDS


def test_a_claim_far_in_the_future_from_a_skewed_clock_lapses_and_a_near_one_is_honoured(tmp_path: Path) -> None:
    with Store(tmp_path / "r.sqlite") as store:
        row = "INSERT OR REPLACE INTO claims VALUES (?, ?, ?, ?, ?)"
        store.conn.execute(row, (KEY, *PAIR, OTHER, time.time() + LEASE_SECONDS))  # an ordinary fresh lease
        assert store.claim(Claims(store.path), KEY, [PAIR]) == ([], [PAIR])
        store.conn.execute(row, (KEY, *PAIR, OTHER, time.time() + HORIZON + 60))
        assert store.claim(Claims(store.path), KEY, [PAIR]) == ([PAIR], [])


def test_text_expires_in_the_real_claims_table_is_one_line_naming_the_file(tmp_path: Path) -> None:
    path = tmp_path / "r.sqlite"
    with Store(path) as store:
        store.conn.execute("INSERT INTO claims VALUES (?, ?, ?, ?, ?)", (KEY, *PAIR, OTHER, "tomorrow"))
        with pytest.raises(BadInputError) as err:
            store.claim(Claims(path), KEY, [PAIR])
    _one_line(err.value, f"--db {path}", "'tomorrow'", "DELETE FROM claims")


@pytest.mark.parametrize("table", [
    "CREATE TABLE claims (a, b)",
    "CREATE TABLE claims (config, task, seed, owner, expires)",  # no key: rows would be duplicated, not replaced
    "CREATE TABLE claims (config, task, seed, expires, owner, PRIMARY KEY (config, task, seed))",
])
def test_a_foreign_claims_table_is_one_line_before_any_episode(tmp_path: Path, table: str) -> None:
    """In process for each table; through the CLI for the first."""
    db = tmp_path / "r.sqlite"
    Store(db).close()
    with sqlite3.connect(db) as conn:
        conn.execute("DROP TABLE claims")
        conn.execute(table)
    with pytest.raises(BadInputError) as err:
        Store(db)
    _one_line(err.value, f"--db {db}", "foreign claims table")
    if table != "CREATE TABLE claims (a, b)":
        return
    proc = run_cli(*RUN, "--db", str(db))
    assert_one_line_error(proc, "error:", f"--db {db}", "foreign claims table", "DROP TABLE claims")


# --- busy stores --------------------------------------------------------------------------------------------------

HOLD = """
import sqlite3, sys, time
conn = sqlite3.connect(sys.argv[1], isolation_level=None)
conn.execute("BEGIN IMMEDIATE")
print("locked", flush=True)
time.sleep(float(sys.argv[2]))
conn.execute("ROLLBACK")
"""

WAIT_AND_HOLD = """
import sqlite3, sys, time
db, hold = sys.argv[1], float(sys.argv[2])
while True:  # until the run has claimed its episode (and not yet written it)
    try:
        conn = sqlite3.connect(f"file:{db}?mode=rw", uri=True, timeout=0.1, isolation_level=None)  # never creates it
        if conn.execute("SELECT count(*) FROM claims WHERE owner NOT LIKE 'another-host/%'").fetchone()[0]:
            break
        conn.close()
    except sqlite3.OperationalError:
        pass
    time.sleep(0.02)
conn.execute("BEGIN IMMEDIATE")
print("locked", time.time(), flush=True)
time.sleep(hold)
conn.execute("ROLLBACK")
print("released", time.time(), flush=True)
"""


def _hold(db: Path, seconds: float) -> subprocess.Popen:
    """A second process holding the store's write lock for ``seconds``, returned once it holds it."""
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(db), str(seconds)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "locked"
    return proc


def _count(db: Path) -> int:
    with sqlite3.connect(db) as conn:
        return conn.execute("SELECT count(*) FROM episodes").fetchone()[0]


def test_an_episode_finished_while_the_store_is_locked_is_written_when_the_lock_frees(tmp_path: Path,
                                                                                       monkeypatch) -> None:
    monkeypatch.setenv("BADWAM_BUSY_SECONDS", "60")
    db = tmp_path / "r.sqlite"
    with Store(db) as store:
        holder = _hold(db, 2.0)
        start = time.monotonic()
        store.write_episode(KEY, _episode(seed=0))
        waited = time.monotonic() - start
        holder.wait()
    assert waited > 1.0  # it waited for the lock (sqlite's own timeout was 30 s before, the run's wait now 60 s)
    assert _count(db) == 1


def test_a_lock_held_past_the_wait_stops_with_one_line_and_drops_nothing_stored(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("BADWAM_BUSY_SECONDS", "0.5")
    db = tmp_path / "r.sqlite"
    with Store(db) as store:
        store.write_episode(KEY, _episode(seed=0))
        holder = _hold(db, 60)
        try:
            with pytest.raises(BadInputError) as err:
                store.write_episode(KEY, _episode(seed=1))
            with pytest.raises(BadInputError):
                store.claim(Claims(db), KEY, [PAIR])
        finally:
            holder.kill()
            holder.wait()
        _one_line(err.value, f"--db {db}", "0.5 s", "reach-v3 seed 1", "recomputes", "BADWAM_BUSY_SECONDS")
        store.write_episode(KEY, _episode(seed=1))  # the lock is gone: the same write goes through
    assert _count(db) == 2


def test_a_run_whose_store_stays_locked_stops_with_one_line_and_its_rerun_recomputes_the_episode(tmp_path: Path) -> None:
    db = tmp_path / "r.sqlite"
    holder = subprocess.Popen([sys.executable, "-c", WAIT_AND_HOLD, str(db), "120"], stdout=subprocess.PIPE, text=True)
    try:
        proc = run_cli(*RUN, "--db", str(db), env={"BADWAM_BUSY_SECONDS": "1"})
        _stopped_in_one_line(proc, f"--db {db}", "locked", "reach-v3 seed", "rerun of the same command recomputes")
    finally:
        holder.kill()
        holder.wait()
    assert _count(db) == 0
    with sqlite3.connect(db) as conn:  # a forged lease far in the future on that episode cannot block the rerun
        conn.execute("UPDATE claims SET owner = ?, expires = ?", (OTHER, time.time() + 1e9))
        assert conn.execute("SELECT count(*) FROM claims").fetchone()[0] == 1
    rerun = run_cli(*RUN, "--db", str(db))
    assert rerun.returncode == 0, rerun.stderr
    assert "1 episodes run, 0 already" in rerun.stderr
    assert _count(db) == 1


def test_a_run_whose_store_is_locked_for_longer_than_sqlites_timeout_writes_its_episode_when_it_frees(
        tmp_path: Path) -> None:
    db = tmp_path / "r.sqlite"
    holder = subprocess.Popen([sys.executable, "-c", WAIT_AND_HOLD, str(db), "8"], stdout=subprocess.PIPE, text=True)
    proc = run_cli(*RUN, "--db", str(db), env={"BADWAM_BUSY_SECONDS": "120"})
    out, _ = holder.communicate(timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr and "1 episodes run" in proc.stderr
    assert [line.split()[0] for line in out.splitlines()] == ["locked", "released"]
    assert _count(db) == 1


@pytest.mark.parametrize("value", ["abc", "0", "-5", "nan", "inf", "1e10"])
def test_a_bad_busy_wait_is_one_line(tmp_path: Path, monkeypatch, value: str) -> None:
    """In process for each value; through the CLI for the first."""
    db = tmp_path / "r.sqlite"
    Store(db).close()
    monkeypatch.setenv("BADWAM_BUSY_SECONDS", value)
    with pytest.raises(BadInputError) as err:
        Store(db)
    _one_line(err.value, "BADWAM_BUSY_SECONDS", "0.1 to 86400", repr(value))
    if value == "abc":
        assert_one_line_error(run_cli("report", "--db", str(db)), "error:", "BADWAM_BUSY_SECONDS", repr(value))


# --- outputs ------------------------------------------------------------------------------------------------------

def _fifo(path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    os.mkfifo(path)
    return path


def _intact(fifo: Path) -> None:
    """The FIFO is still a FIFO and nothing was left beside it."""
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)
    assert sorted(p.name for p in fifo.parent.iterdir()) == [fifo.name], list(fifo.parent.iterdir())


def _store(tmp_path: Path) -> Path:
    db = tmp_path / "store" / "r.sqlite"
    db.parent.mkdir()
    Store(db).close()
    return db


CLI_OUTPUTS = {
    "report --roc": (lambda t, f: ("report", "--db", str(_store(t)), "--roc", str(f)), "roc.json"),
    "submit --out": (lambda t, f: ("submit", "--name", "blur", "--db", str(_store(t)), "--out", str(f)), "blur.json"),
    "universal --out": (lambda t, f: ("universal", "--model", "joint", "--tasks", "reach-v3", "--out", str(f)),
                        "delta.safetensors"),
    "train --out": (lambda t, f: ("train", "--variant", "joint", "--tasks", "reach-v3", "--out", str(f)),
                    "m.safetensors"),
    "train --out (its card)": (lambda t, f: ("train", "--variant", "joint", "--tasks", "reach-v3", "--out",
                                             str(f.with_suffix(".safetensors"))), "m.json"),
    "train --out (its state)": (lambda t, f: ("train", "--variant", "joint", "--tasks", "reach-v3", "--out",
                                              str(f.parent / "m.safetensors")), "m.train-state.safetensors"),
    "train-purifier --out": (lambda t, f: ("train-purifier", "--tasks", "reach-v3", "--out", str(f)),
                             "p.safetensors"),
    "replay --out": (lambda t, f: ("replay", "--task", "reach-v3", "--attack", "none", "--out", str(f)), "e.mp4"),
    "leaderboard --out": (lambda t, f: ("leaderboard", "--out", str(f.parent)), "index.html"),
    "figures --out": (lambda t, f: ("figures", "--db", str(_store(t)), "--out", str(f.parent)), "roc.png"),
}


@pytest.mark.parametrize("name", list(CLI_OUTPUTS))
def test_every_cli_output_refuses_a_fifo_in_one_line_and_leaves_it(tmp_path: Path, name: str) -> None:
    args, filename = CLI_OUTPUTS[name]
    fifo = _fifo(tmp_path / "out" / filename)
    proc = run_cli(*args(tmp_path, fifo), cwd=tmp_path)
    assert_one_line_error(proc, "error:", str(fifo), "is a FIFO", "refusing to replace it")
    _intact(fifo)


def test_report_roc_refuses_a_device_node_and_a_folder_and_replaces_a_symlink_not_its_target(tmp_path: Path) -> None:
    db = _store(tmp_path)
    assert_one_line_error(run_cli("report", "--db", str(db), "--roc", os.devnull), "error:", os.devnull,
                          "character device")
    assert_one_line_error(run_cli("report", "--db", str(db), "--roc", str(tmp_path)), "error:", str(tmp_path), "folder")
    target = tmp_path / "target.json"
    target.write_text("kept\n")
    link = tmp_path / "link.json"
    link.symlink_to(target)
    proc = run_cli("report", "--db", str(db), "--roc", str(link))
    assert proc.returncode == 0, proc.stderr
    assert target.read_text() == "kept\n" and not link.is_symlink()
    json.loads(link.read_text())  # the ROC points, written as a file in the link's place


def test_a_fifo_as_the_store_is_one_line_not_a_hang(tmp_path: Path) -> None:
    fifo = _fifo(tmp_path / "s" / "r.sqlite")
    assert_one_line_error(run_cli("report", "--db", str(fifo), timeout=60), "error:", str(fifo), "not a regular file")
    with pytest.raises(BadInputError) as err:
        Store(fifo)
    _one_line(err.value, str(fifo), "not a regular file")
    _intact(fifo)


def _library_writers(tmp_path: Path) -> dict:
    """Each library function that writes a CLI output, given its target."""
    from badwam_bench.sim.demos import Demo, write_demos
    from badwam_bench.results.figures import make_figures
    from badwam_bench.leaderboard import write_atomic
    from badwam_bench.purifier import Purifier, save_purifier
    from badwam_bench.training.state import save_state
    from badwam_bench.training.universal import save_delta

    layer = torch.nn.Linear(2, 2)
    demo = Demo(np.zeros((1, 2, 4, 4, 3), np.uint8), *(np.zeros((2, n), np.float32) for n in (4, 6, 4)))

    def figures(path: Path) -> None:
        with Store(_store(tmp_path), readonly=True) as store:
            make_figures(store, path.parent)

    return {
        "roc.png": figures,
        "board.json": lambda p: write_atomic(p, "{}\n"),
        "delta.safetensors": lambda p: save_delta(p, {"shared": torch.zeros(3)}, {}),
        "reach-v3.npz": lambda p: write_demos(p, [demo], "reach-v3"),
        "state.safetensors": lambda p: save_state(p, layer, torch.optim.SGD(layer.parameters(), 0.1),
                                                  torch.Generator(), None, {}),
        "p.safetensors": lambda p: save_purifier(Purifier(), p, {}),
        "p.json": lambda p: save_purifier(Purifier(), p.with_suffix(".safetensors"), {}),
    }


@pytest.mark.parametrize("filename", ["roc.png", "board.json", "delta.safetensors", "reach-v3.npz", "state.safetensors",
                                      "p.safetensors", "p.json"])
def test_every_library_writer_refuses_a_fifo_before_writing_anything(tmp_path: Path, filename: str) -> None:
    fifo = _fifo(tmp_path / "out" / filename)
    with pytest.raises(BadInputError) as err:
        _library_writers(tmp_path)[filename](fifo)
    _one_line(err.value, str(fifo), "is a FIFO")
    _intact(fifo)
