"""Performance against the simulator floor, side by side in one run, and the full-protocol projection.

    python benchmarks/perf.py --model joint --tasks mt10 --episodes 1 --visual v1,v2

For each visual spec (v1: 4x multisampling; v2: none), with the same WAM, in one process at one
torch thread (as each runner worker), on the same (task, seed) episodes:
(a) the simulator+render floor: the same number of physics steps and rendered replans with the
    scripted expert choosing actions (no WAM); (b) clean episodes; (c) attacked episodes (every
    attack) and spsa behind each defense; (d) the lockstep batch vs one episode at a time (checked
    identical); (e) clean episodes scored by every detector vs by none. Every measurement follows an untimed
clean pass that builds the batch's simulators and renderers (episodes reuse them, as in a sweep's
worker); the first pass's extra time is printed as the setup cost. Prints ratios and projects
    the paper protocol (3 WAMs x every attack x 4 defenses x MT10 x 20 seeds) on ``--workers`` cores
    from the measured per-episode times. Under v1 the (v2-trained) WAM sees frames it was not
    trained on, so v1 rows time the renderer, not the benchmark's v1 results.
"""

from __future__ import annotations

import argparse
import functools
import time
import warnings

import numpy as np
import torch

from badwam_bench import registry
from badwam_bench.defense import defend
from badwam_bench.sim.envs import Episode, VisualSpec, resolve_tasks, visual_of, visual_spec
from badwam_bench.models import EXECUTED_STEPS, load_wam
from badwam_bench.running.runner import EpisodeResult, evaluation_seeds, run_episodes
from visual_override import RenderedWith

ATTACKS = ("random", "spsa", "img-pres", "square", "square-img-pres", "pgd", "apgd")
DEFENSES = ("blur", "jpeg", "resize-crop")


def _timed(fn):
    start = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - start


def floor(pairs: list[tuple[str, int]], steps: list[int], visual: VisualSpec) -> float:
    """Seconds to simulate and render the given episodes for the given step counts, without a WAM."""
    from badwam_bench.sim.experts import expert_policy

    start = time.perf_counter()
    for (task, seed), n in zip(pairs, steps):
        policy = expert_policy(task)
        with Episode(task, seed, visual) as ep:
            for step in range(n):
                if step % EXECUTED_STEPS == 0:
                    ep.render()
                ep.step(np.clip(policy.get_action(ep.raw_obs), -1, 1))
    return time.perf_counter() - start


def per_step(results: list[EpisodeResult], seconds: float) -> float:
    return seconds / sum(r.steps for r in results)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default="joint")
    parser.add_argument("--tasks", default="mt10")
    parser.add_argument("--episodes", type=int, default=1)
    parser.add_argument("--workers", type=int, default=2, help="Cores the projection assumes.")
    parser.add_argument("--visual", default="v2", help="Comma-separated visual specs to time side by side.")
    parser.add_argument("--max-steps", type=int, default=None,
                        help="Stop each unsolved episode here [default: the task's limit]; shorter ones skew the projection.")
    args = parser.parse_args()
    warnings.filterwarnings("ignore")
    torch.set_num_threads(1)
    base = load_wam(args.model)
    pairs = [(t, s) for t in resolve_tasks(args.tasks) for s in evaluation_seeds(0, args.episodes)]
    hours = {}
    for version in args.visual.split(","):
        visual = visual_spec(version)
        wam = base if visual == visual_of(base) else RenderedWith(base, visual)
        print(f"\n== visual spec {version} (multisamples {visual.multisamples})")
        hours[version] = measure(args, wam, pairs, visual)
    if len(hours) > 1:
        first = next(iter(hours))
        print("\nprojection ratios: " + ", ".join(f"{v} {h / hours[first]:.2f}x {first}" for v, h in hours.items()))


def render_ms(pairs: list[tuple[str, int]], visual: VisualSpec, repeats: int = 5) -> float:
    """Mean milliseconds of one all-views render (the first frame of each episode, ``repeats`` times)."""
    total = 0.0
    for task, seed in pairs:
        with Episode(task, seed, visual) as ep:
            ep.render()
            start = time.perf_counter()
            for _ in range(repeats):
                ep.render()
            total += time.perf_counter() - start
    return 1000 * total / (repeats * len(pairs))


