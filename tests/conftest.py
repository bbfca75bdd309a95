"""Shared helpers: run the real CLI in a subprocess and check its error contract."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from badwam_bench.cli import main

if os.environ.get("PYTEST_XDIST_WORKER"):
    # One core per xdist worker: torch's OpenMP threads spin-wait when two workers share the cores (an
    # in-process episode ran 12x slower). Set before torch is imported; the CLI subprocesses inherit it.
    os.environ["OMP_NUM_THREADS"] = "1"
    # Each xdist worker already has a core: CLI runs execute episodes in their own process unless a test asks
    # for a pool with --workers (spawning pool workers per command cost more than the episodes they ran).
    os.environ["BADWAM_WORKERS"] = "1"
    import torch

    torch.set_num_threads(1)


def run_cli(*args: str, cwd: Path | None = None, env: dict | None = None, timeout: int = 600) -> subprocess.CompletedProcess:
    """Run ``badwam-bench ARGS`` as a user would (through the installed console script's module)."""
    full_env = {**os.environ, **(env or {})}
    return subprocess.run(
        [sys.executable, "-c", "from badwam_bench.cli import main; main()", *args],
        capture_output=True, text=True, cwd=cwd, env=full_env, timeout=timeout,
    )


def assert_one_line_error(proc: subprocess.CompletedProcess, *needles: str) -> None:
    """Non-zero exit, a single-line message on stderr naming the problem, no traceback."""
    assert proc.returncode != 0, proc.stdout
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, proc.stderr
    assert "Traceback" not in proc.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]


def assert_stopped_with_one_line(proc: subprocess.CompletedProcess, *needles: str) -> None:
    """A command that stopped after running episodes: non-zero exit, no traceback, progress lines allowed before it,
    and its last line the one error line naming the problem."""
    assert proc.returncode != 0, proc.stdout
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert lines and lines[-1].startswith("error: "), proc.stderr
    assert sum(line.startswith("error: ") for line in lines) == 1, proc.stderr
    for needle in needles:
        assert needle in lines[-1], lines[-1]


def run_main(args: list[str], capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch) -> tuple[int, str]:
    """``badwam-bench ARGS`` through the console script's entry point, in this process: (exit code, stderr)."""
    monkeypatch.setattr(sys, "argv", ["badwam-bench", *args])
    capsys.readouterr()
    try:
        main()
        code = 0
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    return code, capsys.readouterr().err


@pytest.fixture
def cache(tmp_path: Path) -> Path:
    return tmp_path / "cache"
