"""The results store: one SQLite file (WAL), one row per episode and per replan.

Rows are keyed by the full run configuration (model and checkpoint hash, attack and parameters,
defense, run seed, code version) plus (task, seed). Each finished episode is written in one
transaction, so a killed run loses at most unfinished episodes and a rerun skips what is done.
A file that is not SQLite, or is SQLite written by something else, is refused and never touched.
"""

from __future__ import annotations

import json
import os
import sqlite3
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from badwam_bench.running.busy import busy_seconds, is_busy
from badwam_bench.running.claims import Claims
from badwam_bench.errors import BadInputError
from badwam_bench.paths import check_output_file


APPLICATION_ID = 0x4257414D  # "BWAM"
SCHEMA_VERSION = 3
SQLITE_MAGIC = b"SQLite format 3\x00"

SCHEMA = """
CREATE TABLE configs (key TEXT PRIMARY KEY, json TEXT NOT NULL);
CREATE TABLE episodes (
    config TEXT NOT NULL REFERENCES configs(key), task TEXT NOT NULL, seed INTEGER NOT NULL,
    success INTEGER NOT NULL, steps INTEGER NOT NULL, replans INTEGER NOT NULL,
    cumulative_action_shift REAL NOT NULL, mean_d_act REAL NOT NULL, mean_d_img REAL,
    future_sq_error REAL NOT NULL, copy_sq_error REAL NOT NULL, future_pairs INTEGER NOT NULL,
    render_seconds REAL NOT NULL, model_seconds REAL NOT NULL, physics_seconds REAL NOT NULL,
    attack_seconds REAL NOT NULL, mean_psnr REAL, mean_ssim REAL,
    PRIMARY KEY (config, task, seed)
);
CREATE TABLE replans (
    config TEXT NOT NULL, task TEXT NOT NULL, seed INTEGER NOT NULL, replan INTEGER NOT NULL, step INTEGER NOT NULL,
    d_act REAL NOT NULL, d_img REAL, decoupling REAL, channel_shift TEXT NOT NULL, horizon_shift TEXT NOT NULL,
    linf REAL NOT NULL, l2 REAL NOT NULL, queries INTEGER NOT NULL, gradients INTEGER NOT NULL, attack_seconds REAL NOT NULL,
    psnr TEXT, ssim TEXT,
    PRIMARY KEY (config, task, seed, replan)
);
""" + """
CREATE TABLE detector_scores (
    config TEXT NOT NULL, task TEXT NOT NULL, seed INTEGER NOT NULL, replan INTEGER NOT NULL,
    detector TEXT NOT NULL, params TEXT NOT NULL, score REAL NOT NULL,
    PRIMARY KEY (config, task, seed, detector, params, replan)
);
"""
SCORES_TABLE = SCHEMA[SCHEMA.index("CREATE TABLE detector_scores"):]
"""Schema 2 added detector scores; a schema-1 store is upgraded in place by creating this table."""
STEALTH_COLUMNS = (("episodes", "mean_psnr REAL"), ("episodes", "mean_ssim REAL"), ("replans", "psnr TEXT"),
                   ("replans", "ssim TEXT"))
"""Schema 3 added PSNR and SSIM; an older store gains the columns in place (its episodes keep NULL: not measured)."""
CLAIMS_TABLE = """CREATE TABLE IF NOT EXISTS claims (
    config TEXT NOT NULL, task TEXT NOT NULL, seed INTEGER NOT NULL, owner TEXT NOT NULL, expires REAL NOT NULL,
    PRIMARY KEY (config, task, seed)
)"""
"""Episodes a live run is computing (``claims.py``): coordination, not results, so no schema version of its own."""
CLAIMS_COLUMNS = ("config", "task", "seed", "owner", "expires")
"""The claims table's columns in order, the first three its primary key: rows are written positionally."""
def _statements(script: str) -> list[str]:
    """The script's statements, each made ``IF NOT EXISTS``."""
    return [s.strip().replace("CREATE TABLE ", "CREATE TABLE IF NOT EXISTS ", 1) for s in script.split(";") if s.strip()]


def _retry_busy(step: Callable[[], Any], path: Path, stopped: str) -> Any:
    """Run ``step``, retrying with backoff while another connection holds the lock, for ``busy_seconds()`` in all;
    past that, one line saying what was ``stopped``. Each try also waits inside sqlite (the connection's timeout)."""
    limit = busy_seconds()
    deadline = time.monotonic() + limit
    delay = 0.05
    while True:
        try:
            return step()
        except sqlite3.OperationalError as exc:
            if not is_busy(exc):
                raise
            if time.monotonic() + delay > deadline:
                raise BadInputError(f"--db {path} stayed locked by another connection for over {limit:g} s "
                                    f"(BADWAM_BUSY_SECONDS); stopped {stopped}") from None
            time.sleep(delay)
            delay = min(2 * delay, 2.0)

