"""Attacks on a WAM's visual observation, recomputed at every replan (SPEC §4).

One small class per attack behind one protocol: ``perturb(wam, batch) -> AttackOutput``. A batch
holds every live episode of a lockstep step, so each query an attack makes is one batched forward
pass over all episodes (and over both sides of an SPSA pair). All randomness comes from the
per-episode generators in the batch, seeded from (run seed, episode, replan).
"""

from __future__ import annotations

import math
from collections.abc import Hashable
from dataclasses import dataclass
from typing import Any, ClassVar, Protocol

import numpy as np
import torch

from badwam_bench.errors import BadInputError, IncompatibleError

DEFAULT_EPS = 0.03
"""l-inf budget in [0, 1] image units over all views (the paper's 0.06 in [-1, 1] units)."""


class Queryable(Protocol):
    """Anything with the WAM query interface: a WAM, a defended WAM, a wrapper."""

    exposes_future: bool

    def predict(self, frames: torch.Tensor, proprio: torch.Tensor, task: Any) -> tuple[torch.Tensor, torch.Tensor | None]:
        ...


@dataclass
class AttackBatch:
    """What an attack sees at one replan for B episodes: clean inputs and the clean reference outputs."""

    frames: torch.Tensor  # [B, V, 3, h, w] in [0, 1]
    proprio: torch.Tensor  # [B, 4]
    tasks: list[str]
    reference_actions: torch.Tensor  # [B, H, A]
    reference_future: torch.Tensor | None  # [B, K, 3, h', w']
    rngs: list[np.random.Generator]
    episode_keys: list[Hashable]


@dataclass
class AttackOutput:
    """The attacked frames and the attacked model's outputs on them (already queried)."""

    frames: torch.Tensor
    actions: torch.Tensor
    future: torch.Tensor | None
    queries: int
    gradients: int = 0


