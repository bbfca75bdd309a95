"""Shared helpers: run the real CLI in a subprocess and check its error contract."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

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


@pytest.fixture
def cache(tmp_path: Path) -> Path:
    return tmp_path / "cache"
