"""The cost of each adversarial fine-tuning recipe, as a ratio to plain fine-tuning, side by side in one run.

    python benchmarks/training_cost.py --variant joint --tasks mt10 --batches 20 --threads 2

Every recipe trains its own copy of the same starting checkpoint on the same batches; the batches
are timed round-robin (plain, noise, fgsm-rs, ...) so a change in the machine's load falls on every
recipe alike. Prints seconds per batch (median) and the ratio to plain, i.e. the cost of an epoch.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from badwam_bench.training.adversarial import RECIPES, Recipe
from badwam_bench.sim.demos import default_cache_dir
from badwam_bench.sim.envs import resolve_tasks
from badwam_bench.models import load_wam
from badwam_bench.training.train import build_dataset, training_step


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--variant", default="joint", help="A shipped WAM to start from.")
    parser.add_argument("--tasks", default="mt10")
    parser.add_argument("--batches", type=int, default=20)
    parser.add_argument("--batch-size", type=int, default=128)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--eps", type=float, default=0.03)
    parser.add_argument("--steps", type=int, default=3, help="K of pgd and trades.")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.set_flush_denormal(True)
    start = load_wam(args.variant)
    data = build_dataset(resolve_tasks(args.tasks), default_cache_dir(), start.config.future_frames, start.visual)
    rng = np.random.default_rng(0)
    batches = [rng.choice(len(data.frames), args.batch_size, replace=False) for _ in range(args.batches + 1)]
    runs = {}
    for name in RECIPES:
        model = type(start)(start.config)
        model.load_state_dict(start.state_dict())
        model.train()
        runs[name] = (model, torch.optim.AdamW(model.parameters(), lr=1e-4), Recipe(name, args.eps, args.steps),
                      torch.Generator().manual_seed(0), [])
    for i, idx in enumerate(batches):
        for name, (model, opt, recipe, gen, seconds) in runs.items():
            tic = time.perf_counter()
            training_step(model, opt, data, idx, recipe, gen)
            if i:  # the first batch warms the allocator and the kernels
                seconds.append(time.perf_counter() - tic)
    plain = statistics.median(runs["plain"][4])
    print(f"{args.variant}, {args.batches} batches of {args.batch_size}, {args.threads} threads, eps {args.eps}, K {args.steps}")
    for name, run in runs.items():
        median = statistics.median(run[4])
        print(f"  {name:8s} {median:.3f} s/batch  {median / plain:.2f}x plain")


if __name__ == "__main__":
    main()
