"""The tests' command server (``tests/cli_zygote.py``) runs a command exactly as a fresh interpreter does."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import run_cli

ROOT = Path(__file__).resolve().parents[1]

COMMANDS = {
    "bad input": ["run", "--model", "joint", "--attack", "nope", "--tasks", "reach-v3", "--episodes", "1"],
    "a short run": ["run", "--model", "joint", "--attack", "none,square", "--budget", "2", "--detectors", "none",
                    "--tasks", "reach-v3", "--episodes", "1", "--max-steps", "8"],
    "a listing": ["list"],
}


@pytest.mark.parametrize("name", COMMANDS)
def test_a_forked_command_matches_a_fresh_interpreter(name: str, tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    args = COMMANDS[name] + (["--db", "{db}"] if name == "a short run" else [])
    forked = run_cli(*[a.format(db=tmp_path / "forked.sqlite") for a in args], cwd=tmp_path)
    monkeypatch.setenv("BADWAM_TEST_FRESH_INTERPRETERS", "1")
    fresh = run_cli(*[a.format(db=tmp_path / "fresh.sqlite") for a in args], cwd=tmp_path)
    assert forked.returncode == fresh.returncode
    assert forked.stdout.replace("forked.sqlite", "X") == fresh.stdout.replace("fresh.sqlite", "X")
    assert _without_progress(forked.stderr, "forked.sqlite") == _without_progress(fresh.stderr, "fresh.sqlite")


def _without_progress(stderr: str, db: str) -> list[str]:
    """Stderr's lines without the progress bars and the peak-memory line (their times and sizes vary run to run)."""
    return [line for line in re.split(r"[\r\n]", stderr.replace(db, "X")) if line and "/ep]" not in line
            and "ep/s]" not in line and not line.startswith("peak memory")]


def test_a_plugin_folder_on_pythonpath_is_found_by_a_forked_command_as_by_a_fresh_one(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A fork puts PYTHONPATH's added folders where an interpreter start would: the plugin installed there is listed
    with its distribution and version, and a run through it stores the same episode."""
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation", "--target",
                    str(site), str(ROOT / "tests" / "plugins" / "versioned")], check=True, capture_output=True)
    env = {"PYTHONPATH": str(site)}
    args = ["run", "--defense", "versioned", "--attack", "none", "--detectors", "none", "--tasks", "reach-v3",
            "--episodes", "1", "--max-steps", "8", "--db"]
    forked = [run_cli("list", env=env), run_cli(*args, str(tmp_path / "forked.sqlite"), env=env, cwd=tmp_path)]
    monkeypatch.setenv("BADWAM_TEST_FRESH_INTERPRETERS", "1")
    fresh = [run_cli("list", env=env), run_cli(*args, str(tmp_path / "fresh.sqlite"), env=env, cwd=tmp_path)]
    assert "badwam-versioned" in forked[0].stdout and forked[0].stdout == fresh[0].stdout
    assert forked[1].returncode == fresh[1].returncode == 0, forked[1].stderr + fresh[1].stderr
    assert forked[1].stdout.replace("forked.sqlite", "X") == fresh[1].stdout.replace("fresh.sqlite", "X")


def test_a_forked_command_runs_its_preamble_first_as_a_fresh_interpreter_does(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``run_cli_killed_after`` patches the store before the command runs: killed right after its first stored episode,
    a forked and a fresh command both die by SIGKILL with exactly that episode stored."""
    import signal
    import sqlite3

    from tests.conftest import run_cli_killed_after

    args = ["run", "--model", "joint", "--attack", "none", "--detectors", "none", "--tasks", "reach-v3", "--episodes", "2",
            "--max-steps", "8", "--batch-size", "1", "--db"]
    results = []
    for fresh in (False, True):
        if fresh:
            monkeypatch.setenv("BADWAM_TEST_FRESH_INTERPRETERS", "1")
        db = tmp_path / f"killed-{fresh}.sqlite"
        proc = run_cli_killed_after("badwam_bench.results.store:Store.write_episode", 1, *args, str(db))
        with sqlite3.connect(db) as con:
            results.append((proc.returncode, con.execute("SELECT count(*) FROM episodes").fetchone()[0]))
    assert results == [(-signal.SIGKILL, 1)] * 2


def test_only_a_command_that_changes_runtime_variables_or_adds_plugin_folders_is_forked(tmp_path: Path) -> None:
    """``MUJOCO_GL``, blocked imports and the like act when an interpreter starts or imports: a command that sets them
    gets a new interpreter. So does a PYTHONPATH folder holding a module the server has already imported."""
    import os

    from tests.conftest import CommandServer

    (tmp_path / "plugins").mkdir()
    (tmp_path / "plugins" / "my_defense.py").write_text("")
    (tmp_path / "shadowing").mkdir()
    (tmp_path / "shadowing" / "torch").mkdir()
    server = CommandServer()
    try:
        assert server.serves({**os.environ, "BADWAM_CACHE": "/elsewhere", "BADWAM_DEBUG": "1"}, ())
        # pytest names the running test in PYTEST_CURRENT_TEST, so a server started in one test serves the next ones
        assert server.serves({**os.environ, "PYTEST_CURRENT_TEST": "tests/test_next.py::test_next (call)"}, ())
        assert server.serves({**os.environ, "PYTHONPATH": str(tmp_path / "plugins")}, ())
        assert not server.serves({**os.environ, "PYTHONPATH": str(tmp_path / "shadowing")}, ())
        assert not server.serves({**os.environ, "MUJOCO_GL": "osmesa"}, ())
        assert not server.serves(dict(os.environ), ("torch",))
    finally:
        server.close()


def test_a_change_to_the_workers_own_environment_gets_a_server_made_under_it(monkeypatch) -> None:
    """A variable set in this test process (by a library imported here, or a monkeypatch) restarts the command server
    under the new environment once, instead of sending every later command to a new interpreter."""
    from tests import conftest

    assert run_cli("list").returncode == 0
    first = conftest._SERVER[0]
    monkeypatch.setenv("BADWAM_TEST_SET_IN_PROCESS", "1")
    assert run_cli("list").returncode == 0
    second = conftest._SERVER[0]
    assert second is not first and second.env["BADWAM_TEST_SET_IN_PROCESS"] == "1" and first.proc.poll() is not None
    assert run_cli("list").returncode == 0 and conftest._SERVER[0] is second
