"""Regenerate the published leaderboard from a protocol-v2 store (the sweep's commands are in the README).

    pip install ./examples/median-defense
    python benchmarks/publish_leaderboard.py results/v2.sqlite

Writes one submission per published entry into ``leaderboard/submissions/`` (replacing the folder's
contents only when every submission was built), then runs ``badwam-bench leaderboard``.
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ENTRIES = ("none", "blur", "jpeg", "resize-crop", "median", "aug-consistency", "imagination-monitor", "sync",
           "action-only", "joint", "idm", "joint-at", "idm-at", "joint-noise", "joint-at-eps0.01",
           "joint-at-eps0.01-dagger")
AUTHORS = "badwam-bench maintainers"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("db", type=Path)
    parser.add_argument("--submissions", type=Path, default=Path("leaderboard/submissions"))
    args = parser.parse_args()
    cli = [sys.executable, "-c", "from badwam_bench.cli.commands import main; main()"]
    with tempfile.TemporaryDirectory() as tmp:
        for name in ENTRIES:
            proc = subprocess.run([*cli, "submit", "--db", str(args.db), "--name", name, "--authors", AUTHORS,
                                   "--out", str(Path(tmp) / f"{name}.json")], capture_output=True, text=True)
            if proc.returncode:
                raise SystemExit(f"{name}: {proc.stderr.strip()}")
            print(proc.stdout.strip())
        shutil.rmtree(args.submissions, ignore_errors=True)
        shutil.copytree(tmp, args.submissions)
    subprocess.run([*cli, "leaderboard", "--check", "--db", str(args.db), "--submissions", str(args.submissions)], check=True)
    subprocess.run([*cli, "leaderboard", "--submissions", str(args.submissions)], check=True)


if __name__ == "__main__":
    main()
