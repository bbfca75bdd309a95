"""Running configurations over (task, seed) episodes: validation, batching into jobs, and the executors.

``execute`` skips what the store already holds, runs the rest as fixed lockstep batches in this
process, a local process pool or Ray, and writes every result from this process alone. Ctrl-C stops
at the next finished batch at the latest, so what is stored is whole and a rerun resumes.
"""

from __future__ import annotations

import gc
import logging
import os
import resource
import signal
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterable, Iterator
from contextlib import closing, contextmanager
from dataclasses import asdict
from multiprocessing import get_context
from typing import Any

import torch
from tqdm import tqdm

from badwam_bench import registry
from badwam_bench.attacks import AttackBatch, checked_perturb
from badwam_bench.running.claims import Claims
from badwam_bench.defense import defend
from badwam_bench.detection import Observation, run_detector
from badwam_bench.sim.envs import MT50, check_rendering, resolve_tasks
from badwam_bench.errors import BadInputError, PluginError, raised_by_plugin
from badwam_bench.models import check_prediction, load_wam, query
from badwam_bench.running.configs import RunConfig, check_trained_tasks
from badwam_bench.running.identity import cached_model
from badwam_bench.running.provenance import scores_key
from badwam_bench.running.runner import (
    ATTACKER,
    DETECTOR,
    DETECTOR_QUERIES,
    EpisodeResult,
    bind_rngs,
    evaluation_seeds,
    replan_rng,
    run_episodes,
    shared_visual,
)


def _worker(job: Job) -> tuple[RunConfig, list[dict], Usage]:
    """One job's episodes, and (process id, peak memory in MiB so far) of the process that ran them."""
    warnings.filterwarnings("ignore")
    torch.set_num_threads(1)
    loader, config, task_seeds = job
    try:
        executed, attacked = build_pipeline(config, loader)
        results = run_episodes(executed, task_seeds, config.plugins.attack, attacked, config.run_seed,
                               list(config.plugins.detectors), max_steps=config.max_steps)
    except BadInputError as exc:
        if isinstance(exc, PluginError) or not raised_by_plugin(exc):
            raise
        # A pool sends back the error without the plugin's exception it hides: say here that it came from a plugin.
        exc.__suppress_context__ = False
        raise PluginError(*exc.args) from exc
    return config, [asdict(r) for r in results], (os.getpid(), resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)


Usage = tuple[int, float]
GROWTH_MIB = 256.0
"""A worker whose peak memory grows by more than this across jobs of one configuration is reported as leaking:
jobs of one configuration are the same work, so an honest worker's peak is flat after the first."""


def memory_report(usage: dict[tuple[int, str], list[float]]) -> list[str]:
    """The run summary's memory lines: each worker's peak, and a warning for one whose peak grew across the jobs of
    one configuration (``usage``: (process id, configuration key) -> peak after each of those jobs, in MiB)."""
    if not usage:
        return []
    peaks: dict[int, float] = {}
    for (pid, _), seen in usage.items():
        peaks[pid] = max(peaks.get(pid, 0.0), *seen)
    lines = [f"peak memory per worker process: {', '.join(f'{v:.0f}' for v in peaks.values())} MiB"]
    for (pid, _), seen in usage.items():
        if seen[-1] - seen[0] > GROWTH_MIB:
            lines.append(f"warning: worker {pid}'s peak memory grew from {seen[0]:.0f} to {seen[-1]:.0f} MiB over "
                         f"{len(seen)} jobs of one configuration; a plugin may be leaking memory")
    return lines


def build_pipeline(config: RunConfig, loader: Callable[[str], Any] = load_wam) -> tuple[Any, Any]:
    """(executed model, attacked model): the defense wraps the executed one, and the attacked one only when adaptive."""
    base = cached_model(loader, config.model)
    source = cached_model(loader, config.attack_source) if config.attack_source else base
    defense = config.plugins.defense
    executed = defend(base, defense)
    attacked = defend(source, defense) if config.adaptive else source
    return executed, attacked


def validate(config: RunConfig, loader: Callable[[str], Any] = load_wam) -> None:
    """Fail fast, before any episode or store write, on a bad model, attack, defense, detector or combination.

    The defense and detectors are tried once on a gray observation, so a plugin that raises or
    answers with the wrong shape is reported before anything is written.
    """
    check_rendering()
    attack = config.plugins.attack
    executed, attacked = build_pipeline(config, loader)
    visual = shared_visual(executed, attacked)
    attack.check(attacked, config.attack_source or config.model)
    if attack.penalty is not None:
        attack.penalty.check(attacked, config.attack_source or config.model, attack.needs_gradients)
    detectors = list(config.plugins.detectors)
    for detector in detectors:
        detector.check(executed, config.model)
    frames = torch.full((1, len(visual.cameras), 3, visual.size, visual.size), 0.5)
    proprio = torch.zeros(1, 4)
    task = MT50[0]
    bind_rngs(executed, [replan_rng(config.run_seed, task, 0, 0, DETECTOR_QUERIES)])
    with torch.inference_mode():
        actions, future = query(executed, frames, proprio, [task])
    check_prediction(config.model, executed, actions, future, 1)
    seen = Observation(frames, proprio, [task], actions, future, [replan_rng(config.run_seed, task, 0, 0, DETECTOR)])
    for detector in detectors:
        run_detector(detector, executed, seen)
    if not registry.is_builtin("attack", config.attack):
        try_attack(config, attack, attacked, frames, proprio, task)


