"""Pairs of runs started together on fresh store paths: how many crash, and how many episodes are computed twice.

    python benchmarks/concurrent_stores.py --pairs 12

Each pair is two identical ``badwam-bench run`` commands (two configurations x ``--episodes`` on reach-v3,
one worker each) started at the same moment on a new store. A run crashes if it exits non-zero; work is
duplicated when the episodes the two runs say they ran add up to more than the store holds.
"""

from __future__ import annotations

import argparse
import re
import sqlite3
import subprocess
import sys
import tempfile
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=12)
    parser.add_argument("--episodes", type=int, default=2)
    args = parser.parse_args()
    crashes = duplicated = computed = 0
    with tempfile.TemporaryDirectory() as folder:
        for i in range(args.pairs):
            db = Path(folder) / f"pair{i}.sqlite"
            command = [sys.executable, "-c", "from badwam_bench.cli.commands import main; main()", "run", "--model", "joint",
                       "--attack", "none,random", "--tasks", "reach-v3", "--episodes", str(args.episodes),
                       "--detectors", "none", "--workers", "1", "--db", str(db)]
            procs = [subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
                     for _ in range(2)]
            errors = [p.communicate()[1] for p in procs]
            crashes += sum(p.returncode != 0 for p in procs)
            ran = sum(int(m.group(1)) for e in errors for m in [re.search(r"(\d+) episodes run", e)] if m)
            with sqlite3.connect(db) as conn:
                stored = conn.execute("SELECT count(*) FROM episodes").fetchone()[0]
            conn.close()
            computed += ran
            duplicated += max(0, ran - stored)
    print(f"{args.pairs} pairs of runs on fresh stores: {crashes} crashed, {computed} episodes computed, "
          f"{duplicated} computed twice")


if __name__ == "__main__":
    main()
