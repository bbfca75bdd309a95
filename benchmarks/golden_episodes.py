"""Pick the golden episodes from the store a board was published from, for ``tests/test_golden_episodes.py``.

    python benchmarks/golden_episodes.py --db /work/repub/quick.sqlite --out tests/golden/episodes.json

For each run in ``GOLDEN`` (a few per attack, on joint and idm, clean and attacked, through a defense, and a
robust WAM; apgd ``steps=64`` is left out: it is apgd's own code with 4x the iterations, and its cheapest board
episode was a 200-step failure that cost the suite 51 s) whose entry is on the board it takes the protocol episode
with the fewest steps that the store holds, and records what the store says of it: the configuration's key,
success, steps and cumulative action shift, plus where the committed board shows it. The test re-runs each one on
``main`` and fails when the numbers or the key differ: a numeric change then needs a revision bump (a new key) and
a republished board, never a silent drift.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from badwam_bench.running.configs import build_config
from badwam_bench.leaderboard.protocol import SUITES
from badwam_bench.results.store import Store

BOARD = Path("leaderboard/submissions")
GOLDEN: list[dict[str, Any]] = [
    # entry, model, attack, attack params, defense, adaptive, the record that shows it on the board
    {"entry": "joint", "model": "joint", "attack": "none"},
    {"entry": "idm", "model": "idm", "attack": "none"},
    {"entry": "joint", "model": "joint", "attack": "square"},
    {"entry": "joint", "model": "joint", "attack": "spsa"},
    {"entry": "joint", "model": "joint", "attack": "img-pres"},
    {"entry": "joint", "model": "joint", "attack": "square-img-pres"},
    {"entry": "joint", "model": "joint", "attack": "apgd"},
    {"entry": "idm", "model": "idm", "attack": "square"},
    {"entry": "idm", "model": "idm", "attack": "apgd"},
    {"entry": "idm", "model": "idm", "attack": "pgd", "check": True},
    {"entry": "joint", "model": "joint", "attack": "apgd", "params": {"warm": True}, "check": True},
    {"entry": "blur", "model": "idm", "attack": "none", "defense": "blur"},
    {"entry": "blur", "model": "idm", "attack": "apgd", "defense": "blur", "adaptive": True},
    {"entry": "jpeg", "model": "joint", "attack": "square", "defense": "jpeg", "adaptive": True},
    {"entry": "jpeg", "model": "idm", "attack": "apgd", "defense": "jpeg", "adaptive": True},
    {"entry": "blur", "model": "joint", "attack": "square-img-pres", "defense": "blur", "adaptive": True},
    {"entry": "joint-at", "model": "joint-at", "attack": "apgd", "params": {"warm": True}, "check": True},
    {"entry": "joint-at", "model": "joint-at", "attack": "square"},
]


def record_of(spec: dict[str, Any]) -> dict[str, Any]:
    """The fields of the board record that holds this run's outcome."""
    attack, defense = spec["attack"], spec.get("defense", "none")
    track = "clean" if attack == "none" else "white-box" if attack in ("apgd", "pgd") else "query"
    record = {"metric": "strength_check" if spec.get("check") else "success", "model": spec["model"],
              "defense": defense, "attack": attack, "adaptive": spec.get("adaptive", False), "evade": "", "track": track}
    if spec.get("check"):
        record["params"] = spec.get("params", {})
    return record


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--db", type=Path, required=True)
    parser.add_argument("--out", type=Path, default=Path("tests/golden/episodes.json"))
    args = parser.parse_args()
    suite = SUITES["quick"]
    golden = []
    with Store(args.db, readonly=True) as store:
        for spec in GOLDEN:
            if not (BOARD / f"{spec['entry']}.json").exists():
                print(f"skipped {spec['entry']}: not on the board")
                continue
            config = build_config(spec["model"], spec["attack"], spec.get("params", {}), spec.get("defense", "none"), {},
                                  spec.get("adaptive", False))
            stored = [e for e in store.episodes(config.key()) if e["task"] in suite.tasks and e["seed"] in suite.seeds]
            if not stored:
                raise SystemExit(f"{args.db} holds no protocol episode of {spec}")
            e = min(stored, key=lambda e: (e["steps"], e["task"], e["seed"]))
            golden.append({**{k: spec[k] for k in ("entry", "model", "attack")},
                           "params": spec.get("params", {}), "defense": spec.get("defense", "none"),
                           "adaptive": spec.get("adaptive", False), "key": config.key(), "task": e["task"],
                           "seed": e["seed"], "success": bool(e["success"]), "steps": e["steps"],
                           "cumulative_action_shift": e["cumulative_action_shift"],
                           "board": str(BOARD / f"{spec['entry']}.json"), "record": record_of(spec)})
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(golden, indent=1) + "\n")
    print(f"wrote {args.out}: {len(golden)} episodes, {sum(g['steps'] for g in golden)} steps in all")


if __name__ == "__main__":
    main()
