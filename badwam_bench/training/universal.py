"""Fitting a universal perturbation offline (``badwam-bench universal``), for the ``universal`` attack to replay.

The delta is fitted on the frames a WAM sees in its own clean closed-loop rollouts, on training
seeds (``UNIVERSAL_SEED_BASE`` and up by default, never an evaluation seed), to maximize the mean
action objective over all of them: by signed gradient ascent (white-box) or by Square-style random
search on the mean objective (black-box, one batched query over the frame set per step). One delta
for the task set, or with ``per_task`` one per task; either way it is fixed before evaluation.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from badwam_bench.attacks.square import SquareAttack, window_fraction
from badwam_bench.attacks.universal import CARD_KEY, SHARED
from badwam_bench.sim.envs import DEMO_SEED_BASE
from badwam_bench.errors import BadInputError
from badwam_bench.paths import replacing

UNIVERSAL_SEED_BASE = 2_000_000
"""Default first seed of the rollouts a delta is fitted on: above the evaluation seeds (0..999 999) and the demos'."""
METHODS = ("gradient", "square")
CHUNK = 256
"""Frames per forward pass while fitting (bounds memory; the objective is a mean, so chunking changes nothing)."""


@dataclass
class FrameSet:
    """The clean inputs of every replan of the training rollouts, and the clean chunks the WAM answered."""

    frames: torch.Tensor  # [N, V, 3, h, w]
    proprio: torch.Tensor  # [N, 4]
    tasks: list[str]
    reference: torch.Tensor  # [N, H, A]


def parse_seeds(text: str) -> list[int]:
    """``START..END`` (inclusive) or comma-separated seeds; an evaluation seed (below the demo range) is refused."""
    text = text.strip()
    span = re.fullmatch(r"(\d+)\.\.(\d+)", text)
    if span and not 0 <= int(span.group(2)) - int(span.group(1)) < 10_000:  # before the list: one line, not a MemoryError
        raise BadInputError(f"--train-seeds {text!r}: give 1..10000 seeds")
    try:
        seeds = list(range(int(span.group(1)), int(span.group(2)) + 1)) if span else [int(s) for s in text.split(",")]
    except ValueError:
        raise BadInputError(f"--train-seeds {text!r}: give START..END or comma-separated integers") from None
    if not seeds or len(seeds) > 10_000:
        raise BadInputError(f"--train-seeds {text!r}: give 1..10000 seeds")
    repeated = sorted({s for s in seeds if seeds.count(s) > 1})
    if repeated:
        raise BadInputError(f"--train-seeds {text!r} repeats seed {repeated[0]}; give each seed once")
    overlap = [s for s in seeds if s < DEMO_SEED_BASE]
    if overlap:
        raise BadInputError(f"--train-seeds {text!r} overlaps the evaluation seeds 0..{DEMO_SEED_BASE - 1} (first: "
                            f"{overlap[0]}); fit on seeds from {DEMO_SEED_BASE} up, for example "
                            f"{UNIVERSAL_SEED_BASE}..{UNIVERSAL_SEED_BASE + 9}")
    return seeds


def collect_frames(wam: Any, tasks: tuple[str, ...], seeds: list[int], run_seed: int = 0) -> FrameSet:
    """Run clean closed-loop episodes of ``wam`` on every (task, seed) and keep every replan's inputs and answer."""
    from badwam_bench.running.runner import run_episodes

    frames, proprio, names = [], [], []
    for task in tasks:
        run_episodes(wam, [(task, s) for s in seeds], run_seed=run_seed,
                     on_replan=lambda r: (frames.append(r.clean), proprio.append(r.proprio), names.append(r.task)))
    stacked, state = torch.stack(frames), torch.stack(proprio)
    with torch.no_grad():  # not inference mode: the fit differentiates expressions that use the reference
        reference = torch.cat([wam.predict(stacked[i:i + CHUNK], state[i:i + CHUNK], names[i:i + CHUNK])[0]
                               for i in range(0, len(names), CHUNK)])
    return FrameSet(stacked, state, names, reference)