EPISODE_COLUMNS = ("success", "steps", "replans", "cumulative_action_shift", "mean_d_act", "mean_d_img",
                   "future_sq_error", "copy_sq_error", "future_pairs", "render_seconds", "model_seconds",
                   "physics_seconds", "attack_seconds", "mean_psnr", "mean_ssim")
REPLAN_COLUMNS = ("replan", "step", "d_act", "d_img", "decoupling", "channel_shift", "horizon_shift", "linf", "l2",
                  "queries", "gradients", "attack_seconds", "psnr", "ssim")


def default_db_path() -> Path:
    """``$BADWAM_DB`` or ``./results/badwam.sqlite``."""
    return Path(os.environ.get("BADWAM_DB", "results/badwam.sqlite"))


def check_writable(path: Path) -> None:
    """Fail before any work if ``path`` cannot hold a store (nothing is created here)."""
    path = Path(path)
    if path.exists():
        _check_existing(path)
        if not os.access(path, os.W_OK):
            raise BadInputError(f"--db {path} is not writable")
        return
    check_output_file(path, "--db")


def _check_existing(path: Path) -> None:
    if path.is_dir():
        raise BadInputError(f"--db {path} is a folder, not a results file")
    if not path.is_file():
        raise BadInputError(f"--db {path} is not a regular file (a FIFO or a device, say); give a results file")
    with open(path, "rb") as f:
        head = f.read(len(SQLITE_MAGIC))
    if head and head != SQLITE_MAGIC:
        raise BadInputError(f"--db {path} is not a SQLite database (corrupt or another kind of file); refusing to touch it")
    if not head:
        return
    try:
        conn = connect_reader(path)
        try:
            app = conn.execute("PRAGMA application_id").fetchone()[0]
            version = conn.execute("PRAGMA user_version").fetchone()[0]
            tables = conn.execute("SELECT count(*) FROM sqlite_master").fetchone()[0]
            if app != APPLICATION_ID and tables:
                raise BadInputError(f"--db {path} is a SQLite database of another application; refusing to touch it")
            if app == APPLICATION_ID and version not in (1, 2, SCHEMA_VERSION):
                raise BadInputError(f"--db {path} has store schema {version}, this code writes {SCHEMA_VERSION}")
            check = conn.execute("PRAGMA quick_check").fetchone()[0]
            if check != "ok":
                raise BadInputError(f"--db {path} is a corrupt SQLite database ({check})")
        finally:
            conn.close()
    except sqlite3.OperationalError as exc:
        if "locked" in str(exc) or "busy" in str(exc):
            raise BadInputError(f"--db {path} stayed locked by another process for {busy_seconds():g} s ({exc}); "
                                "try again") from None
        raise BadInputError(f"--db {path} is a corrupt SQLite database ({exc})") from None
    except sqlite3.DatabaseError as exc:
        raise BadInputError(f"--db {path} is a corrupt SQLite database ({exc})") from None


def connect_reader(path: Path, **options: Any) -> sqlite3.Connection:
    """A connection that only reads ``path``. It is opened ``mode=rw`` where this process may write the file and its
    folder (it writes no row), so that the last connection to close removes the -wal and -shm files SQLite makes
    beside a WAL database; ``mode=ro`` on a read-only medium, where SQLite leaves them."""
    writable = os.access(path, os.W_OK) and os.access(path.parent, os.W_OK)
    conn = sqlite3.connect(f"file:{path}?mode={'rw' if writable else 'ro'}", uri=True, timeout=busy_seconds(),
                           **options)
    conn.execute("PRAGMA query_only=ON")  # still only a reader: any write is refused
    return conn


