"""Expert demonstrations: Meta-World's scripted policies on demo seeds, cached as one .npz per task.

The experts come from ``badwam_bench.sim.experts``: Meta-World's, with two documented fixes (peg-insert-side, reach).

Executed actions carry seeded Gaussian noise while the label is always the expert's clean
action (DART-style), so the cloned policy sees - and learns to correct - small deviations.
"""

from __future__ import annotations

import os
import zipfile
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

import numpy as np
from tqdm import tqdm

from badwam_bench.sim.envs import DEMO_SEED_BASE, VISUAL, Episode, VisualSpec, check_rendering
from badwam_bench.errors import BadInputError
from badwam_bench.sim.experts import expert_policy, expert_version
from badwam_bench.paths import check_replaceable, replacing

FRAME_EVERY = 2
"""Frames are recorded every second step: neighbouring frames are near-duplicates."""
EXECUTION_NOISE = 0.1
"""Std of the noise added to executed (not labelled) expert actions."""


def default_cache_dir() -> Path:
    """``$BADWAM_CACHE`` or ``~/.cache/badwam-bench``: regenerated data, never committed."""
    return Path(os.environ.get("BADWAM_CACHE", Path.home() / ".cache" / "badwam-bench"))


def demo_path(cache: Path, task: str, visual: VisualSpec = VISUAL) -> Path:
    """Where a task's demos live; the visual-spec version is part of the path."""
    return cache / "demos" / visual.version / f"{task}.npz"


@dataclass
class Demo:
    """One successful expert episode: recorded frames plus every step's state and clean action."""

    frames: np.ndarray  # uint8 [T', V, h, w, 3], steps 0, FRAME_EVERY, ...
    proprio: np.ndarray  # float32 [T, 4]
    privileged: np.ndarray  # float32 [T, 6]
    actions: np.ndarray  # float32 [T, 4] clean expert labels


def run_expert(task: str, seed: int, visual: VisualSpec = VISUAL) -> Demo | None:
    """Roll out the scripted expert with execution noise, rendering ``visual``; None if it does not succeed."""
    policy = expert_policy(task)
    rng = np.random.default_rng([seed, 7])
    frames, proprio, privileged, actions = [], [], [], []
    with Episode(task, seed, visual) as ep:
        while not ep.done:
            if ep.steps % FRAME_EVERY == 0:
                frames.append(ep.render_uint8())
            label = np.clip(policy.get_action(ep.raw_obs), -1, 1).astype(np.float32)
            proprio.append(ep.proprio)
            privileged.append(ep.privileged)
            actions.append(label)
            ep.step(label + rng.normal(0, EXECUTION_NOISE, size=label.shape))
        if not ep.success:
            return None
    return Demo(np.stack(frames), np.stack(proprio), np.stack(privileged), np.stack(actions))


def _collect_task_chunk(args: tuple[str, list[int], VisualSpec]) -> tuple[str, list[Demo]]:
    task, seeds, visual = args
    import warnings

    warnings.filterwarnings("ignore")
    return task, [d for d in (run_expert(task, s, visual) for s in seeds) if d is not None]


def collect(tasks: tuple[str, ...], demos_per_task: int, cache: Path, workers: int = 2,
            visual: VisualSpec = VISUAL) -> dict[str, int]:
    """Collect ``demos_per_task`` seeds per task (successful ones kept) rendered with ``visual``; write the cache files."""
    if demos_per_task < 1:
        raise BadInputError(f"demos per task must be >= 1, got {demos_per_task}")
    check_rendering()
    for task in tasks:  # every cache file refused before any expert runs
        check_replaceable(demo_path(cache, task, visual), "--cache")
    chunk = 5
    jobs = [
        (task, list(range(DEMO_SEED_BASE + i, DEMO_SEED_BASE + min(i + chunk, demos_per_task))), visual)
        for task in tasks
        for i in range(0, demos_per_task, chunk)
    ]
    results: dict[str, list[Demo]] = {t: [] for t in tasks}
    with get_context("spawn").Pool(min(workers, len(jobs))) as pool:  # never more processes than jobs
        bar = tqdm(total=len(tasks) * demos_per_task, desc="demos", unit="ep")
        for job, (task, demos) in zip(jobs, pool.imap(_collect_task_chunk, jobs)):  # imap keeps seed order
            results[task].extend(demos)
            bar.update(len(job[1]))
        bar.close()
    for task in tasks:
        write_demos(demo_path(cache, task, visual), results[task], task, visual)
    return {task: len(demos) for task, demos in results.items()}


def write_demos(path: Path, demos: list[Demo], task: str, visual: VisualSpec = VISUAL) -> None:
    """Write ``task``'s demos as one flat .npz, atomically (a temp file renamed into place)."""
    if not demos:
        raise BadInputError(f"no successful expert demos for {path.stem}")
    steps = [len(d.actions) for d in demos]
    flat = {
        "frames": np.concatenate([d.frames for d in demos]),
        "frame_episode": np.concatenate([np.full(len(d.frames), i) for i, d in enumerate(demos)]),
        "proprio": np.concatenate([d.proprio for d in demos]),
        "privileged": np.concatenate([d.privileged for d in demos]),
        "actions": np.concatenate([d.actions for d in demos]),
        "episode_steps": np.asarray(steps),
        "visual_version": np.asarray(visual.version),
        "expert": np.asarray(expert_version(task)),
    }
    with replacing(path) as tmp:
        np.savez(tmp, **flat)


def load_demos(path: Path, visual: VisualSpec = VISUAL) -> list[Demo]:
    """Read a task's demo cache rendered with ``visual``; a missing, truncated, foreign-spec or stale-expert file is a one-line error."""
    if not path.exists():
        raise BadInputError(f"demo cache {path} not found; run `badwam-bench collect` first")
    try:
        with np.load(path) as z:
            data = {k: z[k] for k in z.files}
        steps = data["episode_steps"]
        frame_episode = data["frame_episode"]
        if str(data["visual_version"]) != visual.version:
            raise BadInputError(f"demo cache {path} has visual spec {data['visual_version']}, need {visual.version}")
        expert = str(data["expert"]) if "expert" in data else "stock"
        if expert != expert_version(path.stem):
            raise BadInputError(f"demo cache {path} was labelled by the {expert!r} expert, need {expert_version(path.stem)!r}; "
                                f"re-run `badwam-bench collect --tasks {path.stem}`")
    except (zipfile.BadZipFile, KeyError, ValueError, OSError, EOFError) as exc:
        if isinstance(exc, BadInputError):
            raise
        raise BadInputError(f"demo cache {path} is empty, truncated or corrupt ({type(exc).__name__}); re-run `badwam-bench collect`") from None
    bounds = np.concatenate([[0], np.cumsum(steps)])
    demos = []
    for i in range(len(steps)):
        s = slice(bounds[i], bounds[i + 1])
        demos.append(Demo(data["frames"][frame_episode == i], data["proprio"][s], data["privileged"][s], data["actions"][s]))
    if not demos:
        raise BadInputError(f"demo cache {path} holds no demos; re-run `badwam-bench collect`")
    return demos