def mean_objective(wam: Any, attack: SquareAttack, data: FrameSet, delta: torch.Tensor, grad: bool = False,
                   ) -> tuple[float, torch.Tensor | None]:
    """The attack's action objective averaged over every frame with ``delta`` added, and its gradient if ``grad``."""
    delta = delta.detach().requires_grad_(grad)
    total, n = 0.0, len(data.tasks)
    gradient = torch.zeros_like(delta) if grad else None
    for i in range(0, n, CHUNK):
        rows = slice(i, i + CHUNK)
        with torch.enable_grad() if grad else torch.inference_mode():
            adv = (data.frames[rows] + attack.confine(delta.expand_as(data.frames[rows]))).clamp(0.0, 1.0)
            actions, _ = wam.predict(adv, data.proprio[rows], data.tasks[rows])
            j = attack.action_objective(actions, data.reference[rows]).sum()
            if grad:
                (g,) = torch.autograd.grad(j, delta)
                gradient += g
        total += float(j.detach())
    return total / n, None if gradient is None else gradient / n


def fit_gradient(wam: Any, attack: SquareAttack, data: FrameSet, steps: int, rng: np.random.Generator,
                 ) -> tuple[torch.Tensor, float]:
    """Signed gradient ascent on the mean objective from a uniform start (D_act has no gradient at zero), step
    ``eps/4`` decaying linearly to ``eps/40``; the best iterate."""
    eps = attack.eps
    start = rng.uniform(-eps, eps, size=tuple(data.frames.shape[1:])).astype(np.float32)
    delta = attack.confine(torch.from_numpy(start))
    best, best_j = delta.clone(), mean_objective(wam, attack, data, delta)[0]
    for k in range(steps):
        j, g = mean_objective(wam, attack, data, delta, grad=True)
        if j > best_j:
            best, best_j = delta.clone(), j
        size = eps / 4 * (1 - k / steps) + eps / 40 * (k / steps)
        delta = attack.confine((delta + size * g.sign()).clamp(-eps, eps))
    j = mean_objective(wam, attack, data, delta)[0]
    return (delta, j) if j > best_j else (best, best_j)


def fit_square(wam: Any, attack: SquareAttack, data: FrameSet, steps: int, rng: np.random.Generator,
               ) -> tuple[torch.Tensor, float]:
    """Square Attack's random search on the mean objective: each of ``steps`` queries rewrites one window."""
    eps = attack.eps
    views, channels, h, w = data.frames.shape[1:]
    stripes = rng.choice([-eps, eps], size=(views, channels, 1, w)).astype(np.float32)
    best = attack.confine(torch.from_numpy(stripes).expand(views, channels, h, w).clone())
    best_j = mean_objective(wam, attack, data, best)[0]
    reference_frame = data.frames[0]
    for k in range(1, steps):
        delta = best.clone()
        attack._propose(delta, reference_frame, rng, window_fraction(attack.p_init, k, steps))
        j = mean_objective(wam, attack, data, delta)[0]
        if j > best_j:
            best, best_j = delta, j
    return best, best_j


def fit(wam: Any, data: FrameSet, eps: float, region: str, views: str, target: str, method: str, steps: int,
        per_task: bool, seed: int) -> tuple[dict[str, torch.Tensor], dict[str, float]]:
    """The deltas by task (or ``SHARED``) and each one's mean training objective."""
    if method not in METHODS:
        raise BadInputError(f"unknown universal method {method!r}; valid: {', '.join(METHODS)}")
    attack = SquareAttack(eps=eps, region=region, views=views, target=target)
    attack.check(wam, "the model")
    groups = sorted(set(data.tasks)) if per_task else [SHARED]
    deltas, objectives = {}, {}
    for key in groups:
        rows = [i for i, t in enumerate(data.tasks) if key in (SHARED, t)]
        part = FrameSet(data.frames[rows], data.proprio[rows], [data.tasks[i] for i in rows], data.reference[rows])
        rng = np.random.default_rng([seed, groups.index(key)])
        deltas[key], objectives[key] = (fit_gradient(wam, attack, part, steps, rng) if method == "gradient"
                                        else fit_square(wam, attack, part, steps, rng))
    return deltas, objectives


def save_delta(path: Path, deltas: dict[str, torch.Tensor], card: dict[str, Any]) -> None:
    """Write the deltas and their card in one safetensors file, atomically (a stopped run leaves no partial file)."""
    from safetensors.torch import save_file

    with replacing(path) as tmp:
        save_file({f"delta/{k}": v.contiguous() for k, v in deltas.items()}, str(tmp),
                  metadata={CARD_KEY: json.dumps(card, sort_keys=True)})
