"""Write each shipped robust WAM's and the shipped purifier's leaderboard numbers into its card, from the submissions.

    python benchmarks/robust_cards.py --models joint-at,idm-at,joint-noise

For each model: clean and robust success per track (query, white-box with its strength checks,
overall) with Wilson CIs and the weakest attack, as the leaderboard computes them, plus the exact
McNemar p-value of its overall robust success against the undefended WAM of its variant. The purifier's
card gets the same per defended WAM, against ``none`` on that WAM, when the board holds a purifier entry.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from badwam_bench.leaderboard import load_submissions
from badwam_bench.leaderboard.ranking import RANKED, rank_entries
from badwam_bench.results.metrics import paired
from badwam_bench.models import CHECKPOINT_DIR, ROBUST


def _numbers(entry: Any, base: Any) -> dict[str, Any]:
    """An entry's clean and per-track robust success on the board, and its overall McNemar p against ``base``."""
    robust = {track: {"value": entry.robust[track].value, "ci95": list(entry.robust[track].ci),
                      "weakest_attack": entry.robust[track].weakest, "rank": entry.rank[track]} for track in RANKED}
    test = paired(entry.robust["overall"].outcomes, base.robust["overall"].outcomes)
    protocol = entry.submission.data["protocol"]
    return {"protocol": f"leaderboard protocol v{protocol['version']} {protocol['name']}, eps {protocol['eps']}, "
                        f"per-episode worst case",
            "clean": entry.clean["value"], **robust,
            "versus_undefended": {"model": base.label, "overall": base.robust["overall"].value,
                                  "mcnemar_p": float(f"{test.p_value:.3g}")}}  # 3 significant digits, never 0


def _purifier_card(subs: list[Any], cards: Path) -> None:
    """The shipped purifier's numbers on every defended WAM's defense table, into its card."""
    tables = rank_entries(subs, "defense")
    per_model = {}
    for model, table in sorted(tables.items()):
        entries = {e.label: e for e in table.entries}
        if "purifier" in entries and "none" in entries:
            per_model[model] = _numbers(entries["purifier"], entries["none"])
    if not per_model:
        return
    card = json.loads((CHECKPOINT_DIR / "purifier.json").read_text())
    card["robust_success"] = {"command": "python benchmarks/robust_cards.py", "per_model": per_model}
    cards.mkdir(parents=True, exist_ok=True)
    (cards / "purifier.json").write_text(json.dumps(card, indent=1, sort_keys=True) + "\n")
    print("purifier: " + "; ".join(f"{m}: clean {n['clean']:.2f}, overall {n['overall']['value']:.2f}, "
                                   f"query {n['query']['value']:.2f} (rank {n['query']['rank']})"
                                   for m, n in per_model.items()))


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
        robust = {"command": f"python benchmarks/robust_cards.py --models {name}", **_numbers(entry, base)}
        robust["versus_undefended"]["model"] = card["variant"]
        card["robust_success"] = robust
        args.cards.mkdir(parents=True, exist_ok=True)
        (args.cards / f"{name}.json").write_text(json.dumps(card, indent=2, sort_keys=True) + "\n")
        print(f"{name}: clean {entry.clean['value']:.2f}, " + ", ".join(
            f"{t} {robust[t]['value']:.2f} (rank {robust[t]['rank']})" for t in RANKED)
            + f"; vs {card['variant']} p = {robust['versus_undefended']['mcnemar_p']:.2g}")
    _purifier_card(subs, args.cards)


if __name__ == "__main__":
    main()
