"""Crash safety: SIGKILL mid-episode and mid-write, SIGINT, and Ray vs local executors give the same tables."""

import os
import signal
import sqlite3
import subprocess
import sys
import time

import pytest

from tests.conftest import assert_one_line_error, run_cli

ARGS = ("run", "--model", "joint", "--tasks", "reach-v3,push-v3", "--episodes", "3", "--attack", "none,spsa",
        "--budget", "2", "--detectors", "imagination-monitor", "--workers", "1", "--batch-size", "1")


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    proc = run_cli(*ARGS, "--db", str(tmp_path_factory.mktemp("ref") / "ref.sqlite"))
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def _counts(db):
    conn = sqlite3.connect(db)
    try:
        return (conn.execute("SELECT count(*), count(DISTINCT config || task || seed) FROM episodes").fetchone(),
                conn.execute("SELECT count(*) FROM replans").fetchone()[0],
                conn.execute("SELECT count(*) FROM detector_scores").fetchone()[0])
    finally:
        conn.close()


@pytest.mark.parametrize("write", [1, 4, 11])
def test_sigkill_inside_a_database_write_loses_only_that_episode(tmp_path, reference, write):
    db = tmp_path / "killed.sqlite"
    killed = run_cli(*ARGS, "--db", str(db), env={"BADWAM_KILL_DURING_WRITE": str(write)})
    assert killed.returncode == -signal.SIGKILL
    (episodes, distinct), replans, scores = _counts(db)
    assert episodes == distinct == write - 1  # the write in flight was rolled back whole
    assert replans == scores  # one score per replan of every stored episode, none of the lost one
    resumed = run_cli(*ARGS, "--db", str(db))
    assert resumed.returncode == 0, resumed.stderr
    assert f"{12 - (write - 1)} episodes run, {write - 1} already" in resumed.stderr
    assert resumed.stdout == reference
    assert _counts(db)[0] == (12, 12)


def _start(db, workers=1):
    args = [*ARGS, "--workers", str(workers), "--db", str(db)]  # the last --workers given wins
    return subprocess.Popen([sys.executable, "-c", "from badwam_bench.cli import main; main()", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for_episodes(db, n, proc):
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        try:
            conn = sqlite3.connect(db, timeout=1)
            stored = conn.execute("SELECT count(*) FROM episodes").fetchone()[0]
            conn.close()
            if stored >= n:
                return stored
        except sqlite3.OperationalError:
            pass
        time.sleep(0.2)
    raise AssertionError("the run stored no episode in time")


def test_sigkill_during_an_episode_then_resume(tmp_path, reference):
    db = tmp_path / "killed.sqlite"
    proc = _start(db)
    _wait_for_episodes(db, 2, proc)
    time.sleep(0.5)  # well inside the next episode
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    (stored, distinct), _, _ = _counts(db)
    assert 2 <= stored == distinct < 12
    resumed = run_cli(*ARGS, "--db", str(db))
    assert resumed.stdout == reference and _counts(db)[0] == (12, 12)


@pytest.mark.parametrize("workers", [1, 2])
def test_ctrl_c_stops_cleanly_and_says_how_to_resume(tmp_path, workers):
    db = tmp_path / "interrupted.sqlite"
    proc = _start(db, workers)
    _wait_for_episodes(db, 1, proc)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130
    assert "Traceback" not in err
    # the last line: a process pool is shut down too, so multiprocessing has no leaked semaphore to warn about after it
    assert "interrupted: finished episodes are saved; rerun the same command to resume" in err.splitlines()[-1]


def test_ray_and_local_executors_give_identical_tables(tmp_path):
    pytest.importorskip("ray")
    args = ("run", "--model", "joint", "--tasks", "reach-v3,push-v3", "--episodes", "1", "--attack", "none,spsa,square",
            "--budget", "2", "--detectors", "aug-consistency", "--workers", "2", "--batch-size", "2")
    local = run_cli(*args, "--db", str(tmp_path / "local.sqlite"))
    ray = run_cli(*args, "--executor", "ray", "--db", str(tmp_path / "ray.sqlite"))
    assert local.returncode == 0 and ray.returncode == 0, ray.stderr
    assert "| joint | none | spsa (budget=2) | non-adaptive | aug-consistency |" in ray.stdout
    assert ray.stdout == local.stdout
    assert_one_line_error(run_cli(*args, "--address", "auto", "--db", str(tmp_path / "x.sqlite")),
                          "--address auto needs --executor ray")
    assert_one_line_error(run_cli(*args, "--executor", "dask", "--db", str(tmp_path / "x.sqlite")),
                          "unknown executor 'dask'; valid: local, ray")


class SwallowsCtrlC:
    """The shipped joint WAM, except that its third query gets Ctrl-C inside code that swallows it,
    as a C callback or a destructor (a renderer's, PyOpenGL's) does."""

    def __init__(self, wam):
        self.wam, self.calls = wam, 0

    def __getattr__(self, name):
        return getattr(self.wam, name)

    def predict(self, *args):
        self.calls += 1
        if self.calls == 3:
            try:
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(1)
            except KeyboardInterrupt:
                pass
        return self.wam.predict(*args)


def test_a_swallowed_ctrl_c_still_stops_the_run_after_the_job_it_hit(tmp_path):
    from badwam_bench.execution import execute
    from badwam_bench.models import load_wam
    from badwam_bench.configs import RunConfig
    from badwam_bench.store import Store

    def loader(name):
        return SwallowsCtrlC(load_wam(name))

    db = tmp_path / "swallowed.sqlite"
    with Store(db) as store, pytest.raises(KeyboardInterrupt):
        execute([RunConfig(model="joint")], "reach-v3", 3, workers=1, store=store, progress=False, loader=loader,
                batch_size=1)
    assert _counts(db)[0] == (1, 1)  # the episode the interrupt hit finished and was stored; no other ran