def try_attack(config: RunConfig, attack: Any, attacked: Any, frames: torch.Tensor, proprio: torch.Tensor,
                task: str) -> None:
    """One replan of an attack on the gray observation, its answer checked like every replan's, so an attack that
    raises or leaves its eps-ball is refused before anything is written (``validate`` tries third-party ones only:
    built-ins have their tests; ``badwam-bench check`` tries any)."""
    bind_rngs(attacked, [replan_rng(config.run_seed, task, 0, 0, ATTACKER)])
    with torch.inference_mode():
        reference, future = query(attacked, frames, proprio, [task])
    key = ("validation", task)
    batch = AttackBatch(frames, proprio, [task], reference, future, [replan_rng(config.run_seed, task, 0, 0)], [key], [0], [1])
    checked_perturb(attack, attacked, batch)
    attack.end_episode(key)


EXECUTORS = ("local", "ray")


def execute(configs: list[RunConfig], tasks: Iterable[str] | str, episodes: int, workers: int = 2,
            store: Any | None = None, progress: bool = True, loader: Callable[[str], Any] = load_wam,
            batch_size: int = 10, executor: str = "local", address: str | None = None,
            zero_shot: bool = False, only: dict[RunConfig, set[tuple[str, int]]] | None = None,
            bar: Any = None, validated: bool = False) -> dict[RunConfig, list[EpisodeResult]]:
    """Run every configuration on every (task, evaluation seed) not yet in ``store``, over processes or Ray.

    Jobs are fixed lockstep batches of up to ``batch_size`` episodes; the forward pass is
    batch-invariant, so how episodes are grouped never changes a number. Results always come back
    to this process, which alone writes the store. A task outside a model's training tasks is
    refused unless ``zero_shot``. ``only`` restricts a configuration to some of its episodes (a
    cascade's survivors); ``bar`` is a progress bar to advance instead of a new one; ``validated``
    says the caller already ran ``validate`` and the task check on every configuration. With a store,
    episodes are claimed first (``claims.py``): those another live run is computing are waited for, not
    run twice, and are not in the returned results.
    """
    if executor not in EXECUTORS:
        raise BadInputError(f"unknown executor {executor!r}; valid: {', '.join(EXECUTORS)}")
    if workers < 1:
        raise BadInputError(f"workers must be >= 1, got {workers}")
    if batch_size < 1:
        raise BadInputError(f"batch size must be >= 1, got {batch_size}")
    task_list = resolve_tasks(tasks if isinstance(tasks, str) else list(tasks))
    for config in configs if not validated else ():
        check_trained_tasks(config, task_list, zero_shot)
        validate(config, loader)
    results: dict[RunConfig, list[EpisodeResult]] = {c: [] for c in configs}
    keys = {c: c.key() for c in configs}  # hash each checkpoint once, before any episode runs
    detectors = {c: tuple(scores_key(d) for d in c.plugins.detectors) for c in configs}
    wanted = {}
    for config in configs:
        seeds = evaluation_seeds(config.run_seed, episodes)
        done = set()
        if store is not None:
            store.add_config(keys[config], config.describe())
            done = store.done(keys[config], detectors[config])
        wanted[config] = [(t, s) for s in seeds for t in task_list
                          if (t, s) not in done and (only is None or config not in only or (t, s) in only[config])]
    own_bar = bar is None
    if own_bar:
        bar = tqdm(total=sum(len(p) for p in wanted.values()), desc="episodes", unit="ep", disable=not progress)

    def collect(config: RunConfig, rows: list[dict]) -> None:
        for row in rows:
            if store is not None:
                store.write_episode(keys[config], row)
            results[config].append(EpisodeResult(**row))
            bar.update(1)

    usage: dict[tuple[int, str], list[float]] = {}

    def run(todo: dict[RunConfig, list[tuple[str, int]]]) -> None:
        jobs = [(loader, c, pairs[i : i + batch_size]) for c, pairs in todo.items() for i in range(0, len(pairs), batch_size)]
        pooled = executor == "local" and workers > 1 and len(jobs) > 1  # the pool branch of _run_jobs
        stopped = False
        with _sigint_flag() as interrupted, closing(_run_jobs(jobs, workers, executor, address)) as finished:
            try:
                for config, rows, (pid, peak) in finished:
                    collect(config, rows)
                    usage.setdefault((pid, keys[config]), []).append(peak)
                    if interrupted:
                        raise KeyboardInterrupt
            except KeyboardInterrupt:
                if not pooled:
                    # In process, the traceback keeps a renderer that Ctrl-C cut off mid-construction alive until the
                    # exit, which skips its destructor (it would print a traceback of its own).
                    raise
                stopped = True
        if stopped:
            # The interrupted pool is shut down but still reachable through cycles; collecting it now releases its
            # queues' semaphores, which the exit after an interrupt (no interpreter teardown) would leave behind for
            # multiprocessing's resource tracker to warn about. This process renders nothing when it uses a pool.
            gc.collect()
            raise KeyboardInterrupt

    try:
        if store is None:
            run(wanted)
        else:
            with Claims(store.path) as claims:
                _run_claimed(store, claims, keys, detectors, wanted, run, bar)
    finally:
        if own_bar:
            bar.close()  # before any interruption message, not at interpreter exit
    if progress and own_bar:  # a caller's bar (a cascade's stages) makes the caller the one that summarizes
        for line in memory_report(usage):
            print(line, file=sys.stderr)
    return {c: sorted(r, key=lambda e: (e.task, e.seed)) for c, r in results.items()}


