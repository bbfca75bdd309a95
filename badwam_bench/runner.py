"""Closed-loop evaluation: episodes run in lockstep so every replan is one batched WAM query.

At each replan all live episodes render their views, the WAM is queried once for the whole batch,
and each episode executes the first ``EXECUTED_STEPS`` actions of its chunk.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import asdict, dataclass
from multiprocessing import get_context
from typing import Callable, Iterable

import numpy as np
import torch
from tqdm import tqdm

from badwam_bench.envs import DEMO_SEED_BASE, Episode, resolve_tasks
from badwam_bench.errors import BadInputError
from badwam_bench.models import EXECUTED_STEPS, WAM, composite_small, load_wam


@dataclass
class EpisodeResult:
    """Outcome of one closed-loop episode, plus imagination-quality sums for WAMs with a future."""

    task: str
    seed: int
    success: bool
    steps: int
    replans: int
    future_sq_error: float = 0.0
    copy_sq_error: float = 0.0
    future_pairs: int = 0
    render_seconds: float = 0.0
    model_seconds: float = 0.0
    physics_seconds: float = 0.0


def evaluation_seeds(run_seed: int, episodes: int) -> list[int]:
    """Episode seeds for a run: ``run_seed * 10_000 + e``; always below the demo seed range."""
    if episodes < 1:
        raise BadInputError(f"episodes must be >= 1, got {episodes}")
    if run_seed < 0 or episodes > 10_000 or (run_seed + 1) * 10_000 > DEMO_SEED_BASE:
        raise BadInputError(f"seed must be in 0..{DEMO_SEED_BASE // 10_000 - 1} and episodes <= 10000, got seed {run_seed}")
    return [run_seed * 10_000 + e for e in range(episodes)]


def run_episodes(wam: WAM, task_seeds: list[tuple[str, int]]) -> list[EpisodeResult]:
    """Run the given (task, seed) episodes in lockstep with one batched query per replan."""
    episodes = [Episode(task, seed) for task, seed in task_seeds]
    composites: list[list[torch.Tensor]] = [[] for _ in episodes]
    futures: list[list[torch.Tensor]] = [[] for _ in episodes]
    clock = np.zeros((len(episodes), 3))  # render, model (batch share), physics seconds
    try:
        while True:
            live = [i for i, ep in enumerate(episodes) if not ep.done]
            if not live:
                break
            views = []
            for i in live:
                t0 = time.perf_counter()
                views.append(episodes[i].render())
                clock[i, 0] += time.perf_counter() - t0
            frames = torch.from_numpy(np.stack(views))
            proprio = torch.from_numpy(np.stack([episodes[i].proprio for i in live]))
            t0 = time.perf_counter()
            with torch.inference_mode():
                actions, future = wam.predict(frames, proprio, [episodes[i].task for i in live])
                current = composite_small(frames)
            clock[live, 1] += (time.perf_counter() - t0) / len(live)
            for j, i in enumerate(live):
                composites[i].append(current[j])
                if future is not None:
                    futures[i].append(future[j])
                t0 = time.perf_counter()
                for a in actions[j, :EXECUTED_STEPS].numpy():
                    if episodes[i].step(a):
                        break
                clock[i, 2] += time.perf_counter() - t0
        return [_result(ep, composites[i], futures[i], clock[i]) for i, ep in enumerate(episodes)]
    finally:
        for ep in episodes:
            ep.close()


def _result(ep: Episode, composites: list[torch.Tensor], futures: list[torch.Tensor], clock: np.ndarray) -> EpisodeResult:
    """Compare each imagined frame with the frame rendered k replans later, and with copying the current one."""
    render_s, model_s, physics_s = map(float, clock)
    result = EpisodeResult(ep.task, ep.seed, ep.success, ep.steps, len(composites),
                           render_seconds=render_s, model_seconds=model_s, physics_seconds=physics_s)
    for r, future in enumerate(futures):
        for k in range(future.shape[0]):
            if r + k + 1 < len(composites):
                actual = composites[r + k + 1]
                result.future_sq_error += float(((future[k] - actual) ** 2).mean())
                result.copy_sq_error += float(((composites[r] - actual) ** 2).mean())
                result.future_pairs += 1
    return result


def run_episode(wam: WAM, task: str, seed: int) -> EpisodeResult:
    """One closed-loop episode of ``wam`` on (task, seed)."""
    return run_episodes(wam, [(task, seed)])[0]


def _worker(job: tuple[Callable[[str], WAM], str, list[tuple[str, int]]]) -> list[dict]:
    warnings.filterwarnings("ignore")
    torch.set_num_threads(1)
    loader, model, task_seeds = job
    return [asdict(r) for r in run_episodes(loader(model), task_seeds)]


def evaluate(model: str, tasks: Iterable[str] | str, episodes: int, seed: int = 0, workers: int = 2,
             progress: bool = True, loader: Callable[[str], WAM] = load_wam) -> list[EpisodeResult]:
    """Clean closed-loop evaluation of a WAM on every (task, evaluation seed), spread over processes.

    ``loader`` turns the model name into the queried object inside each worker (picklable; a
    wrapper such as a gray-frame control can stand in for ``load_wam``).
    """
    if workers < 1:
        raise BadInputError(f"workers must be >= 1, got {workers}")
    task_list = resolve_tasks(tasks if isinstance(tasks, str) else list(tasks))
    load_wam(model)  # fail fast, in the parent, on a bad name or file
    seeds = evaluation_seeds(seed, episodes)
    per_job = max(1, min(len(seeds), 10))
    jobs = [(loader, model, [(t, s) for s in seeds[i : i + per_job]])
            for t in task_list for i in range(0, len(seeds), per_job)]
    results: list[EpisodeResult] = []
    bar = tqdm(total=len(task_list) * len(seeds), desc=f"{model}", unit="ep", disable=not progress)
    if workers == 1:
        for job in jobs:
            results.extend(EpisodeResult(**r) for r in _worker(job))
            bar.update(len(job[2]))
    else:
        with get_context("spawn").Pool(workers) as pool:
            for job, rows in zip(jobs, pool.imap(_worker, jobs)):
                results.extend(EpisodeResult(**r) for r in rows)
                bar.update(len(job[2]))
    bar.close()
    return results