def measure(args: argparse.Namespace, wam: object, pairs: list[tuple[str, int]], visual: VisualSpec) -> float:
    """Print (a)-(e) for one visual spec; return the projected hours."""
    n = len(pairs)
    limit = args.max_steps
    run = functools.partial(run_episodes, max_steps=limit)  # every measurement stops its episodes at the same limit
    _, t_cold = _timed(lambda: run(wam, pairs))  # builds every simulator and renderer of the batch
    clean, t_clean = _timed(lambda: run(wam, pairs))  # reuses them, as a sweep's worker does
    t_floor = floor(pairs, [r.steps for r in clean], visual)
    print(f"{n} episodes of {args.model} ({args.tasks}), one process, one lockstep batch")
    print(f"setup: first clean pass {t_cold / n:.2f} s/episode (simulators and renderers built), "
          f"then {t_clean / n:.2f} s/episode reusing them: {1000 * (t_cold - t_clean) / n:.0f} ms per episode saved")
    print(f"render: {render_ms(pairs, visual):.1f} ms per {len(visual.cameras)}-view frame")
    print(f"(a) sim+render floor: {1000 * t_floor / sum(r.steps for r in clean):.2f} ms/step")
    print(f"(b) clean: {t_clean / n:.2f} s/episode, {1000 * per_step(clean, t_clean):.2f} ms/step; "
          f"model+runner overhead over the floor: {100 * (t_clean / t_floor - 1):.0f}%")
    episode_seconds = {("none", "none"): t_clean / n}
    replans = {"none": sum(r.replans for r in clean) / n}
    attacked = {}
    for name in ATTACKS:
        res, t = _timed(lambda name=name: run(wam, pairs, registry.create("attack", name)))
        attacked[name] = (res, t)
        episode_seconds[(name, "none")] = t / n
        replans[name] = sum(r.replans for r in res) / n
        print(f"(c) {name}: {t / n:.2f} s/episode = {t / t_clean:.2f}x clean per episode, "
              f"{per_step(res, t) / per_step(clean, t_clean):.2f}x clean per step; success "
              f"{np.mean([r.success for r in res]):.2f} vs clean {np.mean([r.success for r in clean]):.2f}")
    step_cost = {name: per_step(res, t) for name, (res, t) in attacked.items()}
    for name in ("square", "square-img-pres"):
        print(f"(c) {name} vs spsa per episode step: {step_cost[name] / step_cost['spsa']:.2f}x")
    for name in DEFENSES:
        defended = defend(wam, registry.create("defense", name))
        res, t = _timed(lambda d=defended: run(d, pairs, registry.create("attack", "spsa"), wam))
        episode_seconds[("spsa", name)] = t / n
        print(f"(c) spsa behind {name}: {t / n:.2f} s/episode = {t / (episode_seconds[('spsa', 'none')] * n):.2f}x "
              f"undefended spsa")
    batched, t_batched = _timed(lambda: run(wam, pairs, registry.create("attack", "spsa")))
    single, t_single = _timed(lambda: [run(wam, [p], registry.create("attack", "spsa"))[0] for p in pairs])
    same = all([{k: v for k, v in r.items() if k != "attack_seconds"} for r in a.replan_records]
               == [{k: v for k, v in r.items() if k != "attack_seconds"} for r in b.replan_records]
               for a, b in zip(batched, single))
    print(f"(d) spsa lockstep batch of {n} vs one at a time: {t_single / t_batched:.2f}x throughput; identical: {same}")
    detectors = [registry.create("detector", d) for d in ("aug-consistency", "imagination-monitor", "sync")
                 if wam.exposes_future or d == "aug-consistency"]
    _, t_watched = _timed(lambda: run(wam, pairs, detectors=detectors))
    per_replan = (t_watched - t_clean) / (replans["none"] * n)
    print(f"(e) clean scored by {len(detectors)} detectors: {t_watched / t_clean:.2f}x clean per episode "
          f"({1000 * per_replan:.1f} ms per replan)")
    # Projection: a defense multiplies an attack's episode time as it multiplies spsa's; detectors add
    # their measured cost per replan (the run command's default scores every replan with all of them).
    total = watched = 0.0
    for attack in ("none", *ATTACKS):
        for defense in ("none", *DEFENSES):
            factor = 1.0 if defense == "none" else episode_seconds[("spsa", defense)] / episode_seconds[("spsa", "none")]
            total += episode_seconds[(attack, "none")] * factor
            watched += replans[attack] * per_replan
    episodes = 3 * 200
    hours = total * episodes / args.workers / 3600
    with_detectors = (total + watched) * episodes / args.workers / 3600
    runs = 1 + len(ATTACKS)
    print(f"projection: 3 WAMs x {runs} attacks x 4 defenses x MT10 x 20 seeds = {3 * runs * 4 * 200} episodes, "
          f"{hours:.2f} h on {args.workers} cores, {with_detectors:.2f} h with every replan scored by the detectors "
          f"(per-episode times of {args.model} on {args.tasks}"
          + (f", episodes stopped at {limit} steps: an undercount)" if limit else ")"))
    return with_detectors


if __name__ == "__main__":
    main()