WAIT_SECONDS = 2.0
"""How often a run that waits on another run's episodes looks at the store again."""


def _run_claimed(store: Any, claims: Claims, keys: dict[RunConfig, str], detectors: dict, wanted: dict,
                 run: Callable[[dict], None], bar: Any) -> None:
    """Run the wanted episodes this run can claim; wait for those another live run is computing, and run any whose
    owner stopped, until every wanted episode is in the store."""
    while True:
        mine, theirs = {}, {}
        for config, pairs in wanted.items():
            mine[config], theirs[config] = store.claim(claims, keys[config], pairs, detectors[config])
            bar.update(len(pairs) - len(mine[config]) - len(theirs[config]))  # finished by another run meanwhile
        run({c: p for c, p in mine.items() if p})
        wanted = {c: p for c, p in theirs.items() if p}
        if not wanted:
            return
        bar.set_postfix_str("waiting for another run's episodes")
        time.sleep(WAIT_SECONDS)


Job = tuple[Callable[[str], Any], RunConfig, list[tuple[str, int]]]


@contextmanager
def _sigint_flag() -> Iterator[list[bool]]:
    """Ctrl-C raises KeyboardInterrupt and also leaves a mark that ``execute`` checks after every job.

    An interrupt that lands inside a C callback or a destructor (a renderer's, PyOpenGL's) is printed
    and swallowed by Python; the mark still stops the run at the next finished job.
    """
    mark: list[bool] = []
    if threading.current_thread() is not threading.main_thread():  # only the main thread may set handlers
        yield mark
        return

    def handler(signum: int, frame: Any) -> None:
        mark.append(True)
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield mark
    finally:
        signal.signal(signal.SIGINT, previous)


@contextmanager
def _caller_state_kept() -> Iterator[None]:
    """Run a worker in this process without leaving its settings behind: the caller's warning filters and torch
    thread count come back afterwards (a pool worker's process keeps them, which is the point there)."""
    threads = torch.get_num_threads()
    try:
        with warnings.catch_warnings():
            yield
    finally:
        torch.set_num_threads(threads)


def _ignore_sigint() -> None:
    """Pool workers leave Ctrl-C to the driver, which stops cleanly and says how to resume."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _run_jobs(jobs: list[Job], workers: int, executor: str, address: str | None) -> Iterator[tuple[RunConfig, list[dict], Usage]]:
    """Each job's results as it finishes, from this process, a local process pool, or Ray."""
    if executor == "ray":
        yield from _ray_jobs(jobs, workers, address)
    elif workers == 1 or len(jobs) <= 1:
        for job in jobs:
            with _caller_state_kept():
                result = _worker(job)
            yield result
    else:
        with get_context("spawn").Pool(min(workers, len(jobs)), initializer=_ignore_sigint) as pool:
            yield from pool.imap_unordered(_worker, jobs)


def _ray_jobs(jobs: list[Job], workers: int, address: str | None) -> Iterator[tuple[RunConfig, list[dict], Usage]]:
    """Jobs as Ray tasks (one CPU each) on a cluster (``address``) or a local instance of ``workers`` CPUs."""
    try:
        import ray
    except ImportError:
        raise BadInputError("--executor ray needs Ray: pip install 'badwam-bench[ray]'") from None
    started = not ray.is_initialized()
    if started:
        try:
            ray.init(address=address, num_cpus=None if address else workers, include_dashboard=False,
                     log_to_driver=False, logging_level=logging.ERROR, configure_logging=False)
        except (ConnectionError, ValueError, RuntimeError) as exc:
            raise BadInputError(f"cannot connect to Ray at {address!r}: {exc}".splitlines()[0]) from None
    task = ray.remote(num_cpus=1, max_retries=0)(_worker)
    pending = [task.remote(job) for job in jobs]
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            for ref in done:
                try:
                    yield ray.get(ref)
                except ray.exceptions.RayTaskError as exc:
                    cause = exc.cause if isinstance(exc.cause, BadInputError) else None
                    if cause is None:
                        raise
                    raise (PluginError if isinstance(cause, PluginError) else BadInputError)(str(cause)) from None
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
        if started:
            ray.shutdown()
