"""Clean closed-loop speed: episodes per minute on this machine and where the time goes.

    python benchmarks/clean_speed.py --model joint --episodes 4 --workers 2 --visual v1,v2

Prints episodes/minute (wall clock, all workers) and the share of per-episode time spent
rendering, in the WAM and in physics (measured inside the runner), for each visual spec in turn
(the same WAM; under a spec it was not trained on it times the renderer, not a benchmark result).
"""

from __future__ import annotations

import argparse
import time

from badwam_bench.sim.envs import VISUAL, resolve_tasks, visual_spec
from badwam_bench.models import load_wam
from badwam_bench.running.plan import evaluate
from visual_override import V1Loader


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="joint")
    parser.add_argument("--tasks", default="mt10")
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--visual", default=VISUAL.version, help="Comma-separated visual specs (v1 and the current one).")
    args = parser.parse_args()
    tasks = resolve_tasks(args.tasks)
    for version in args.visual.split(","):
        if version not in (VISUAL.version, "v1"):
            visual_spec(version)
            raise SystemExit(f"--visual takes v1 and {VISUAL.version}, got {version}")
        loader = V1Loader() if version == "v1" and load_wam(args.model).visual.version != "v1" else load_wam
        print(f"== visual spec {version}")
        report(args, tasks, loader)


def report(args: argparse.Namespace, tasks: tuple[str, ...], loader: object) -> None:
    """One timed clean evaluation and its time split."""
    start = time.perf_counter()
    results = evaluate(args.model, tasks, args.episodes, workers=args.workers, progress=False, loader=loader)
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
