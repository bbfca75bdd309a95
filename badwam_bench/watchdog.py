"""A deadline on every plugin call, so that a plugin that hangs stops the run instead of freezing it.

Defense transforms, detector scores and attack replans run under ``plugin_call``: past the deadline a
``PluginTimeout`` (a one-line ``BadInputError`` naming the plugin and the call) is raised in the calling
thread by ``SIGALRM``. Deadlines nest: an adaptive attack's calls of the defense get what is left of the
attack's. A timer needs the main thread of its process (pool workers and the in-process executor
are); elsewhere, such as a Ray actor's thread, calls run without one. A call stuck inside C code that
never returns to Python is not interrupted until it does.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

from badwam_bench.errors import BadInputError

DEFAULT_SECONDS = 300.0
"""Per plugin call. A replan of apgd with EOT through a 4-view ensemble takes seconds here; 300 s is generous."""
MAX_SECONDS = 86_400.0
"""The longest deadline a plugin call may be given (a day): a far larger one would overflow the timer."""
ENV = "BADWAM_PLUGIN_TIMEOUT"
"""Seconds per plugin call for this process and the workers it starts (``run --plugin-timeout``)."""


class PluginTimeout(BadInputError):
    """A plugin call ran past its deadline."""


_stack: list[tuple[str, float]] = []  # (what, absolute deadline) of the open calls, outermost first


def seconds() -> float:
    """This process's deadline per plugin call."""
    try:
        value = float(os.environ.get(ENV, DEFAULT_SECONDS))
    except ValueError:
        raise BadInputError(f"${ENV} must be a number of seconds, got {os.environ[ENV]!r}") from None
    if not 0 < value <= MAX_SECONDS:
        raise BadInputError(f"${ENV} must be > 0 and <= {MAX_SECONDS:g} seconds, got {os.environ[ENV]!r}")
    return value


def _expired(signum: int, frame: object) -> None:
    what = _stack[-1][0]  # the innermost open call is the one that is stuck
    raise PluginTimeout(f"{what} ran past its {seconds():g} s deadline; the run stopped (finished episodes are kept). "
                        f"Raise it with --plugin-timeout if the plugin is just slow")


def _arm() -> None:
    if _stack:
        remaining = max(min(d for _, d in _stack) - time.monotonic(), 1e-3)
        signal.signal(signal.SIGALRM, _expired)
        signal.setitimer(signal.ITIMER_REAL, remaining)
    else:
        signal.setitimer(signal.ITIMER_REAL, 0)


@contextmanager
def plugin_call(what: str) -> Iterator[None]:
    """Run the body under this process's deadline; ``what`` names the plugin and the call in the error."""
    if threading.current_thread() is not threading.main_thread() or not hasattr(signal, "setitimer"):
        yield
        return
    _stack.append((what, time.monotonic() + seconds()))
    _arm()
    try:
        yield
    finally:
        _stack.pop()
        _arm()
