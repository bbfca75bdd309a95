"""CPU time of one entry's protocol as a full grid vs as a cascade, side by side in one run, same robust success.

    python benchmarks/cascade_cost.py --name blur --episodes 2 --out results/cascade

Runs the entry's required runs twice, each into its own fresh store: first as a full grid, then as
a cascade. Each uses one worker in this process, so ``time.process_time`` is the CPU time of its
episodes. Then it checks that both give the same per-episode robust outcomes in every track. The
suite is the quick protocol's tasks (or ``--tasks``) with ``--episodes`` seeds per task (10 is the
quick protocol).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from badwam_bench.publishing.cascade import run_protocol
from badwam_bench.leaderboard.protocol import SUITES, TRACKS, Suite
from badwam_bench.leaderboard.records import decode
from badwam_bench.publishing.submit import resolve_kind, store_results
from badwam_bench.results.metrics import worst_case
from badwam_bench.results.store import Store


def robust(results: list[dict], suite: Suite, track: str) -> dict:
    """Per-episode worst case over the clean run and every success and strength-check record of ``track``."""
    runs = [r for r in results if r["metric"] in ("success", "strength_check")
            and (r["track"] in ("clean", track) or track == "overall")]
    return worst_case([decode(r["outcomes"], suite.seeds) for r in runs])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--name", default="blur", help="A registered defense, detector or model.")
    parser.add_argument("--episodes", type=int, default=SUITES["quick"].episodes, help="Seeds per task.")
    parser.add_argument("--tasks", default=",".join(SUITES["quick"].tasks), help="Comma-separated tasks.")
    parser.add_argument("--max-steps", type=int, default=None,
                        help="Stop unsolved episodes here [default: the tasks' limit, as the quick protocol does].")
    parser.add_argument("--out", type=Path, default=Path("results/cascade"), help="Folder for the two stores.")
    args = parser.parse_args()
    kind = resolve_kind(args.name, None)
    suite = Suite("quick", tuple(args.tasks.split(",")), args.episodes, max_steps=args.max_steps)
    args.out.mkdir(parents=True, exist_ok=True)
    seconds, results = {}, {}
    for mode in ("full-grid", "cascade"):
        path = args.out / f"{args.name}-{mode}-{args.episodes}.sqlite"
        path.unlink(missing_ok=True)
        with Store(path) as store:
            start = time.process_time()
            done = run_protocol(kind, args.name, suite, store, mode, workers=1, progress=False)
            seconds[mode] = time.process_time() - start
            results[mode] = store_results(store, args.name, kind, suite, mode)[0]
        print(f"{mode:9s}: {seconds[mode]:8.1f} s CPU, {done.ran} episodes run, {done.pruned} pruned, of {done.total}")
    for model in ([args.name] if kind == "model" else suite.models):
        mine = {m: [r for r in rs if r["model"] == model] for m, rs in results.items()}
        for track in (*TRACKS, "overall"):
            a, b = robust(mine["full-grid"], suite, track), robust(mine["cascade"], suite, track)
            same = "identical" if a == b else "DIFFERENT"
            print(f"{model} {track:9s}: robust success {sum(a.values())}/{len(a)} (full grid) vs "
                  f"{sum(b.values())}/{len(b)} (cascade), per-episode outcomes {same}")
    print(f"cascade / full grid CPU time: {seconds['cascade'] / seconds['full-grid']:.3f}")


if __name__ == "__main__":
    main()
