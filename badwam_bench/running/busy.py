"""Waiting out another connection's lock on a results store: how long, and how to tell a lock from a fault.

Shared by the store and the claims (which must not import each other both ways)."""

from __future__ import annotations

import math
import os
import sqlite3

from badwam_bench.errors import BadInputError

BUSY_SECONDS = 300.0
"""How long one store operation waits for a lock another connection holds (``$BADWAM_BUSY_SECONDS`` overrides it).
Past it the run stops with one line; a finished episode it could not write is recomputed on rerun."""
MAX_BUSY_SECONDS = 86400.0


def busy_seconds() -> float:
    """The wait for a locked store: ``$BADWAM_BUSY_SECONDS`` or ``BUSY_SECONDS``, read at each open so tests shorten it."""
    text = os.environ.get("BADWAM_BUSY_SECONDS", "").strip()
    if not text:
        return BUSY_SECONDS
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0.1 <= value <= MAX_BUSY_SECONDS:
        raise BadInputError(f"BADWAM_BUSY_SECONDS must be a number of seconds from 0.1 to {MAX_BUSY_SECONDS:g}, "
                            f"got {text[:40]!r}")
    return value


def is_busy(exc: sqlite3.OperationalError) -> bool:
    """Whether ``exc`` says another connection holds the lock (as opposed to a real fault)."""
    return "locked" in str(exc) or "busy" in str(exc)
