"""Fill every board block in the README and docs from the committed boards' submissions (quick, and full as ``full-*``).

    python benchmarks/refresh_docs.py            # rewrite the blocks in place
    python benchmarks/refresh_docs.py --check    # exit 1 naming each stale block, write nothing

A doc embeds a block as ``<!-- board:NAME -->`` ... ``<!-- /board:NAME -->`` (``badwam_bench.leaderboard.digest``);
run this after ``badwam-bench leaderboard`` whenever a submission changes. It reads JSON only.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from badwam_bench.errors import BadInputError
from badwam_bench.leaderboard import write_atomic
from badwam_bench.leaderboard.digest import board_blocks, refresh, stale

REPO = Path(__file__).resolve().parent.parent
DOCS = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--boards", type=Path, default=REPO / "leaderboard",
                        help="The folder of the committed boards (submissions/ and full/submissions/).")
    parser.add_argument("--check", action="store_true", help="Only report stale blocks.")
    args = parser.parse_args()
    try:
        generated = board_blocks(args.boards)
    except BadInputError as exc:
        sys.exit(str(exc))
    problems = []
    for doc in DOCS:
        text, where = doc.read_text(encoding="utf-8"), str(doc.relative_to(REPO))
        if args.check:
            problems += [f"{where}: block {name!r} is stale" for name in stale(text, generated, where)]
        elif (fresh := refresh(text, generated, where)) != text:
            write_atomic(doc, fresh)
            print(f"refreshed {where}")
    if problems:
        sys.exit("\n".join(problems) + "\nrun: python benchmarks/refresh_docs.py")


if __name__ == "__main__":
    main()
