"""DAgger with an attacker: the states an attacked WAM drifts into, labelled by the scripted expert.

Offline adversarial training only sees the states of the expert's own demos; under attack the WAM
leaves them. Here the WAM acts on attacked frames (online, as in ``run``) while the expert labels
every state it visits. The episodes are stored in the demo format, so ``train --extra-demos`` adds
them to the training set: the frames are the clean renders (the training recipe perturbs them), and
a frame's action-chunk target is the expert's labels at the next H visited states (the WAM's own
path, relabelled: the usual DAgger approximation to the expert's chunk from that state).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from badwam_bench.attacks import Attack, AttackBatch
from badwam_bench.sim.demos import FRAME_EVERY, Demo, demo_path, write_demos
from badwam_bench.sim.envs import DEMO_SEED_BASE, Episode, to_float_frames
from badwam_bench.sim.experts import expert_policy
from badwam_bench.models import EXECUTED_STEPS
from badwam_bench.paths import check_replaceable
from badwam_bench.running.runner import replan_rng

DAGGER_SEED_BASE = DEMO_SEED_BASE + 100_000
"""Attacked rollouts start from seeds disjoint from the demos' and the evaluation's."""


def attacked_rollout(wam: Any, attack: Attack, task: str, seed: int) -> tuple[Demo, bool]:
    """One episode of ``wam`` acting on ``attack``'s frames, with the expert's label at every visited state; its success."""
    policy = expert_policy(task)
    frames, proprio, privileged, labels = [], [], [], []
    chunk: np.ndarray = np.zeros((0, 4), np.float32)
    replan = 0
    with Episode(task, seed, wam.visual) as ep:
        while not ep.done:
            if ep.steps % FRAME_EVERY == 0 or ep.steps % EXECUTED_STEPS == 0:
                view = ep.render_uint8()
                if ep.steps % FRAME_EVERY == 0:
                    frames.append(view)
            if ep.steps % EXECUTED_STEPS == 0:
                clean = torch.from_numpy(to_float_frames(view))[None]
                state = torch.from_numpy(ep.proprio)[None]
                with torch.inference_mode():
                    reference, future = wam.predict(clean, state, [task])
                batch = AttackBatch(clean, state, [task], reference, future, [replan_rng(0, task, seed, replan)],
                                    [(task, seed)], [replan], [-(-ep.max_steps // EXECUTED_STEPS)])
                chunk = attack.perturb(wam, batch).actions[0, :EXECUTED_STEPS].numpy()
                replan += 1
            proprio.append(ep.proprio)
            privileged.append(ep.privileged)
            labels.append(np.clip(policy.get_action(ep.raw_obs), -1, 1).astype(np.float32))
            ep.step(chunk[ep.steps % EXECUTED_STEPS])
        success = ep.success
    attack.end_episode((task, seed))
    return Demo(np.stack(frames), np.stack(proprio), np.stack(privileged), np.stack(labels)), success


def collect_attacked(wam: Any, attack: Attack, tasks: tuple[str, ...], episodes: int, cache: Path) -> dict[str, float]:
    """``episodes`` attacked rollouts per task into ``cache`` (demo format); each task's success rate under attack."""
    for task in tasks:  # every cache file refused before any rollout
        check_replaceable(demo_path(cache, task, wam.visual), "--cache")
    rates = {}
    bar = tqdm(total=len(tasks) * episodes, desc="attacked rollouts", unit="ep")
    for task in tasks:
        rollouts, successes = [], 0
        for i in range(episodes):
            demo, success = attacked_rollout(wam, attack, task, DAGGER_SEED_BASE + i)
            rollouts.append(demo)
            successes += success
            bar.update(1)
        write_demos(demo_path(cache, task, wam.visual), rollouts, task, wam.visual)
        rates[task] = successes / episodes
    bar.close()
    return rates
