"""Runner performance, side by side in one run: attacked vs clean episode time, batched vs one-at-a-time.

    python benchmarks/runner_speed.py --model joint --tasks quick --episodes 2

(1) mean wall time per episode, clean vs each attack, on the same (task, seed) episodes;
(2) the same attacked episodes run in lockstep batches vs one episode at a time, in one process:
    the throughput ratio, and a check that both give identical numbers.
"""

from __future__ import annotations

import argparse
import time

import torch

from badwam_bench import registry
from badwam_bench.envs import resolve_tasks
from badwam_bench.models import load_wam
from badwam_bench.runner import evaluation_seeds, run_episodes


def _timed(fn):
    start = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="joint")
    parser.add_argument("--tasks", default="quick")
    parser.add_argument("--episodes", type=int, default=2)
    parser.add_argument("--attacks", default="spsa,pgd")
    args = parser.parse_args()
    torch.set_num_threads(1)
    wam = load_wam(args.model)
    pairs = [(t, s) for t in resolve_tasks(args.tasks) for s in evaluation_seeds(0, args.episodes)]
    clean, t_clean = _timed(lambda: run_episodes(wam, pairs))
    steps_clean = sum(r.steps for r in clean)
    print(f"{len(pairs)} episodes of {args.model}, one process, lockstep batch of {len(pairs)}")
    print(f"clean: {t_clean / len(pairs):.2f} s/episode, {1000 * t_clean / steps_clean:.2f} ms/step")
    timed = {}
    for name in args.attacks.split(","):
        attacked, t_att = timed[name] = _timed(lambda name=name: run_episodes(wam, pairs, registry.create("attack", name)))
        steps = sum(r.steps for r in attacked)
        print(f"{name}: {t_att / len(pairs):.2f} s/episode ({t_att / t_clean:.2f}x clean per episode), "
              f"{1000 * t_att / steps:.2f} ms/step ({(t_att / steps) / (t_clean / steps_clean):.2f}x clean per step)")
    name = args.attacks.split(",")[0]
    batched, t_batched = timed[name]
    single, t_single = _timed(lambda: [run_episodes(wam, [p], registry.create("attack", name))[0] for p in pairs])
    same = [(r.success, r.steps, r.cumulative_action_shift) for r in batched] == \
           [(r.success, r.steps, r.cumulative_action_shift) for r in single]
    print(f"{name} batched vs one-at-a-time: {t_single / t_batched:.2f}x throughput; identical results: {same}")


if __name__ == "__main__":
    main()
