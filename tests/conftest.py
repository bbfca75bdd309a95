"""Shared helpers: run the real CLI in a subprocess and check its error contract."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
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


RUNTIME_ENV = frozenset({"BADWAM_CACHE", "BADWAM_DB", "BADWAM_DEBUG", "BADWAM_WORKERS", "BADWAM_BUSY_SECONDS",
                         "BADWAM_PLUGIN_TIMEOUT", "PYTEST_CURRENT_TEST"})
"""The variables the CLI reads only while a command runs (or, as pytest's ``PYTEST_CURRENT_TEST``, never; pytest
changes it for every test): a command that changes no other one (PYTHONPATH aside, see ``CommandServer.added_path``)
can be forked from the test worker's command server (``cli_zygote.py``), whose imports were made under the worker's
own environment. The forked command still gets every variable of its own environment."""


class CommandServer:
    """This test worker's ``cli_zygote.py``: one fresh forked process per command, imports paid once."""

    def __init__(self) -> None:
        import tempfile

        self.env = dict(os.environ)
        self.log = tempfile.TemporaryFile()  # the server's own stderr, quoted if it dies
        self.proc = subprocess.Popen([sys.executable, str(Path(__file__).with_name("cli_zygote.py"))],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self.log, env=self.env)
        self._pending = b""
        self.modules = set(self._reply(None)["modules"])

    def added_path(self, env: dict) -> list[str] | None:
        """The folders ``env``'s PYTHONPATH puts ahead of the server's, or None when a fork cannot add them as an
        interpreter start would: the server's own entries changed, or a folder holds a module the server imported."""
        new, old = (e.get("PYTHONPATH", "").split(os.pathsep) for e in (env, self.env))
        old = [p for p in old if p]
        if old and new[len(new) - len(old):] != old:
            return None
        added = [p for p in new[:len(new) - len(old)] if p]
        for folder in added:
            names = {n.split(".")[0] for n in (os.listdir(folder) if os.path.isdir(folder) else [])
                     if not n.endswith((".dist-info", ".egg-info")) and n not in ("__pycache__", "bin")}
            if names & self.modules:
                return None
        return added

    def serves(self, env: dict, blocked: tuple[str, ...]) -> bool:
        """Whether a command with ``env`` runs here as it would in a new interpreter."""
        changed = {k for k in env.keys() | self.env.keys() if env.get(k) != self.env.get(k)}
        path_ok = "PYTHONPATH" not in changed or self.added_path(env) is not None
        return not blocked and changed - {"PYTHONPATH"} <= RUNTIME_ENV and path_ok and self.proc.poll() is None

    def close(self) -> None:
        """Stop the server (it exits at the end of its input)."""
        if self.proc.poll() is None:
            self.proc.stdin.close()
            self.proc.wait(timeout=60)

    def _reply(self, timeout: float | None) -> dict | None:
        """The server's next JSON line, or None if none came within ``timeout`` seconds."""
        import json
        import select
        import time

        deadline = None if timeout is None else time.monotonic() + timeout
        while b"\n" not in self._pending:
            left = None if deadline is None else max(0.0, deadline - time.monotonic())
            if not select.select([self.proc.stdout], [], [], left)[0]:
                return None
            chunk = os.read(self.proc.stdout.fileno(), 65536)
            if not chunk:
                self.log.seek(0)
                raise RuntimeError(f"the test command server died (exit status {self.proc.wait()}): "
                                   f"{self.log.read().decode(errors='replace')[-2000:]}")
            self._pending += chunk
        line, self._pending = self._pending.split(b"\n", 1)
        return json.loads(line)

    def run(self, args: tuple[str, ...], cwd: Path | None, env: dict, timeout: float,
            preamble: str = "") -> subprocess.CompletedProcess:
        import json
        import signal
        import tempfile

        with tempfile.TemporaryDirectory() as folder:
            out, err = Path(folder, "stdout"), Path(folder, "stderr")
            request = {"args": list(args), "cwd": str(cwd or Path.cwd()), "env": env, "stdout": str(out),
                       "stderr": str(err), "added_path": self.added_path(env) or [], "preamble": preamble}
            self.proc.stdin.write((json.dumps(request) + "\n").encode())
            self.proc.stdin.flush()
            pid = self._reply(None)["pid"]
            done = self._reply(timeout)
            if done is None:
                os.kill(pid, signal.SIGKILL)
                self._reply(None)
                raise subprocess.TimeoutExpired(args, timeout, out.read_text(), err.read_text())
            return subprocess.CompletedProcess(args, done["status"], out.read_text(), err.read_text())


