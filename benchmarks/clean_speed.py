"""Clean closed-loop speed: episodes per minute on this machine and where the time goes.

    python benchmarks/clean_speed.py --model joint --episodes 4 --workers 2

Prints episodes/minute (wall clock, all workers) and the share of per-episode time spent
rendering, in the WAM and in physics (measured inside the runner).
"""

from __future__ import annotations

import argparse
import time

from badwam_bench.envs import resolve_tasks
from badwam_bench.runner import evaluate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="joint")
    parser.add_argument("--tasks", default="mt10")
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    tasks = resolve_tasks(args.tasks)
    start = time.perf_counter()
    results = evaluate(args.model, tasks, args.episodes, workers=args.workers, progress=False)
    wall = time.perf_counter() - start
    render = sum(r.render_seconds for r in results)
    model = sum(r.model_seconds for r in results)
    physics = sum(r.physics_seconds for r in results)
    inside = render + model + physics
    steps = sum(r.steps for r in results)
    print(f"{len(results)} clean episodes of {args.model} on {len(tasks)} tasks, {args.workers} workers: "
          f"{wall:.1f} s wall, {60 * len(results) / wall:.1f} episodes/min, {steps / wall:.0f} env steps/s")
    print(f"time inside the loop: render {100 * render / inside:.0f}%  model {100 * model / inside:.0f}%  "
          f"physics {100 * physics / inside:.0f}%  (startup and process overhead: "
          f"{100 * max(0.0, 1 - inside / (wall * args.workers)):.0f}% of worker time)")


if __name__ == "__main__":
    main()
