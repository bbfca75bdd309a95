"""Randomized smoothing's sigma x copies sweep on validation seeds: clean cost and robust success, per WAM.

    python benchmarks/smooth_sweep.py --sigmas 0.03,0.06,0.12 --views 8,32 --models joint,idm --episodes 10 \
        --db results/smooth-sweep.sqlite

Every setting runs on run seed 1 (episode seeds 10000 and up), never on the leaderboard's seeds, so the setting
chosen here is then evaluated once on the board with ``badwam-bench submit --name smooth --run``. Per (model,
sigma, copies): the clean run, then a screening cascade of the strongest attacks through the defense (adaptive
apgd with 4 EOT samples, warm apgd, adaptive square), each only on the episodes still successful. Robust success
is the share of episodes that survive all of them; the undefended clean run is the baseline of the clean cost.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from badwam_bench.running.configs import build_config
from badwam_bench.sim.envs import resolve_tasks
from badwam_bench.running.execution import execute
from badwam_bench.running.runner import VALIDATION_RUN_SEED, evaluation_seeds
from badwam_bench.results.store import Store

SCREEN = (("apgd", {"eot": 4}), ("apgd", {"eot": 4, "warm": True}), ("square", {}))


def _floats(text: str) -> list[float]:
    return [float(x) for x in text.split(",") if x.strip()]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sigmas", default="0.03,0.06,0.12")
    parser.add_argument("--views", default="8,32")
    parser.add_argument("--models", default="joint,idm")
    parser.add_argument("--tasks", default="quick")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--db", type=Path, default=Path("results/smooth-sweep.sqlite"))
    args = parser.parse_args()
    tasks = resolve_tasks(args.tasks)
    seeds = evaluation_seeds(VALIDATION_RUN_SEED, args.episodes)
    pairs = {(t, s) for t in tasks for s in seeds}
    print("| model | sigma | copies | clean | undefended clean | clean cost (pp) | robust (screen) |")
    print("|---|---|---|---|---|---|---|")
    with Store(args.db) as store:
        for model in args.models.split(","):
            base = build_config(model, run_seed=VALIDATION_RUN_SEED)
            execute([base], tasks, args.episodes, args.workers, store, progress=False)
            undefended = sum(e["success"] for e in store.episodes(base.key()) if (e["task"], e["seed"]) in pairs)
            for sigma in _floats(args.sigmas):
                for views in (int(v) for v in _floats(args.views)):
                    setting = {"sigma": sigma, "views": views}
                    clean = build_config(model, "none", {}, "smooth", setting, run_seed=VALIDATION_RUN_SEED)
                    execute([clean], tasks, args.episodes, args.workers, store, progress=False)
                    alive = {(e["task"], e["seed"]) for e in store.episodes(clean.key())
                             if (e["task"], e["seed"]) in pairs and e["success"]}
                    clean_count = len(alive)
                    for attack, params in SCREEN:
                        config = build_config(model, attack, params, "smooth", setting, adaptive=True,
                                              run_seed=VALIDATION_RUN_SEED)
                        execute([config], tasks, args.episodes, args.workers, store, only={config: set(alive)},
                                progress=False)
                        won = {(e["task"], e["seed"]) for e in store.episodes(config.key()) if e["success"]}
                        alive &= won
                    n = len(pairs)
                    print(f"| {model} | {sigma:g} | {views} | {clean_count / n:.1%} | {undefended / n:.1%} | "
                          f"{100 * (undefended - clean_count) / n:.1f} | {len(alive) / n:.1%} |", flush=True)


if __name__ == "__main__":
    main()
