"""Rebuild every committed board from protocol-v3 stores, then regenerate the pages, the docs' board blocks and cards.

    pip install ./examples/median-defense
    python benchmarks/publish_leaderboard.py --db results/quick.sqlite --full-db results/full.sqlite
    python benchmarks/publish_leaderboard.py --db results/quick.sqlite --only resize-crop,median

Each committed submission (``leaderboard/submissions/`` for quick, ``leaderboard/full/submissions/`` for full) is
rebuilt with ``badwam-bench submit`` from its board's store, keeping its authors and link. The files are
replaced only when every rebuilt entry was built; each board is then published (``badwam-bench leaderboard``, which
validates and re-runs a verification sample), and ``refresh_docs.py`` and ``robust_cards.py`` follow.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

BOARDS = {"quick": Path("leaderboard"), "full": Path("leaderboard/full")}
CLI = [sys.executable, "-c", "from badwam_bench.cli import main; main()"]


def rebuild(board: str, db: Path, only: set[str] | None) -> list[str]:
    """Rebuild ``board``'s committed submissions (or those in ``only``) from ``db``; returns the names rebuilt. A name
    in ``only`` that is not committed stops the script: a new entry goes on with ``badwam-bench submit``."""
    folder = BOARDS[board] / "submissions"
    committed = {p.stem: json.loads(p.read_text()) for p in sorted(folder.glob("*.json"))}
    unknown = sorted((only or set()) - set(committed))
    if unknown:
        raise SystemExit(f"--only {unknown[0]}: no committed {board} submission of that name "
                         f"(committed: {', '.join(committed)})")
    names = [n for n in committed if only is None or n in only]
    with tempfile.TemporaryDirectory() as tmp:
        for name in names:
            data = committed[name]
            args = ["submit", "--db", str(db), "--name", name, "--kind", data["kind"],
                    "--authors", ",".join(data["authors"]), "--out", str(Path(tmp) / f"{name}.json")]
            if data.get("link"):
                args += ["--link", data["link"]]
            proc = subprocess.run([*CLI, *args, *(["--full"] if board == "full" else [])], capture_output=True, text=True)
            if proc.returncode:
                raise SystemExit(f"{board} {name}: {proc.stderr.strip()}")
            print(proc.stdout.strip())
        for name in names:
            shutil.copy(Path(tmp) / f"{name}.json", folder / f"{name}.json")
    return names


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--db", type=Path, help="The quick board's store.")
    parser.add_argument("--full-db", type=Path, help="The full board's store.")
    parser.add_argument("--only", default=None, help="Comma-separated entries to rebuild [default: every committed one].")
    parser.add_argument("--workers", default="2", help="Workers for the verification re-runs.")
    args = parser.parse_args()
    only = set(args.only.split(",")) if args.only else None
    stores = {"quick": args.db, "full": args.full_db}
    if not any(stores.values()):
        raise SystemExit("give --db (quick), --full-db (full) or both")
    for board, db in stores.items():
        if db is None:
            continue
        rebuild(board, db, only)
        subprocess.run([*CLI, "leaderboard", "--submissions", str(BOARDS[board] / "submissions"),
                        "--out", str(BOARDS[board]), "--workers", args.workers], check=True)
    subprocess.run([sys.executable, "benchmarks/refresh_docs.py"], check=True)
    subprocess.run([sys.executable, "benchmarks/robust_cards.py"], check=True)


if __name__ == "__main__":
    main()
