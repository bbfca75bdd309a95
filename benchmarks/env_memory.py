"""Peak memory of one process as its episodes move over 1, 10 and 50 tasks, kept-simulator policies side by side.

    python benchmarks/env_memory.py --tasks 1,10,50 --batch 1,10 --out results/env_memory.md

Each cell runs in a fresh process: for every task in turn it opens ``batch`` episodes together (a
lockstep batch, as a worker does), renders and steps each a few times, and closes them. The peak
resident memory (``ru_maxrss``) is reported for the shipped policy (a process keeps at most its
lockstep width of simulators, ``envs.IDLE_SLACK`` = 0) and for keeping every task's simulators (the
policy before, reproduced by an unbounded ``IDLE_SLACK``), in one run. The old policy holds tasks x batch
simulators of about 160 MB each, so it is run only up to ``--baseline-limit`` of them (50 tasks x 10 would need
some 80 GB).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

CHILD = """
import json, resource, sys
from badwam_bench.sim import envs
tasks, batch, slack = json.loads(sys.argv[1])
if slack is not None:
    envs.IDLE_SLACK = slack
for task in tasks:
    episodes = [envs.Episode(task, seed) for seed in range(batch)]
    for ep in episodes:
        ep.render_uint8()
        for _ in range(3):
            ep.step([0.0, 0.0, 0.0, 0.0])
    for ep in episodes:
        ep.close()
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
"""


def peak_mib(tasks: list[str], batch: int, slack: int | None) -> float:
    """Peak resident MiB of a fresh process running ``batch``-wide episodes over ``tasks`` in turn."""
    out = subprocess.run([sys.executable, "-c", CHILD, json.dumps([tasks, batch, slack])],
                         check=True, capture_output=True, text=True).stdout
    return float(out.split()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default="1,10,50", help="Comma-separated numbers of distinct tasks (<= 50).")
    parser.add_argument("--batch", default="1,10", help="Comma-separated lockstep widths.")
    parser.add_argument("--baseline-limit", type=int, default=60,
                        help="Run the keep-every-task policy only when it holds at most this many simulators.")
    parser.add_argument("--out", type=Path, default=None, help="Also write the table to this markdown file.")
    args = parser.parse_args()
    from badwam_bench.sim.envs import MT50

    rows = ["| tasks | batch | peak MiB, width + slack | peak MiB, keep every task's | ratio |", "|---|---|---|---|---|"]
    for batch in (int(b) for b in args.batch.split(",")):
        for count in (int(n) for n in args.tasks.split(",")):
            tasks = list(MT50[:count])
            bounded = peak_mib(tasks, batch, None)
            if count * batch > args.baseline_limit:
                rows.append(f"| {count} | {batch} | {bounded:,.0f} | not run ({count * batch} simulators) | |")
            else:
                kept = peak_mib(tasks, batch, 10**9)
                rows.append(f"| {count} | {batch} | {bounded:,.0f} | {kept:,.0f} | {kept / bounded:.2f} |")
            print(rows[-1], flush=True)
    table = "\n".join(rows) + "\n"
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(table)
    print(table)


if __name__ == "__main__":
    main()
