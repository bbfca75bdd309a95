"""Episode claims: two runs on one store never compute the same episode twice.

Before running its episodes a run claims them in the store (one row per (config, task, seed), with an
owner and a lease). Another run that wants the same episodes waits for them instead of computing them,
and picks up any whose owner died: a lease that was not renewed in time, or an owner on this host
whose process is gone (so a killed run's episodes are free at once when it is rerun here). A thread
renews the live run's leases; finishing or leaving a run releases its claims.

No lease lies further ahead than ``LEASE_SECONDS`` (plus ``CLOCK_SKEW_SECONDS``) from now: a row that says
otherwise (a forged row, or a host whose clock runs far ahead) is treated as lapsed, so it cannot block a
run for longer than one lease. A row whose owner or expiry is not text and a time is a one-line error.
"""

from __future__ import annotations

import os
import socket
import sqlite3
import threading
import time
import uuid
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from badwam_bench.errors import BadInputError
from badwam_bench.running.busy import busy_seconds, is_busy

LEASE_SECONDS = 120.0
"""A claim not renewed for this long is free again (its owner stopped without releasing it)."""
RENEW_SECONDS = 15.0
"""How often a live run renews its leases."""
CLOCK_SKEW_SECONDS = 30.0
"""How far another host's clock may run ahead of this one's before its leases count as lapsed: a lease honoured
here ends at most ``LEASE_SECONDS + CLOCK_SKEW_SECONDS`` from now (a lease longer than ``LEASE_SECONDS`` is not)."""

Pair = tuple[str, int]


def _alive_here(owner: str) -> bool:
    """False only for an owner on this host whose process no longer exists."""
    host, _, rest = owner.partition("/")
    if host != socket.gethostname():
        return True
    try:
        pid = int(rest.split("/")[0])
    except ValueError:
        return True
    if pid <= 0:  # not a process (0 and negatives name process groups)
        return False
    try:
        os.kill(pid, 0)
    except (ProcessLookupError, OverflowError):
        return False
    except PermissionError:
        return True
    return True


def _unless_busy(conn: sqlite3.Connection, sql: str, args: tuple[Any, ...]) -> None:
    """Run one claims statement, skipping it while another connection holds the lock (see ``Claims._connect``)."""
    try:
        conn.execute(sql, args)
    except sqlite3.OperationalError as exc:
        if not is_busy(exc):
            raise


def _shown(value: Any) -> str:
    """``value`` for a one-line message: its repr, cut short."""
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


class Claims:
    """This run's claims in one store file, renewed by a background thread while the context is open."""

    def __init__(self, path: Path | str, lease: float = LEASE_SECONDS, renew: float = RENEW_SECONDS):
        self.path, self.lease, self.renew = Path(path), lease, renew
        self.owner = f"{socket.gethostname()}/{os.getpid()}/{uuid.uuid4().hex[:8]}"
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _connect(self) -> sqlite3.Connection:
        """A connection whose renewals and release wait at most one renewal period for a lock: a skipped renewal is
        retried on the next tick, and an unreleased claim lapses (or is free at once once this process is gone)."""
        return sqlite3.connect(self.path, isolation_level=None, timeout=min(self.renew, busy_seconds()))

    def __enter__(self) -> Claims:
        self._thread = threading.Thread(target=self._renew_loop, daemon=True, name="badwam-claims")
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        conn = self._connect()
        try:
            _unless_busy(conn, "DELETE FROM claims WHERE owner = ?", (self.owner,))
        finally:
            conn.close()

    def _renew_loop(self) -> None:
        conn = self._connect()
        try:
            while not self._stop.wait(self.renew):
                _unless_busy(conn, "UPDATE claims SET expires = ? WHERE owner = ?", (time.time() + self.lease, self.owner))
        finally:
            conn.close()

    def take(self, conn: sqlite3.Connection, key: str, pairs: Iterable[Pair]) -> tuple[list[Pair], list[Pair]]:
        """(claimed by this run, held by another live run) among ``pairs``, inside the caller's open transaction
        on ``conn`` (``Store.claim``), so that of two runs claiming at once each episode goes to one."""
        now = time.time()
        horizon = now + LEASE_SECONDS + CLOCK_SKEW_SECONDS
        holders = {}
        for task, seed, owner, expires in conn.execute(
                "SELECT task, seed, owner, expires FROM claims WHERE config = ?", (key,)):
            if not isinstance(owner, str) or not isinstance(expires, (int, float)):
                raise BadInputError(f"--db {self.path}: the claims row for {_shown(task)} seed {_shown(seed)} has owner "
                                    f"{_shown(owner)} and expires {_shown(expires)}; an owner is text and expires a "
                                    "time in seconds (claims hold no results: DELETE FROM claims to go on)")
            holders[task, seed] = owner, expires
        mine, theirs = [], []
        for task, seed in pairs:
            owner, expires = holders.get((task, seed), (None, 0.0))
            if owner is not None and owner != self.owner and now < expires <= horizon and _alive_here(owner):
                theirs.append((task, seed))
                continue
            conn.execute("INSERT OR REPLACE INTO claims VALUES (?, ?, ?, ?, ?)", (key, task, seed, self.owner, now + self.lease))
            mine.append((task, seed))
        return mine, theirs
