"""A deadline on every plugin call, so that a plugin that hangs stops the run instead of freezing it.

Defense transforms, detector scores and attack replans run under ``plugin_call``: past the deadline a
``PluginTimeout`` (a one-line ``BadInputError`` naming the plugin and the call) is raised in the calling
thread by ``SIGALRM``. Deadlines nest: an adaptive attack's calls of the defense get what is left of the
attack's. A timer needs the main thread of its process (pool workers and the in-process executor
are); elsewhere, such as a Ray actor's thread, calls run without one. A call stuck inside C code that
never returns to Python is not interrupted until it does. Time the process spends stopped (Ctrl-Z, or
SIGSTOP from a scheduler) is not the plugin's: a call that was stopped and continued gets a whole new
deadline from the moment it continued, so pausing a run never ends it as a hang.

A plugin may also start processes of its own. The CLI adopts every orphaned descendant (``adopt_orphans``, Linux's
child subreaper) and kills those still alive when it exits (``end_descendants``), so that no child of a plugin, or
of a pool worker's plugin, outlives the run holding its stdout. Processes that were already running when the command
began (its caller's, when ``main()`` is called from Python) are left alone. Elsewhere than Linux both do nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

from badwam_bench.errors import BadInputError, PluginError

DEFAULT_SECONDS = 300.0
"""Per plugin call. A replan of apgd with EOT through a 4-view ensemble takes seconds here; 300 s is generous."""
MAX_SECONDS = 86_400.0
"""The longest deadline a plugin call may be given (a day): a far larger one would overflow the timer."""
ENV = "BADWAM_PLUGIN_TIMEOUT"
"""Seconds per plugin call for this process and the workers it starts (``run --plugin-timeout``)."""


class PluginTimeout(PluginError):
    """A plugin call ran past its deadline."""


_stack: list[list] = []  # [what, absolute deadline, start] of the open calls, outermost first
_continued = [float("-inf")]  # when this process was last continued after a stop (monotonic)
_confirming = [False]  # a deadline passed and the timer waits a moment for a SIGCONT that came with it
CONFIRM_SECONDS = 0.01
"""How long an expired deadline waits before it is a hang: a process continued after a stop receives the expired
timer's SIGALRM and SIGCONT together, and Python runs SIGALRM's handler (the lower number) first."""


def seconds() -> float:
    """This process's deadline per plugin call."""
    try:
        value = float(os.environ.get(ENV, DEFAULT_SECONDS))
    except ValueError:
        raise BadInputError(f"${ENV} must be a number of seconds, got {os.environ[ENV]!r}") from None
    if not 0 < value <= MAX_SECONDS:
        raise BadInputError(f"${ENV} must be > 0 and <= {MAX_SECONDS:g} seconds, got {os.environ[ENV]!r}")
    return value


def _on_continue(signum: int, frame: object) -> None:
    _continued[0] = time.monotonic()


def _expired(signum: int, frame: object) -> None:
    if not _confirming[0]:
        _confirming[0] = True
        signal.setitimer(signal.ITIMER_REAL, CONFIRM_SECONDS)
        return
    _confirming[0] = False
    if any(start < _continued[0] for _, _, start in _stack):
        fresh = _continued[0] + seconds()  # stopped and continued meanwhile: the stop does not count against any call
        for call in _stack:
            call[1], call[2] = max(call[1], fresh), max(call[2], _continued[0])
        _arm()
        return
    what = _stack[-1][0]  # the innermost open call is the one that is stuck
    raise PluginTimeout(f"{what} ran past its {seconds():g} s deadline; the run stopped (finished episodes are kept). "
                        f"Raise it with --plugin-timeout if the plugin is just slow")


def _arm() -> None:
    _confirming[0] = False
    if _stack:
        remaining = max(min(d for _, d, _ in _stack) - time.monotonic(), 1e-3)
        signal.signal(signal.SIGALRM, _expired)
        signal.signal(signal.SIGCONT, _on_continue)
        signal.setitimer(signal.ITIMER_REAL, remaining)
    else:
        signal.setitimer(signal.ITIMER_REAL, 0)


@contextmanager
def plugin_call(what: str) -> Iterator[None]:
    """Run the body under this process's deadline; ``what`` names the plugin and the call in the error."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "setitimer"):
        yield
        return
    now = time.monotonic()
    _stack.append([what, now + seconds(), now])
    _arm()
    try:
        yield
    finally:
        _stack.pop()
        _arm()


_PR_SET_CHILD_SUBREAPER = 36


def adopt_orphans() -> None:
    """Make this process the parent of its orphaned descendants (Linux), so ``end_descendants`` finds a plugin's child
    even after the pool worker that started it is gone."""
    if not sys.platform.startswith("linux"):
        return
    libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
    libc.prctl(_PR_SET_CHILD_SUBREAPER, 1, 0, 0, 0)


Process = tuple[int, int]
"""A process as (pid, start time in clock ticks since boot): a pid alone may be reused once the process is gone."""


def _descendants(spared: frozenset[Process] = frozenset()) -> list[Process]:
    """This process's live descendants, parents before children (Linux ``/proc``), leaving out each of ``spared`` and
    everything under it."""
    children: dict[int, list[Process]] = {}
    try:
        entries = [e for e in os.listdir("/proc") if e.isdigit()]
    except OSError:
        return []
    for entry in entries:
        try:
            with open(f"/proc/{entry}/stat", "rb") as f:
                fields = f.read().rpartition(b")")[2].split()  # after "pid (comm)": state, ppid, ..., starttime at 19
        except OSError:
            continue  # it exited meanwhile
        if len(fields) > 19 and fields[0] != b"Z":
            children.setdefault(int(fields[1]), []).append((int(entry), int(fields[19])))
    found, todo = [], [p for p in children.get(os.getpid(), []) if p not in spared]
    while todo:
        process = todo.pop(0)
        found.append(process)
        todo.extend(p for p in children.get(process[0], []) if p not in spared)
    return found


def descendants() -> frozenset[Process]:
    """The live descendants of this process now: a command called in-process (``main()`` from Python) passes them to
    ``end_descendants`` as its caller's, not its own."""
    return frozenset(_descendants())


def end_descendants(spared: frozenset[Process] = frozenset()) -> None:
    """Kill every live descendant of this process but ``spared`` (and what runs under them) and multiprocessing's
    resource tracker (which exits by itself once this process does, after unlinking what a pool left behind)."""
    from multiprocessing import resource_tracker

    tracker = getattr(getattr(resource_tracker, "_resource_tracker", None), "_pid", None)
    for pid, _ in _descendants(spared):
        if pid != tracker:
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass  # it exited meanwhile
