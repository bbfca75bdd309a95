"""Crash safety: SIGKILL mid-episode and mid-write, SIGINT, and Ray vs local executors give the same tables."""

import os
import signal
import sqlite3
import time

import pytest

from tests.conftest import run_cli, run_cli_killed_after

ARGS = ("run", "--model", "joint", "--tasks", "reach-v3", "--episodes", "4", "--attack", "none,spsa",
        "--budget", "2", "--detectors", "imagination-monitor", "--workers", "1", "--batch-size", "1", "--max-steps", "16")
EPISODES = 8
"""2 configurations x 4 episodes, of one task: one-episode jobs then reuse one simulator and renderer."""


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


KILL_INSIDE_WRITE = """
import os, signal, sqlite3
WRITE = {write}
from badwam_bench.results.store import Store

opened, writes = Store.__init__, [0]


def kill_inside_the_nth_write(statement):
    # the last statement of an episode's write transaction, before its commit
    if statement.startswith("DELETE FROM claims WHERE config"):
        writes[0] += 1
        if writes[0] == WRITE:
            os.kill(os.getpid(), signal.SIGKILL)


def open_traced(self, *args, **kwargs):
    opened(self, *args, **kwargs)
    self.conn.set_trace_callback(kill_inside_the_nth_write)


Store.__init__ = open_traced
"""


@pytest.mark.parametrize("write", [1, 4, EPISODES])
def test_sigkill_inside_a_database_write_loses_only_that_episode(tmp_path, reference, write):
    """SIGKILL at the last statement of the N-th episode's write transaction, injected from outside the store."""
    db = tmp_path / "killed.sqlite"
    killed = run_cli(*ARGS, "--db", str(db), preamble=KILL_INSIDE_WRITE.replace("{write}", str(write)))
    assert killed.returncode == -signal.SIGKILL
    (episodes, distinct), replans, scores = _counts(db)
    assert episodes == distinct == write - 1  # the write in flight was rolled back whole
    assert replans == scores  # one score per replan of every stored episode, none of the lost one
    resumed = run_cli(*ARGS, "--db", str(db))
    assert resumed.returncode == 0, resumed.stderr
    assert f"{EPISODES - (write - 1)} episodes run, {write - 1} already" in resumed.stderr
    assert resumed.stdout == reference
    assert _counts(db)[0] == (EPISODES, EPISODES)


@pytest.mark.parametrize("workers", [1, 2])
def test_ctrl_c_stops_cleanly_and_says_how_to_resume(tmp_path, workers):
    db = tmp_path / "interrupted.sqlite"
    proc = run_cli_killed_after("badwam_bench.results.store:Store.write_episode", 1, *ARGS, "--workers", str(workers), "--db",
                                str(db), sig="SIGINT")  # Ctrl-C right after the first episode is stored
    err = proc.stderr
    assert proc.returncode == 130
    assert "Traceback" not in err
    # the last line: a process pool is shut down too, so multiprocessing has no leaked semaphore to warn about after it
    assert "interrupted: finished episodes are saved; rerun the same command to resume" in err.splitlines()[-1]


def test_ray_and_local_executors_give_identical_tables(tmp_path):
    """Two configurations' jobs on a local Ray instance and on the process pool (the executor's bad values are in
    test_bad_input.py)."""
    pytest.importorskip("ray")
    args = ("run", "--model", "joint", "--tasks", "reach-v3", "--episodes", "1", "--attack", "none,spsa",
            "--budget", "2", "--detectors", "aug-consistency", "--workers", "2", "--batch-size", "1", "--max-steps", "32")
    local = run_cli(*args, "--db", str(tmp_path / "local.sqlite"))
    ray = run_cli(*args, "--executor", "ray", "--db", str(tmp_path / "ray.sqlite"))
    assert local.returncode == 0 and ray.returncode == 0, ray.stderr
    assert "| joint | none | spsa (budget=2) | non-adaptive | aug-consistency |" in ray.stdout
    assert ray.stdout == local.stdout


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
    from badwam_bench.running.execution import execute
    from badwam_bench.models import load_wam
    from badwam_bench.running.configs import RunConfig
    from badwam_bench.results.store import Store

    def loader(name):
        return SwallowsCtrlC(load_wam(name))

    db = tmp_path / "swallowed.sqlite"
    with Store(db) as store, pytest.raises(KeyboardInterrupt):
        execute([RunConfig(model="joint")], "reach-v3", 3, workers=1, store=store, progress=False, loader=loader,
                batch_size=1)
    assert _counts(db)[0] == (1, 1)  # the episode the interrupt hit finished and was stored; no other ran
