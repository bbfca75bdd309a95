"""The tests' command server (``tests/cli_zygote.py``) runs a command exactly as a fresh interpreter does."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from tests.conftest import run_cli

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


def test_only_a_command_that_changes_runtime_variables_is_forked() -> None:
    """``PYTHONPATH``, ``MUJOCO_GL`` and the like are read when an interpreter starts or imports: a command that sets
    them gets a new interpreter (``tests/test_plugins.py`` lists plugins found only on such a ``PYTHONPATH``)."""
    import os

    from tests.conftest import CommandServer

    server = CommandServer()
    try:
        assert server.serves({**os.environ, "BADWAM_CACHE": "/elsewhere", "BADWAM_DEBUG": "1"}, ())
        assert not server.serves({**os.environ, "PYTHONPATH": "/plugins"}, ())
        assert not server.serves({**os.environ, "MUJOCO_GL": "osmesa"}, ())
        assert not server.serves(dict(os.environ), ("torch",))
    finally:
        server.proc.stdin.close()
        server.proc.wait(timeout=60)
