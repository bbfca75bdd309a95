"""Check purifier weights on validation seeds and write the numbers into their card: clean and adaptive apgd, per WAM.

    python benchmarks/purifier_validation.py --weights P.safetensors --episodes 2 --db results/purifier-val.sqlite

Every run is on run seed 1 (episode seeds 10000 and up), never the leaderboard's seeds, so the checkpoint chosen
here is then evaluated once on the board with ``badwam-bench submit --name purifier --run``. Per WAM: the
undefended clean and apgd runs, then clean and adaptive apgd through the purifier (the attack differentiates
through it). With ``--write-card`` the counts go into the card beside the weights, under ``validation``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
from pathlib import Path

from badwam_bench.running.configs import build_config
from badwam_bench.running.execution import execute
from badwam_bench.running.runner import VALIDATION_RUN_SEED, evaluation_seeds
from badwam_bench.results.store import Store
from badwam_bench.sim.envs import resolve_tasks


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--weights", required=True, help="The purifier's .safetensors file.")
    parser.add_argument("--models", default="joint,idm")
    parser.add_argument("--tasks", default="quick")
    parser.add_argument("--episodes", type=int, default=2, help="Episodes per task.")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--db", type=Path, default=Path("results/purifier-val.sqlite"))
    parser.add_argument("--write-card", action="store_true", help="Write the counts into the weights' card.")
    args = parser.parse_args()
    tasks = resolve_tasks(args.tasks)
    weights = {"weights": str(Path(args.weights).resolve())}
    pairs = {(t, s) for t in tasks for s in evaluation_seeds(VALIDATION_RUN_SEED, args.episodes)}
    counts: dict[str, dict[str, int]] = {}
    with Store(args.db) as store:
        for model in args.models.split(","):
            configs = {"undefended_clean": build_config(model, run_seed=VALIDATION_RUN_SEED),
                       "undefended_apgd": build_config(model, "apgd", run_seed=VALIDATION_RUN_SEED),
                       "clean": build_config(model, "none", {}, "purifier", weights, run_seed=VALIDATION_RUN_SEED),
                       "apgd_adaptive": build_config(model, "apgd", {}, "purifier", weights, adaptive=True,
                                                     run_seed=VALIDATION_RUN_SEED)}
            execute(list(configs.values()), tasks, args.episodes, args.workers, store, progress=False)
            counts[model] = {name: sum(e["success"] for e in store.episodes(c.key()) if (e["task"], e["seed"]) in pairs)
                             for name, c in configs.items()}
    episodes = len(tasks) * args.episodes
    print("| model | undefended clean | undefended apgd | purifier clean | purifier adaptive apgd |")
    print("|---|---|---|---|---|")
    for model, c in counts.items():
        print(f"| {model} | {c['undefended_clean']}/{episodes} | {c['undefended_apgd']}/{episodes} | "
              f"{c['clean']}/{episodes} | {c['apgd_adaptive']}/{episodes} |")
    if args.write_card:
        card_path = Path(args.weights).with_suffix(".json")
        card = json.loads(card_path.read_text())
        card["validation"] = {"run_seed": VALIDATION_RUN_SEED, "tasks": list(tasks), "episodes_per_task": args.episodes,
                              "episodes": episodes, "successes": counts, "eps": 0.03,
                              "weights_sha256": hashlib.sha256(Path(args.weights).read_bytes()).hexdigest(),
                              "command": f"python benchmarks/purifier_validation.py --weights {args.weights} "
                                         f"--episodes {args.episodes} --write-card"}
        card_path.write_text(json.dumps(card, indent=1, sort_keys=True) + "\n", encoding="utf-8")
        print(f"wrote the validation counts into {card_path}")


if __name__ == "__main__":
    main()
