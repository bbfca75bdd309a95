"""Write each shipped robust WAM's leaderboard numbers into its model card, from the published submissions.

    python benchmarks/robust_cards.py --models joint-at,idm-at,joint-noise

For each model: clean and robust success per track (query, white-box with its strength checks,
overall) with Wilson CIs and the weakest attack, as the leaderboard computes them, plus the exact
McNemar p-value of its overall robust success against the undefended WAM of its variant.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from badwam_bench.leaderboard import load_submissions
from badwam_bench.leaderboard.ranking import RANKED, rank_entries
from badwam_bench.results.metrics import paired
from badwam_bench.models import CHECKPOINT_DIR, ROBUST


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", default=",".join(ROBUST))
    parser.add_argument("--submissions", type=Path, default=Path("leaderboard/submissions"))
    parser.add_argument("--cards", type=Path, default=CHECKPOINT_DIR, help="Where the updated cards are written.")
    args = parser.parse_args()
    subs, errors = load_submissions(args.submissions)
    if errors:
        raise SystemExit("; ".join(errors))
    entries = {e.label: e for table in rank_entries(subs, "model").values() for e in table.entries}
    for name in args.models.split(","):
        card = json.loads((CHECKPOINT_DIR / f"{name}.json").read_text())
        entry, base = entries[name], entries[card["variant"]]
        robust = {track: {"value": entry.robust[track].value, "ci95": list(entry.robust[track].ci),
                          "weakest_attack": entry.robust[track].weakest, "rank": entry.rank[track]} for track in RANKED}
        test = paired(entry.robust["overall"].outcomes, base.robust["overall"].outcomes)
        protocol = entry.submission.data["protocol"]
        card["robust_success"] = {
            "command": f"python benchmarks/robust_cards.py --models {name}",
            "protocol": f"leaderboard protocol v{protocol['version']} {protocol['name']}, eps {protocol['eps']}, "
                        f"per-episode worst case",
            "clean": entry.clean["value"], **robust,
            "versus_undefended": {"model": card["variant"], "overall": base.robust["overall"].value,
                                  "mcnemar_p": float(f"{test.p_value:.3g}")},  # 3 significant digits, never 0
        }
        args.cards.mkdir(parents=True, exist_ok=True)
        (args.cards / f"{name}.json").write_text(json.dumps(card, indent=2, sort_keys=True) + "\n")
        print(f"{name}: clean {entry.clean['value']:.2f}, " + ", ".join(
            f"{t} {robust[t]['value']:.2f} (rank {robust[t]['rank']})" for t in RANKED)
            + f"; vs {card['variant']} p = {test.p_value:.2g}")


if __name__ == "__main__":
    main()
