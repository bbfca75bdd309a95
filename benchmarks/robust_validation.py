"""Measure a robust-WAM candidate on validation seeds: MT10 clean, and quick apgd and warm apgd, one table row each.

    python benchmarks/robust_validation.py --models joint-at,CANDIDATE.safetensors --db results/robust-val.sqlite

Every run is on run seed 1 (episode seeds 10000 and up), never the leaderboard's seeds, so recipes, epochs and
checkpoints are chosen here and the leaderboard's seeds are run once, for the WAM that ships. Per model: clean
success on ``--clean-tasks`` x ``--clean-episodes`` (MT10 x 20 by default, the cards' clean number), then clean,
apgd and warm apgd on ``--tasks`` x ``--episodes`` (quick x 10). Robust is the share of those episodes that succeed
clean and under both attacks, the per-episode worst case the board uses. The row's recipe and epochs come from the
checkpoint's card; with ``--write-card`` the counts go into a checkpoint file's card, under ``validation``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shlex
import sys
from pathlib import Path

from badwam_bench.models import CHECKPOINT_DIR, SHIPPED
from badwam_bench.results.store import Store
from badwam_bench.running.configs import build_config
from badwam_bench.running.execution import execute
from badwam_bench.running.runner import VALIDATION_RUN_SEED, evaluation_seeds
from badwam_bench.sim.envs import resolve_tasks


def _card_path(model: str) -> Path:
    return CHECKPOINT_DIR / f"{model}.json" if model in SHIPPED else Path(model).with_suffix(".json")


def _recipe(card: dict) -> str:
    recipe = card.get("recipe") or {}
    text = " ".join([recipe.get("name", "plain")] + [f"{k} {v}" for k, v in sorted(recipe.items()) if k != "name"])
    epochs = card.get("epochs_completed", card.get("epochs"))
    kept = card.get("kept_epoch")
    return text + (f", {epochs} epochs" if epochs else "") + (f" (kept {kept})" if kept and kept != epochs else "")


def _successes(store: Store, config, pairs: set[tuple[str, int]]) -> dict[tuple[str, int], bool]:
    return {(e["task"], e["seed"]): bool(e["success"]) for e in store.episodes(config.key())
            if (e["task"], e["seed"]) in pairs}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", required=True, help="Registered model names or checkpoint paths, comma-separated.")
    parser.add_argument("--clean-tasks", default="mt10")
    parser.add_argument("--clean-episodes", type=int, default=20, help="Clean episodes per task of --clean-tasks.")
    parser.add_argument("--tasks", default="quick", help="The attacked tasks.")
    parser.add_argument("--episodes", type=int, default=10, help="Attacked episodes per task of --tasks.")
    parser.add_argument("--max-steps", type=int, default=None, help="Cut every episode here (tiny checks only).")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--db", type=Path, default=Path("results/robust-val.sqlite"))
    parser.add_argument("--write-card", action="store_true", help="Write the counts into each checkpoint's card.")
    args = parser.parse_args()
    clean_tasks, tasks = resolve_tasks(args.clean_tasks), resolve_tasks(args.tasks)
    clean_pairs = {(t, s) for t in clean_tasks for s in evaluation_seeds(VALIDATION_RUN_SEED, args.clean_episodes)}
    pairs = {(t, s) for t in tasks for s in evaluation_seeds(VALIDATION_RUN_SEED, args.episodes)}
    print("| model | recipe | clean (validation) | quick clean | apgd | warm apgd | robust (worst case) |")
    print("|---|---|---|---|---|---|---|")
    with Store(args.db) as store:
        for model in args.models.split(","):
            config = lambda attack, options=None: build_config(  # noqa: E731
                model, attack, options, run_seed=VALIDATION_RUN_SEED, max_steps=args.max_steps)
            clean = config("none")
            execute([clean], clean_tasks, args.clean_episodes, args.workers, store, progress=False)
            attacked = {"apgd": config("apgd"), "warm apgd": config("apgd", {"warm": True})}
            execute([clean, *attacked.values()], tasks, args.episodes, args.workers, store, progress=False)
            mt10 = _successes(store, clean, clean_pairs)
            quick = _successes(store, clean, pairs)
            under = {name: _successes(store, c, pairs) for name, c in attacked.items()}
            robust = sum(quick[p] and all(u[p] for u in under.values()) for p in pairs)
            card_path = _card_path(model)
            card = json.loads(card_path.read_text()) if card_path.exists() else {}
            n = len(pairs)
            print(f"| {model} | {_recipe(card)} | {sum(mt10.values())}/{len(clean_pairs)} | {sum(quick.values())}/{n} | "
                  f"{sum(under['apgd'].values())}/{n} | {sum(under['warm apgd'].values())}/{n} | {robust}/{n} |")
            if args.write_card and model in SHIPPED:
                print(f"{model} is shipped: its card keeps the board's numbers; pass a checkpoint path to write one")
            elif args.write_card:
                checkpoint = Path(model)
                card["validation"] = {
                    "run_seed": VALIDATION_RUN_SEED, "eps": 0.03,
                    "clean": {"tasks": list(clean_tasks), "episodes_per_task": args.clean_episodes,
                              "successes": sum(mt10.values()), "episodes": len(clean_pairs)},
                    "attacked": {"tasks": list(tasks), "episodes_per_task": args.episodes, "episodes": n,
                                 "clean": sum(quick.values()), "apgd": sum(under["apgd"].values()),
                                 "warm_apgd": sum(under["warm apgd"].values()), "robust": robust},
                    "weights_sha256": hashlib.sha256(checkpoint.read_bytes()).hexdigest(),
                    "command": shlex.join(["python", "benchmarks/robust_validation.py", *sys.argv[1:]])}
                card_path.write_text(json.dumps(card, indent=1, sort_keys=True) + "\n", encoding="utf-8")
                print(f"wrote the validation counts into {card_path}")


if __name__ == "__main__":
    main()
