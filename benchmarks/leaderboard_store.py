"""Copy a sweep store, restricted to the published leaderboard's protocol, for `badwam-bench submit`.

    python benchmarks/leaderboard_store.py results/sweep.sqlite results/leaderboard.sqlite

The sweep store also holds the main MT10 x 20 run, the sanity attacks and the ablations; the
published leaderboard compares defenses on the episodes they all ran: joint and idm, the quick
subset, seeds 0-4, and the default-parameter none / spsa / img-pres configurations (adaptive
ones included). Everything else is left out of the copy; the source is only read.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sqlite3
from pathlib import Path

from badwam_bench import registry
from badwam_bench.envs import QUICK

MODELS = ("joint", "idm")
ATTACKS = ("none", "spsa", "img-pres")
SEEDS = 5


def published(config: dict) -> bool:
    """True for a configuration the published leaderboard ranks."""
    return (config["model"] in MODELS and config["attack"] in ATTACKS and config["attack_source"] is None
            and config["attack_params"] == registry.create("attack", config["attack"]).params())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("source", type=Path)
    parser.add_argument("out", type=Path)
    args = parser.parse_args()
    if args.out.exists():
        raise SystemExit(f"{args.out} exists; remove it first")
    tmp = args.out.with_suffix(".tmp")
    with sqlite3.connect(args.source) as src, sqlite3.connect(tmp) as dst:
        src.backup(dst)
    conn = sqlite3.connect(tmp)
    drop = [(k,) for k, js in conn.execute("SELECT key, json FROM configs") if not published(json.loads(js))]
    marks = ",".join("?" * len(QUICK))
    for table in ("detector_scores", "replans", "episodes"):
        conn.executemany(f"DELETE FROM {table} WHERE config = ?", drop)
        conn.execute(f"DELETE FROM {table} WHERE task NOT IN ({marks}) OR seed >= ?", (*QUICK, SEEDS))
    conn.executemany("DELETE FROM configs WHERE key = ?", drop)
    conn.commit()
    conn.execute("VACUUM")
    conn.close()
    shutil.move(tmp, args.out)
    print(f"wrote {args.out}: {len(drop)} configurations left out")


if __name__ == "__main__":
    main()
