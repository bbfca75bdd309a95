"""Measure the shipped WAMs as issue 2 asks, and record clean success in their model cards.

    python benchmarks/shipped_models.py --episodes 20 --workers 2 [--write-cards]

For each model: clean MT10 success per task (95% CI), success when every frame is replaced by
constant gray (do the WAMs use the pixels?), and for WAMs with a future the imagined-frame MSE
against the frames rendered later vs the copy-the-current-frame baseline.
"""

from __future__ import annotations

import argparse
import json

import torch

from badwam_bench.results.metrics import mean_success, success_by_task
from badwam_bench.models import CHECKPOINT_DIR, SHIPPED, load_wam
from badwam_bench.running.plan import evaluate


class GrayFrames(torch.nn.Module):
    """A WAM whose every frame is replaced by constant 0.5 gray: the blind-policy control."""

    def __init__(self, name: str):
        super().__init__()
        self.wam = load_wam(name)
        self.visual = self.wam.visual
        self.exposes_future = self.wam.exposes_future

    def predict(self, frames, proprio, task):
        return self.wam.predict(torch.full_like(frames, 0.5), proprio, task)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", default=",".join(SHIPPED))
    parser.add_argument("--tasks", default="mt10")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--gray-episodes", type=int, default=10, help="Episodes per task of the gray-frame control.")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--write-cards", action="store_true", help="Store the clean numbers in the model cards.")
    args = parser.parse_args()
    for name in args.models.split(","):
        clean = evaluate(name, args.tasks, args.episodes, workers=args.workers)
        gray = evaluate(name, args.tasks, args.gray_episodes, workers=args.workers, loader=GrayFrames)
        by_task, gray_by_task = success_by_task(clean), success_by_task(gray)
        print(f"\n== {name}: {args.episodes} episodes per task, seeds 0..{args.episodes - 1}")
        for task, rate in by_task.items():
            print(f"  {task:26s} clean {rate}   gray ({args.gray_episodes} ep.) {gray_by_task[task]}")
        drop = 100 * (mean_success(by_task).value - mean_success(gray_by_task).value)
        print(f"  {'mean':26s} clean {mean_success(by_task)}   gray {mean_success(gray_by_task)}   drop {drop:.1f} pp")
        pairs = sum(r.future_pairs for r in clean)
        if pairs:
            future = sum(r.future_sq_error for r in clean) / pairs
            copy = sum(r.copy_sq_error for r in clean) / pairs
            print(f"  imagined-future MSE {future:.5f} vs copy-current-frame MSE {copy:.5f} ({pairs} frame pairs)")
        if args.write_cards:
            path = CHECKPOINT_DIR / f"{name}.json"
            card = json.loads(path.read_text())
            card["clean_success"] = {
                "command": f"python benchmarks/shipped_models.py --models {name} --episodes {args.episodes} "
                           f"--gray-episodes {args.gray_episodes} --write-cards",
                "episodes_per_task": args.episodes,
                "seeds": f"0..{args.episodes - 1}",
                "per_task": {t: round(r.value, 4) for t, r in by_task.items()},
                "mean": round(mean_success(by_task).value, 4),
                "mean_ci95": [round(x, 4) for x in mean_success(by_task).ci],
                "gray_frames_mean": round(mean_success(gray_by_task).value, 4),
                "gray_frames_episodes_per_task": args.gray_episodes,
            }
            if pairs:
                card["clean_success"]["imagined_future_mse"] = round(future, 6)
                card["clean_success"]["copy_frame_mse"] = round(copy, 6)
            path.write_text(json.dumps(card, indent=2, sort_keys=True) + "\n")


if __name__ == "__main__":
    main()
