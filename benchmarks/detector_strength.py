"""A detector's protected rate under stronger evasion than the board's: warm apgd and a larger evasion weight.

    badwam-bench run --model joint --tasks quick --episodes 10 --attack apgd --attack-param warm=true \
        --detectors robust-reference --evade robust-reference --db results/quick.sqlite
    badwam-bench run --model joint --tasks quick --episodes 10 --attack apgd,square --detectors robust-reference \
        --evade robust-reference --mu 3 --db results/quick.sqlite
    python benchmarks/detector_strength.py --detector robust-reference --db results/quick.sqlite

The board ranks a detector by the episodes that apgd and square, each evading it at the calibrated weight, leave
protected (succeeded, or alarmed at the clean run's 5%-FPR threshold). More attacker effort must never help the
defender, so this prints each variant found in the store (the board's two, warm apgd, other ``--mu``) beside the
board's worst case and the worst case over every variant, on the protocol's episodes (run seed 0).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from badwam_bench import registry
from badwam_bench.attacks.evasion import DEFAULT_MU
from badwam_bench.leaderboard.protocol import SUITES
from badwam_bench.results.metrics import alarm_threshold, protected, wilson_interval
from badwam_bench.results.store import Store
from badwam_bench.running.configs import build_config
from badwam_bench.running.options import detectors_for, evasion
from badwam_bench.running.provenance import scores_key

VARIANTS = (("apgd", {}, DEFAULT_MU, True), ("square", {}, DEFAULT_MU, True),
            ("apgd", {"warm": True}, DEFAULT_MU, False),
            ("apgd", {}, 3.0, False), ("square", {}, 3.0, False), ("apgd", {}, 1.0, False), ("square", {}, 1.0, False))
"""(attack, parameters, mu, on the board): the board's two evading runs first, then the stronger ones."""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--detector", default="robust-reference")
    parser.add_argument("--models", default="joint,idm")
    parser.add_argument("--db", type=Path, default=Path("results/quick.sqlite"))
    args = parser.parse_args()
    suite = SUITES["quick"]
    pairs = {(t, s) for t in suite.tasks for s in suite.seeds}
    ident = scores_key(registry.create("detector", args.detector))
    print("| model | evading attack | mu | on the board | episodes | robot success | protected |")
    print("|---|---|---|---|---|---|---|")
    with Store(args.db) as store:
        for model in args.models.split(","):
            detectors = detectors_for(model, args.detector, True)
            clean = build_config(model, detectors=detectors)
            negatives = store.scores(clean.key()).get(ident, {})
            if not pairs <= set(negatives):
                raise SystemExit(f"{args.db}: {model}'s clean run lacks {args.detector} scores on the quick episodes")
            threshold = alarm_threshold([float(np.max(v)) for ts, v in negatives.items() if ts in pairs])
            board, every = dict.fromkeys(pairs, True), dict.fromkeys(pairs, True)
            for attack, params, mu, on_board in VARIANTS:
                config = build_config(model, attack, params, detectors=detectors,
                                      evasion=evasion((args.detector,), mu))
                outcomes = {(e["task"], e["seed"]): bool(e["success"]) for e in store.episodes(config.key())}
                if not pairs <= set(outcomes):
                    continue
                peaks = {ts: float(np.max(v)) for ts, v in store.scores(config.key()).get(ident, {}).items()}
                kept = protected({ts: outcomes[ts] for ts in pairs}, peaks, threshold)
                for ts in pairs:
                    every[ts] &= kept[ts]
                    if on_board:
                        board[ts] &= kept[ts]
                label = attack + "".join(f" ({k}={v})" for k, v in params.items())
                print(f"| {model} | {label} | {mu:g} | {'yes' if on_board else 'no'} | {len(pairs)} | "
                      f"{sum(outcomes[ts] for ts in pairs)}/{len(pairs)} | {_rate(kept)} |")
            print(f"| {model} | worst case, the board's | | | {len(pairs)} | | {_rate(board)} |")
            print(f"| {model} | worst case, every variant above | | | {len(pairs)} | | {_rate(every)} |")


def _rate(kept: dict) -> str:
    k, n = sum(kept.values()), len(kept)
    lo, hi = wilson_interval(k, n)
    return f"{k}/{n} = {k / n:.1%} [{lo:.1%}, {hi:.1%}]"


if __name__ == "__main__":
    main()
