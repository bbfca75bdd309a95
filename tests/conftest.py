"""Shared helpers: run the real CLI in a subprocess and check its error contract."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from badwam_bench.cli.commands import main

if os.environ.get("PYTEST_XDIST_WORKER"):
    # One core per xdist worker: torch's OpenMP threads spin-wait when two workers share the cores (an
    # in-process episode ran 12x slower). Set before torch is imported; the CLI subprocesses inherit it.
    os.environ["OMP_NUM_THREADS"] = "1"
    # Each xdist worker already has a core: CLI runs execute episodes in their own process unless a test asks
    # for a pool with --workers (spawning pool workers per command cost more than the episodes they ran).
    os.environ["BADWAM_WORKERS"] = "1"
    import torch

    torch.set_num_threads(1)


BLOCKED_IMPORTS = ("torch", "mujoco", "metaworld", "gymnasium", "cv2")
"""What a machine that only reads boards may lack: the models' and the simulator's libraries."""
_BLOCK = ("import sys\n"
          "class Blocked:\n"
          "    def find_spec(self, name, path=None, target=None):\n"
          "        if name.split('.')[0] in {blocked!r}:\n"
          "            raise ImportError(f'{{name}} is blocked by the test')\n"
          "sys.meta_path.insert(0, Blocked())\n")


def run_cli(*args: str, cwd: Path | None = None, env: dict | None = None, timeout: int = 600,
            blocked: tuple[str, ...] = ()) -> subprocess.CompletedProcess:
    """Run ``badwam-bench ARGS`` as a user would (through the installed console script's module); ``blocked``
    modules cannot be imported, as on a machine without them."""
    full_env = {**os.environ, **(env or {})}
    block = _BLOCK.format(blocked=tuple(blocked)) if blocked else ""
    return subprocess.run(
        [sys.executable, "-c", block + "from badwam_bench.cli.commands import main; main()", *args],
        capture_output=True, text=True, cwd=cwd, env=full_env, timeout=timeout,
    )


def killed_after(target: str, calls: int, sig: str = "SIGKILL") -> str:
    """A ``python -c`` preamble: the process sends itself ``sig`` right after the ``calls``-th return of ``target``
    (``module:function`` or ``module:Class.method``). A kill or Ctrl-C test then stops a run at a known point of its
    work, with no sleep and no race against the run finishing first."""
    module, attr = target.split(":")
    return (f"import importlib, os, signal\n"
            f"_owner = importlib.import_module({module!r})\n"
            f"*_parents, _name = {attr!r}.split('.')\n"
            f"for _p in _parents:\n    _owner = getattr(_owner, _p)\n"
            f"_real, _calls = getattr(_owner, _name), [0]\n"
            f"def _killing(*args, **kwargs):\n"
            f"    out = _real(*args, **kwargs)\n"
            f"    _calls[0] += 1\n"
            f"    if _calls[0] == {calls}:\n"
            f"        os.kill(os.getpid(), signal.{sig})\n"
            f"    return out\n"
            f"setattr(_owner, _name, _killing)\n")


def run_cli_killed_after(target: str, calls: int, *args: str, sig: str = "SIGKILL",
                         timeout: int = 600) -> subprocess.CompletedProcess:
    """``badwam-bench ARGS``, sent ``sig`` right after the ``calls``-th return of ``target`` (``killed_after``)."""
    preamble = killed_after(target, calls, sig)
    return subprocess.run([sys.executable, "-c", preamble + "from badwam_bench.cli.commands import main; main()", *args],
                          capture_output=True, text=True, timeout=timeout)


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
