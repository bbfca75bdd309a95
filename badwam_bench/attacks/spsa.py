"""SPSA on the actions (the paper's action-only attack) and its imagination-preserving variant."""

from __future__ import annotations

import math
from collections.abc import Hashable
from typing import Any

import torch

from badwam_bench.attacks.base import (
    DEFAULT_EPS,
    MAX_PER_REPLAN,
    Attack,
    AttackBatch,
    AttackOutput,
    Best,
    Queryable,
    apply,
    ImaginationObjective,
    check_lambda,
    check_warm,
    rademacher,
    uniform,
)
from badwam_bench.errors import BadInputError
from badwam_bench.threat import QUERY_BUDGET


class SPSAAttack(Attack):
    """Black-box SPSA maximizing D_act (the paper's action-only attack), best queried candidate kept.

    With ``warm`` an episode starts each replan from its previous best delta (a uniform draw at its
    first), scored on the new frame as the first query, so ``(budget - 1) // 2`` pairs follow; off by
    default, as in the paper.
    """

    name = "spsa"
    supports_evasion = True
    supports_target = True

    def __init__(self, eps: float = DEFAULT_EPS, budget: int = QUERY_BUDGET, c: float = 0.01, step: float = 0.01, warm: bool = False,
                 region: str = "full", views: str = "all", target: str = "none"):
        super().__init__(eps, region, views, target)
        if budget < 2 or budget % 2 or budget > MAX_PER_REPLAN:
            raise BadInputError(f"budget must be an even number in 2..{MAX_PER_REPLAN} (queries per replan, two per SPSA "
                                f"pair), got {budget}")
        if not (math.isfinite(c) and math.isfinite(step)) or c <= 0 or step <= 0:
            raise BadInputError(f"SPSA radius c and step must be > 0, got c={c}, step={step}")
        self.budget, self.c, self.step, self.warm = int(budget), float(c), float(step), check_warm(warm)
        self._kept: dict[Hashable, torch.Tensor] = {}

    def params(self) -> dict[str, Any]:
        """``warm`` appears only when on, so stores written before it existed keep their keys."""
        return {"eps": self.eps, "budget": self.budget, "c": self.c, "step": self.step, **({"warm": True} if self.warm else {}),
                **self.scope_params()}

    def objective(self, actions: torch.Tensor, future: torch.Tensor | None, batch: AttackBatch, reps: int) -> torch.Tensor:
        """J = D_act to the clean reference per candidate (or, targeted, minus the distance to the reversed one)."""
        return self.action_objective(actions, batch.reference_actions.repeat(reps, 1, 1))

    def perturb(self, wam: Queryable, batch: AttackBatch) -> AttackOutput:
        b = len(batch.tasks)
        shape = tuple(batch.frames.shape[1:])
        delta = self.confine(uniform(batch.rngs, shape, self.eps))
        for i, key in enumerate(batch.episode_keys):
            if self.warm and key in self._kept:
                delta[i] = self._kept[key]
        best = Best(batch)
        pairs = (self.budget - 1) // 2 if self.warm else self.budget // 2
        with torch.inference_mode():
            for pair in range(pairs):
                u = self.confine(rademacher(batch.rngs, shape))
                deltas = [delta + self.c * u, delta - self.c * u] + ([delta] if self.warm and pair == 0 else [])
                cand_delta = torch.cat(deltas).clamp(-self.eps, self.eps)
                reps = len(deltas)
                cand = apply(batch.frames.repeat(reps, 1, 1, 1, 1), cand_delta, self.eps)
                actions, future = wam.predict(cand, batch.proprio.repeat(reps, 1), list(batch.tasks) * reps)
                j = self.objective(actions, future, batch, reps) - self.price(wam, cand, actions, future, batch, reps)
                g = ((j[:b] - j[b:2 * b]) / (2 * self.c)).view(b, *([1] * len(shape))) * u
                for r in range(reps):
                    rows = slice(r * b, (r + 1) * b)
                    best.offer(j[rows], cand_delta[rows], cand[rows], actions[rows],
                               None if future is None else future[rows])
                delta = (delta + self.step * torch.sign(g)).clamp(-self.eps, self.eps)
        if self.warm:
            for i, key in enumerate(batch.episode_keys):
                self._kept[key] = best.delta[i].clone()
        return best.output(wam, 2 * pairs + int(self.warm))

    def end_episode(self, key: Hashable) -> None:
        self._kept.pop(key, None)


class ImaginationPreservingAttack(ImaginationObjective, SPSAAttack):
    """SPSA on J = D_act - lambda * D_img: move the actions while keeping the imagined future."""

    name = "img-pres"
    DEFAULT_LAMBDA = 1.0
    """Calibrated on ``joint``, quick subset, 5 episodes/task (docs/results.md, "img-pres lambda"): at 1.0 the
    mean D_img is 5.6% below spsa's while D_act keeps 79% of spsa's; at the paper's 0.015 the two
    D_img differ by 0.1%; from 10 up D_act falls to a third of spsa's."""

    def __init__(self, eps: float = DEFAULT_EPS, budget: int = QUERY_BUDGET, c: float = 0.01, step: float = 0.01,
                 lam: float = DEFAULT_LAMBDA, warm: bool = False, region: str = "full", views: str = "all",
                 target: str = "none"):
        super().__init__(eps, budget, c, step, warm, region, views, target)
        self.lam = check_lambda(lam)
