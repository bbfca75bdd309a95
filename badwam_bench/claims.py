"""Episode claims: two runs on one store never compute the same episode twice.

Before running its episodes a run claims them in the store (one row per (config, task, seed), with an
owner and a lease). Another run that wants the same episodes waits for them instead of computing them,
and picks up any whose owner died: a lease that was not renewed in time, or an owner on this host
whose process is gone (so a killed run's episodes are free at once when it is rerun here). A thread
renews the live run's leases; finishing or leaving a run releases its claims.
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

LEASE_SECONDS = 120.0
"""A claim not renewed for this long is free again (its owner stopped without releasing it)."""
RENEW_SECONDS = 15.0
"""How often a live run renews its leases."""

Pair = tuple[str, int]


def _alive_here(owner: str) -> bool:
    """False only for an owner on this host whose process no longer exists."""
    host, _, rest = owner.partition("/")
    if host != socket.gethostname():
        return True
    try:
        os.kill(int(rest.split("/")[0]), 0)
    except ProcessLookupError:
        return False
    except (PermissionError, ValueError):
        return True
    return True


class Claims:
    """This run's claims in one store file, renewed by a background thread while the context is open."""

    def __init__(self, path: Path | str, lease: float = LEASE_SECONDS, renew: float = RENEW_SECONDS):
        self.path, self.lease, self.renew = Path(path), lease, renew
        self.owner = f"{socket.gethostname()}/{os.getpid()}/{uuid.uuid4().hex[:8]}"
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _connect(self) -> sqlite3.Connection:
        return sqlite3.connect(self.path, isolation_level=None, timeout=30)

    def __enter__(self) -> Claims:
        self._thread = threading.Thread(target=self._renew_loop, daemon=True, name="badwam-claims")
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        with self._connect() as conn:
            conn.execute("DELETE FROM claims WHERE owner = ?", (self.owner,))
        conn.close()

    def _renew_loop(self) -> None:
        conn = self._connect()
        try:
            while not self._stop.wait(self.renew):
                conn.execute("UPDATE claims SET expires = ? WHERE owner = ?", (time.time() + self.lease, self.owner))
        finally:
            conn.close()

    def take(self, conn: sqlite3.Connection, key: str, pairs: Iterable[Pair]) -> tuple[list[Pair], list[Pair]]:
        """(claimed by this run, held by another live run) among ``pairs``, inside the caller's open transaction
        on ``conn`` (``Store.claim``), so that of two runs claiming at once each episode goes to one."""
        now = time.time()
        holders = {(t, s): (o, e) for t, s, o, e in conn.execute(
            "SELECT task, seed, owner, expires FROM claims WHERE config = ?", (key,))}
        mine, theirs = [], []
        for task, seed in pairs:
            owner, expires = holders.get((task, seed), (None, 0.0))
            if owner is not None and owner != self.owner and expires > now and _alive_here(owner):
                theirs.append((task, seed))
                continue
            conn.execute("INSERT OR REPLACE INTO claims VALUES (?, ?, ?, ?, ?)", (key, task, seed, self.owner, now + self.lease))
            mine.append((task, seed))
        return mine, theirs