_SERVER: list[CommandServer] = []


def run_cli(*args: str, cwd: Path | None = None, env: dict | None = None, timeout: int = 600,
            blocked: tuple[str, ...] = (), preamble: str = "") -> subprocess.CompletedProcess:
    """Run ``badwam-bench ARGS`` as a user would, in a process of its own; ``blocked`` modules cannot be imported,
    as on a machine without them. A command that changes only ``RUNTIME_ENV``, or puts plugin folders ahead on
    PYTHONPATH, is forked from the worker's command server; any other (and every command under
    ``$BADWAM_TEST_FRESH_INTERPRETERS``) starts a new interpreter through the console script's module. ``preamble`` is
    Python run first, as ``python -c 'PREAMBLE...main()'`` would."""
    full_env = {**os.environ, **(env or {})}
    if not os.environ.get("BADWAM_TEST_FRESH_INTERPRETERS"):
        if not _SERVER or not _SERVER[0].serves(dict(os.environ), ()):
            # started on first use, and again once this worker's own environment has changed in a way a fork cannot
            # carry (a library imported in-process set a variable, or a test's monkeypatch did): a server made
            # under the worker's environment as it is now, as a new interpreter would be
            if _SERVER:
                _SERVER[0].close()
            _SERVER[:] = [CommandServer()]
        if _SERVER[0].serves(full_env, blocked):
            return _SERVER[0].run(args, cwd, full_env, timeout, preamble)
    block = _BLOCK.format(blocked=tuple(blocked)) if blocked else ""
    return subprocess.run(
        [sys.executable, "-c", block + preamble + "from badwam_bench.cli.commands import main; main()", *args],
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
    return run_cli(*args, timeout=timeout, preamble=killed_after(target, calls, sig))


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


def built_once(tmp_path_factory: pytest.TempPathFactory, name: str, build: Callable[[Path], None]) -> Path:
    """A file ``build`` writes once per test session, however many xdist workers ask for it: the first builds it under a
    lock in the workers' shared temporary folder, the others wait for it. Callers copy it before they change it."""
    from filelock import FileLock

    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # every worker's basetemp sits in one session folder
    path = root / name
    with FileLock(f"{path}.lock"):
        if not path.exists():
            partial = path.with_name(f"{name}.partial")
            partial.unlink(missing_ok=True)
            build(partial)
            partial.rename(path)
    return path


def action_only_smoke_store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A store filled by executing action-only's generated smoke command (protocol v3, reach-v3 x 1), shared by the
    leaderboard and protocol-run tests: read-only, copy it to add runs."""
    import shlex

    from badwam_bench.leaderboard.protocol import SUITES
    from badwam_bench.publishing.submit import default_command

    def build(db: Path) -> None:
        for line in default_command("model", "action-only", SUITES["smoke"]).split(" && "):
            proc = run_cli(*shlex.split(line)[1:], "--db", str(db))
            assert proc.returncode == 0, proc.stderr

    return built_once(tmp_path_factory, "action-only-smoke.sqlite", build)


def reach_demo_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A demo cache of ten reach-v3 demos (the tenth is the training's held-out one), collected once per session and
    shared by the training tests: read-only."""
    def build(folder: Path) -> None:
        proc = run_cli("collect", "--tasks", "reach-v3", "--demos", "10", "--workers", "1", "--cache", str(folder))
        assert proc.returncode == 0, proc.stderr

    return built_once(tmp_path_factory, "reach-demos-10", build)


@pytest.fixture
def cache(tmp_path: Path) -> Path:
    return tmp_path / "cache"