class Store:
    """A results file; use as a context manager."""

    def __init__(self, path: Path | str, readonly: bool = False):
        self.path = Path(path)
        if readonly and not self.path.exists():
            raise BadInputError(f"--db {self.path} not found")
        check_writable(self.path) if not readonly else _check_existing(self.path)
        if not readonly:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        if readonly:
            self.conn = connect_reader(self.path, isolation_level=None)
        else:
            self.conn = sqlite3.connect(f"file:{self.path}?mode=rwc", uri=True, isolation_level=None,
                                        timeout=busy_seconds())
        if readonly:
            if self.conn.execute("PRAGMA application_id").fetchone()[0] != APPLICATION_ID:
                raise BadInputError(f"--db {self.path} holds no badwam-bench results")
            return
        opening = "opening it; nothing was run (rerun the same command when it frees)"
        _retry_busy(lambda: self.conn.execute("PRAGMA journal_mode=WAL"), self.path, opening)
        self.conn.execute("PRAGMA synchronous=NORMAL")
        _retry_busy(self._create_schema, self.path, opening)

    def _create_schema(self) -> None:
        """Create or upgrade the schema in one immediate transaction, so concurrent openers of a new file serialize:
        the first creates it, the others find it made (every statement is also ``IF NOT EXISTS``)."""
        with self.transaction():
            app = self.conn.execute("PRAGMA application_id").fetchone()[0]
            version = self.conn.execute("PRAGMA user_version").fetchone()[0]
            if app != APPLICATION_ID:
                for statement in _statements(SCHEMA):
                    self.conn.execute(statement)
                self.conn.execute(f"PRAGMA application_id={APPLICATION_ID}")
                self.conn.execute(f"PRAGMA user_version={SCHEMA_VERSION}")
            elif version < SCHEMA_VERSION:
                if version == 1:
                    self.conn.execute(_statements(SCORES_TABLE)[0])
                for table, column in STEALTH_COLUMNS:
                    if column.split()[0] not in {r[1] for r in self.conn.execute(f"PRAGMA table_info({table})")}:
                        self.conn.execute(f"ALTER TABLE {table} ADD COLUMN {column}")
                self.conn.execute(f"PRAGMA user_version={SCHEMA_VERSION}")
            self.conn.execute(CLAIMS_TABLE)
            self._check_claims_table()

    def _check_claims_table(self) -> None:
        """Refuse a claims table another program made (other columns, or another key): claims rows are read and
        written positionally, so a foreign table would be misread or fail mid-run."""
        info = list(self.conn.execute("PRAGMA table_info(claims)"))
        names, key = tuple(r[1] for r in info), tuple(r[5] for r in info)
        if names != CLAIMS_COLUMNS or key != (1, 2, 3, 0, 0):
            shown = ", ".join(f"{n}{' (key)' if k else ''}" for n, k in zip(names, key))
            raise BadInputError(f"--db {self.path} has a foreign claims table ({shown[:200]}); this code needs columns "
                                f"{', '.join(CLAIMS_COLUMNS)} keyed by config, task, seed (claims hold no results: "
                                "DROP TABLE claims to go on)")

    def transaction(self) -> _Transaction:
        return _Transaction(self.conn)

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def add_config(self, key: str, config: dict[str, Any]) -> None:
        """Record a configuration under its key (once), waiting out another connection's lock."""
        text = json.dumps(config, sort_keys=True)
        _retry_busy(lambda: self.conn.execute("INSERT OR IGNORE INTO configs VALUES (?, ?)", (key, text)), self.path,
                    "recording a configuration; finished episodes are stored (rerun the same command to go on)")

    def done(self, key: str, detectors: tuple[tuple[str, str], ...] = ()) -> set[tuple[str, int]]:
        """(task, seed) pairs already finished for this configuration, with scores of every given detector."""
        done = {(t, s) for t, s in self.conn.execute("SELECT task, seed FROM episodes WHERE config = ?", (key,))}
        for name, params in detectors:
            done &= {(t, s) for t, s in self.conn.execute(
                "SELECT DISTINCT task, seed FROM detector_scores WHERE config = ? AND detector = ? AND params = ?",
                (key, name, params))}
        return done

    def claim(self, claims: Claims, key: str, pairs: list[tuple[str, int]],
              detectors: tuple[tuple[str, str], ...] = ()) -> tuple[list[tuple[str, int]], list[tuple[str, int]]]:
        """Of ``pairs`` not yet done: (those ``claims`` now holds for this run, those another live run is computing)."""
        def step() -> tuple[list[tuple[str, int]], list[tuple[str, int]]]:
            with self.transaction():
                done = self.done(key, detectors)
                return claims.take(self.conn, key, [p for p in pairs if p not in done])

        return _retry_busy(step, self.path, "claiming episodes; finished episodes are stored (rerun the same command "
                                            "to run the rest)")

    def write_episode(self, key: str, episode: dict[str, Any]) -> None:
        """Write one finished episode and all its replans in one transaction (skips a duplicate). While another connection
        holds the lock the episode is held and written when it frees; past ``busy_seconds()``, one line."""
        _retry_busy(lambda: self._write_episode(key, episode), self.path,
                    f"before storing {episode['task']} seed {episode['seed']}, which a rerun of the same command "
                    "recomputes (episodes already stored are kept)")

    def _write_episode(self, key: str, episode: dict[str, Any]) -> None:
        with self.transaction():
            cur = self.conn.execute(
                f"INSERT INTO episodes VALUES (?, ?, ?, {', '.join('?' * len(EPISODE_COLUMNS))}) "
                "ON CONFLICT (config, task, seed) DO NOTHING",
                (key, episode["task"], episode["seed"], *(_field(episode, c) for c in EPISODE_COLUMNS)))
            if cur.rowcount:
                self.conn.executemany(
                    f"INSERT INTO replans VALUES (?, ?, ?, {', '.join('?' * len(REPLAN_COLUMNS))})",
                    [(key, episode["task"], episode["seed"], *(_db(_field(r, c)) for c in REPLAN_COLUMNS)) for r in episode["replan_records"]])
            self.conn.executemany(
                "INSERT INTO detector_scores VALUES (?, ?, ?, ?, ?, ?, ?) ON CONFLICT DO NOTHING",
                [(key, episode["task"], episode["seed"], r["replan"], name, params, score)
                 for r in episode["replan_records"] for (name, params), score in r.get("scores", {}).items()])
            self.conn.execute("DELETE FROM claims WHERE config = ? AND task = ? AND seed = ?",
                              (key, episode["task"], episode["seed"]))

    def configs(self) -> dict[str, dict[str, Any]]:
        return {k: json.loads(j) for k, j in self.conn.execute("SELECT key, json FROM configs")}

    def _columns(self, table: str, cols: tuple[str, ...]) -> str:
        """``cols`` for a SELECT, NULL for a column an older store opened read-only does not have yet."""
        present = {r[1] for r in self.conn.execute(f"PRAGMA table_info({table})")}
        return ", ".join(c if c in present else f"NULL AS {c}" for c in cols)

    def episodes(self, key: str) -> list[dict[str, Any]]:
        cols = ("task", "seed") + EPISODE_COLUMNS
        rows = self.conn.execute(f"SELECT {self._columns('episodes', cols)} FROM episodes WHERE config = ? "
                                 "ORDER BY task, seed", (key,))
        return [dict(zip(cols, r)) for r in rows]

    def replans(self, key: str) -> Iterator[dict[str, Any]]:
        cols = ("task", "seed") + REPLAN_COLUMNS
        for r in self.conn.execute(f"SELECT {self._columns('replans', cols)} FROM replans WHERE config = ? "
                                   "ORDER BY task, seed, replan", (key,)):
            row = dict(zip(cols, r))
            row["channel_shift"] = json.loads(row["channel_shift"])
            row["horizon_shift"] = json.loads(row["horizon_shift"])
            row["psnr"] = None if row["psnr"] is None else json.loads(row["psnr"])
            row["ssim"] = None if row["ssim"] is None else json.loads(row["ssim"])
            yield row


    def scores(self, key: str) -> dict[tuple[str, str], dict[tuple[str, int], list[float]]]:
        """(detector, params) -> (task, seed) -> that episode's scores in replan order."""
        out: dict[tuple[str, str], dict[tuple[str, int], list[float]]] = {}
        for name, params, task, seed, score in self.conn.execute(
                "SELECT detector, params, task, seed, score FROM detector_scores WHERE config = ? "
                "ORDER BY detector, params, task, seed, replan", (key,)):
            out.setdefault((name, params), {}).setdefault((task, seed), []).append(score)
        return out


UNMEASURED = {"mean_psnr", "mean_ssim", "psnr", "ssim"}
"""Columns a result may lack (one built by a plugin executor or an older worker): stored as NULL, never guessed."""


def _field(row: dict[str, Any], column: str) -> Any:
    return row.get(column) if column in UNMEASURED else row[column]


def _db(value: Any) -> Any:
    return json.dumps(value) if isinstance(value, (list, tuple)) else value


class _Transaction:
    """BEGIN IMMEDIATE ... COMMIT (ROLLBACK on error); a nested use joins the outer transaction."""

    def __init__(self, conn: sqlite3.Connection):
        self.conn = conn
        self.began = False

    def __enter__(self) -> None:
        if not self.conn.in_transaction:
            self.conn.execute("BEGIN IMMEDIATE")
            self.began = True

    def __exit__(self, exc_type: object, *rest: object) -> None:
        if self.began and self.conn.in_transaction:
            self.conn.execute("ROLLBACK" if exc_type else "COMMIT")