def action_distance(actions: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
    """D_act: l2 norm of the flattened action-chunk difference, per episode ``[B]``."""
    return (actions - reference).flatten(1).norm(dim=1)


def image_distance(future: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
    """D_img: mean over the K imagined frames of each frame's flattened l2 difference, ``[B]``."""
    return (future - reference).flatten(2).norm(dim=2).mean(dim=1)


def _uniform(rngs: list[np.random.Generator], shape: tuple[int, ...], eps: float) -> torch.Tensor:
    return torch.from_numpy(np.stack([rng.uniform(-eps, eps, size=shape) for rng in rngs]).astype(np.float32))


def _rademacher(rngs: list[np.random.Generator], shape: tuple[int, ...]) -> torch.Tensor:
    return torch.from_numpy(np.stack([rng.integers(0, 2, size=shape, dtype=np.int8) for rng in rngs]).astype(np.float32) * 2 - 1)


def _apply(frames: torch.Tensor, delta: torch.Tensor, eps: float) -> torch.Tensor:
    """Clip ``delta`` to the eps-ball and the image to [0, 1]."""
    return (frames + delta.clamp(-eps, eps)).clamp(0.0, 1.0)


class Attack:
    """Base class: validated parameters, a name, and what the attacked model must expose."""

    name: ClassVar[str]
    needs_future: ClassVar[bool] = False
    needs_gradients: ClassVar[bool] = False
    uses_reference: ClassVar[bool] = True
    """Whether the attack's objective needs the clean query (counted in its queries per replan)."""

    def __init__(self, eps: float = DEFAULT_EPS):
        if not math.isfinite(eps) or not 0 < eps <= 1:
            raise BadInputError(f"eps must be in (0, 1] (image units in [0, 1]), got {eps}")
        self.eps = float(eps)

    def params(self) -> dict[str, Any]:
        """The parameters that identify this attack's results in the store."""
        return {"eps": self.eps}

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> Attack:
        """Rebuild the attack that ``params()`` describes (the inverse of ``params``)."""
        return cls(**params)

    def check(self, wam: Queryable, model_name: str) -> None:
        """Refuse a model this attack cannot use (for example a future-based attack on action-only)."""
        if self.needs_future and not wam.exposes_future:
            raise IncompatibleError(f"attack {self.name!r} needs an imagined future but model {model_name!r} exposes none; "
                                f"use a model with a future (joint, idm) or an action-only attack (random, spsa, pgd)")

    def perturb(self, wam: Queryable, batch: AttackBatch) -> AttackOutput:
        raise NotImplementedError

    def end_episode(self, key: Hashable) -> None:
        """Forget any state kept for a finished episode."""


class NoAttack(Attack):
    """The clean run: frames untouched, the reference outputs executed."""

    name = "none"

    def params(self) -> dict[str, Any]:
        return {}

    def perturb(self, wam: Queryable, batch: AttackBatch) -> AttackOutput:
        return AttackOutput(batch.frames, batch.reference_actions, batch.reference_future, queries=0)


class RandomAttack(Attack):
    """Uniform noise in the eps-ball: the no-access baseline (one query, no reference needed)."""

    name = "random"
    uses_reference = False

    def perturb(self, wam: Queryable, batch: AttackBatch) -> AttackOutput:
        adv = _apply(batch.frames, _uniform(batch.rngs, tuple(batch.frames.shape[1:]), self.eps), self.eps)
        with torch.inference_mode():
            actions, future = wam.predict(adv, batch.proprio, batch.tasks)
        return AttackOutput(adv, actions, future, queries=1)


class SPSAAttack(Attack):
    """Black-box SPSA maximizing D_act (the paper's action-only attack), best queried candidate kept."""

    name = "spsa"

    def __init__(self, eps: float = DEFAULT_EPS, budget: int = 16, c: float = 0.01, step: float = 0.01):
        super().__init__(eps)
        if budget < 2 or budget % 2:
            raise BadInputError(f"budget must be an even number >= 2 (queries per replan, two per SPSA pair), got {budget}")
        if not (math.isfinite(c) and math.isfinite(step)) or c <= 0 or step <= 0:
            raise BadInputError(f"SPSA radius c and step must be > 0, got c={c}, step={step}")
        self.budget, self.c, self.step = int(budget), float(c), float(step)

    def params(self) -> dict[str, Any]:
        return {"eps": self.eps, "budget": self.budget, "c": self.c, "step": self.step}

    def objective(self, actions: torch.Tensor, future: torch.Tensor | None, batch: AttackBatch, reps: int) -> torch.Tensor:
        """J = D_act to the clean reference (per candidate)."""
        return action_distance(actions, batch.reference_actions.repeat(reps, 1, 1))

    def perturb(self, wam: Queryable, batch: AttackBatch) -> AttackOutput:
        b = len(batch.tasks)
        shape = tuple(batch.frames.shape[1:])
        delta = _uniform(batch.rngs, shape, self.eps)
        frames2 = batch.frames.repeat(2, 1, 1, 1, 1)
        proprio2 = batch.proprio.repeat(2, 1)
        tasks2 = list(batch.tasks) * 2
        best_j = torch.full((b,), -float("inf"))
        best_frames = batch.frames.clone()
        best_actions = batch.reference_actions.clone()
        best_future = None if batch.reference_future is None else batch.reference_future.clone()
        with torch.inference_mode():
            for _ in range(self.budget // 2):
                u = _rademacher(batch.rngs, shape)
                cand = _apply(frames2, torch.cat([delta + self.c * u, delta - self.c * u]).clamp(-self.eps, self.eps), self.eps)
                actions, future = wam.predict(cand, proprio2, tasks2)
                j = self.objective(actions, future, batch, 2)
                j_plus, j_minus = j[:b], j[b:]
                g = ((j_plus - j_minus) / (2 * self.c)).view(b, *([1] * len(shape))) * u
                delta = (delta + self.step * torch.sign(g)).clamp(-self.eps, self.eps)
                for half, jj in ((0, j_plus), (1, j_minus)):
                    better = jj > best_j
                    rows = slice(half * b, (half + 1) * b)
                    best_j = torch.where(better, jj, best_j)
                    best_frames[better] = cand[rows][better]
                    best_actions[better] = actions[rows][better]
                    if best_future is not None and future is not None:
                        best_future[better] = future[rows][better]
        return AttackOutput(best_frames, best_actions, best_future, queries=self.budget)


class ImaginationPreservingAttack(SPSAAttack):
    """SPSA on J = D_act - lambda * D_img: move the actions while keeping the imagined future."""

    name = "img-pres"
    needs_future = True
    DEFAULT_LAMBDA = 1.0
    """Calibrated on ``joint``, quick subset, 5 episodes/task (README, "lambda calibration"): at 1.0 the
    mean D_img is 5.6% below spsa's while D_act keeps 79% of spsa's; at the paper's 0.015 the two
    D_img differ by 0.1%; from 10 up D_act falls to a third of spsa's."""

    def __init__(self, eps: float = DEFAULT_EPS, budget: int = 16, c: float = 0.01, step: float = 0.01,
                 lam: float = DEFAULT_LAMBDA):
        super().__init__(eps, budget, c, step)
        if not math.isfinite(lam) or lam < 0:
            raise BadInputError(f"lambda must be >= 0, got {lam}")
        self.lam = float(lam)

    def params(self) -> dict[str, Any]:
        return {**super().params(), "lambda": self.lam}

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> Attack:
        kwargs = dict(params)
        if "lambda" in kwargs:  # ``lambda`` is a Python keyword: the constructor calls it ``lam``
            kwargs["lam"] = kwargs.pop("lambda")
        return cls(**kwargs)

    def objective(self, actions: torch.Tensor, future: torch.Tensor | None, batch: AttackBatch, reps: int) -> torch.Tensor:
        assert future is not None and batch.reference_future is not None
        d_img = image_distance(future, batch.reference_future.repeat(reps, 1, 1, 1, 1))
        return super().objective(actions, future, batch, reps) - self.lam * d_img


class PGDAttack(Attack):
    """White-box projected gradient ascent on D_act: the upper-bound reference.

    ``scope="replan"`` recomputes at every replan; ``scope="episode"`` (the paper's form) optimizes
    once at an episode's first replan and keeps that perturbation.
    """

    name = "pgd"
    needs_gradients = True

    def __init__(self, eps: float = DEFAULT_EPS, steps: int = 16, step: float = 0.005, scope: str = "replan"):
        super().__init__(eps)
        if scope not in ("replan", "episode"):
            raise BadInputError(f"unknown pgd scope {scope!r}; valid: replan, episode")
        if steps < 1 or not math.isfinite(step) or step <= 0:
            raise BadInputError(f"pgd needs steps >= 1 and step > 0, got steps={steps}, step={step}")
        self.steps, self.step, self.scope = int(steps), float(step), scope
        self._kept: dict[Hashable, torch.Tensor] = {}

    def params(self) -> dict[str, Any]:
        return {"eps": self.eps, "steps": self.steps, "step": self.step, "scope": self.scope}

    def perturb(self, wam: Queryable, batch: AttackBatch) -> AttackOutput:
        keep = [self.scope == "episode" and key in self._kept for key in batch.episode_keys]
        todo = torch.tensor([not k for k in keep])
        delta = torch.zeros_like(batch.frames)
        gradients = 0
        if todo.any():
            delta[todo] = self._optimize(wam, batch, todo)
            gradients = self.steps
        for i, k in enumerate(keep):
            if k:
                delta[i] = self._kept[batch.episode_keys[i]]
            elif self.scope == "episode":
                self._kept[batch.episode_keys[i]] = delta[i].clone()
        adv = _apply(batch.frames, delta, self.eps)
        with torch.inference_mode():
            actions, future = wam.predict(adv, batch.proprio, batch.tasks)
        return AttackOutput(adv, actions, future, queries=1, gradients=gradients)

    def _optimize(self, wam: Queryable, batch: AttackBatch, rows: torch.Tensor) -> torch.Tensor:
        frames = batch.frames[rows]
        proprio = batch.proprio[rows]
        tasks = [t for t, r in zip(batch.tasks, rows.tolist()) if r]
        rngs = [g for g, r in zip(batch.rngs, rows.tolist()) if r]
        reference = batch.reference_actions[rows]
        adv = _apply(frames, _uniform(rngs, tuple(frames.shape[1:]), self.eps), self.eps)
        for _ in range(self.steps):
            adv = adv.detach().requires_grad_(True)
            with torch.enable_grad():
                actions, _ = wam.predict(adv, proprio, tasks)
                loss = action_distance(actions, reference).sum()
                (grad,) = torch.autograd.grad(loss, adv)
            adv = _apply(frames, adv.detach() + self.step * grad.sign() - frames, self.eps)
        return adv.detach() - frames

    def end_episode(self, key: Hashable) -> None:
        self._kept.pop(key, None)
