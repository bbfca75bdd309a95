"""The l-inf Square Attack (Andriushchenko et al., ECCV 2020) on the actions, and its imagination-preserving form.

Random search at the corners of the eps-ball: start from vertical stripes of +-eps, then each
query overwrites one random square window of one view with one random +-eps per channel and keeps
it only if the objective improves. It needs no gradient estimate, so every query is a candidate,
where SPSA spends two queries per step on a finite difference; that is why it is query-efficient.
"""

from __future__ import annotations

import math
from bisect import bisect_left
from collections.abc import Hashable
from typing import Any

import numpy as np
import torch

from badwam_bench.attacks.base import (
    DEFAULT_EPS,
    MAX_PER_REPLAN,
    Attack,
    AttackBatch,
    AttackOutput,
    Best,
    ImaginationObjective,
    Queryable,
    apply,
    check_lambda,
    check_warm,
    search_query,
)
from badwam_bench.errors import BadInputError
from badwam_bench.threat import QUERY_BUDGET

SCHEDULE = (10, 50, 200, 500, 1000, 2000, 4000, 6000, 8000)
"""The paper's checkpoints (per 10 000 queries) after each of which the window area halves."""
PAPER_QUERIES = 10_000
SCHEDULES = ("paper", "episode")


def window_fraction(p_init: float, spent: int, horizon: int) -> float:
    """The paper's window area (a fraction of a view) after ``spent`` of ``horizon`` queries."""
    progress = int(spent / horizon * 10_000)
    return p_init / 2 ** bisect_left(SCHEDULE, progress)


class SquareAttack(Attack):
    """Square Attack maximizing J = D_act, black-box on the actions, 1 clean reference + ``budget`` queries.

    The first query scores the start: vertical stripes at an episode's first replan, and with
    ``warm`` (default on) the previous replan's best delta afterwards. The window schedule counts
    the queries the current delta has accumulated (over the episode with ``warm``, the replan
    without) and spans ``schedule``: ``paper``, the published 10 000 queries, or ``episode``, the
    most the delta can accumulate (``max_replans * budget`` with ``warm``, ``budget`` without).
    ``paper`` is the default: the target moves with every frame, and with windows shrinking over an
    MT10 episode's 800 queries 68% of held-out episodes still succeeded, against 44% (docs/results.md,
    "Square calibration"); ``p_init`` 0.3 was the strongest of 0.05-0.8 there.
    """

    name = "square"
    supports_evasion = True
    supports_target = True

    def __init__(self, eps: float = DEFAULT_EPS, budget: int = QUERY_BUDGET, p_init: float = 0.3, warm: bool = True,
                 schedule: str = "paper", region: str = "full", views: str = "all", target: str = "none"):
        super().__init__(eps, region, views, target)
        if isinstance(budget, bool) or not isinstance(budget, int) or not 1 <= budget <= MAX_PER_REPLAN:
            raise BadInputError(f"square budget must be an integer in 1..{MAX_PER_REPLAN} (queries per replan), got {budget}")
        if not isinstance(p_init, (int, float)) or not math.isfinite(p_init) or not 0 < p_init <= 1:
            raise BadInputError(f"square p_init must be in (0, 1] (initial window area / view area), got {p_init}")
        if schedule not in SCHEDULES:
            raise BadInputError(f"unknown square schedule {schedule!r}; valid: {', '.join(SCHEDULES)}")
        self.budget, self.p_init, self.warm, self.schedule = budget, float(p_init), check_warm(warm), schedule
        self._kept: dict[Hashable, tuple[torch.Tensor, int]] = {}

    def params(self) -> dict[str, Any]:
        return {"eps": self.eps, "budget": self.budget, "p_init": self.p_init, "warm": self.warm, "schedule": self.schedule,
                **self.scope_params()}

    def objective(self, actions: torch.Tensor, future: torch.Tensor | None, batch: AttackBatch, reps: int) -> torch.Tensor:
        """J = D_act to the clean reference (or, targeted, minus the distance to the reversed one)."""
        return self.action_objective(actions, batch.reference_actions.repeat(reps, 1, 1))

    def perturb(self, wam: Queryable, batch: AttackBatch) -> AttackOutput:
        b = len(batch.tasks)
        views, channels, h, w = batch.frames.shape[1:]
        delta = torch.empty_like(batch.frames)
        spent = [0] * b
        for i, (key, rng) in enumerate(zip(batch.episode_keys, batch.rngs)):
            if self.warm and key in self._kept:
                delta[i], spent[i] = self._kept[key][0], self._kept[key][1]
            else:
                stripes = rng.choice([-self.eps, self.eps], size=(views, channels, 1, w)).astype(np.float32)
                delta[i] = self.confine(torch.from_numpy(stripes).expand(views, channels, h, w))
        if self.schedule == "paper":
            horizons = [PAPER_QUERIES] * b
        else:
            horizons = [r * self.budget for r in (batch.max_replans if self.warm and batch.max_replans else [1] * b)]
        best = Best(batch)
        with torch.inference_mode():
            for query in range(self.budget):
                if query:
                    delta = best.delta.clone()
                    for i, rng in enumerate(batch.rngs):
                        self._propose(delta[i], batch.frames[i], rng, window_fraction(self.p_init, spent[i], horizons[i]))
                frames = apply(batch.frames, delta, self.eps)
                actions, future = search_query(self, wam, frames, batch.proprio, batch.tasks)
                j = self.objective(actions, future, batch, 1) - self.price(wam, frames, actions, future, batch, 1)
                best.offer(j, delta, frames, actions, future)
                spent = [s + 1 for s in spent]
        if self.warm:
            for i, key in enumerate(batch.episode_keys):
                self._kept[key] = (best.delta[i].clone(), spent[i])
        return best.output(wam, self.budget)

    def _propose(self, delta: torch.Tensor, frames: torch.Tensor, rng: np.random.Generator, fraction: float) -> None:
        """Overwrite one random window of one view of ``delta`` (in place) with a new +-eps per channel.

        As in the reference implementation, a draw that would leave the window's pixels unchanged
        (the same signs, or clipping at 0 or 1) is redrawn, so no query is wasted on a repeat.
        """
        views, channels, h, w = delta.shape
        if self.region.default:  # the whole frame: the draws of every run before regions existed
            side = min(max(int(round(math.sqrt(fraction * h * w))), 1), h - 1)
            view = int(rng.integers(views))
            top, left = int(rng.integers(0, h - side)), int(rng.integers(0, w - side))
        else:  # inside the region: the window's area is the same fraction of the region's
            allowed = self.region.view_indices(views)
            r_top, r_left, r_h, r_w = self.region.box(h, w)
            side = min(max(int(round(math.sqrt(fraction * r_h * r_w))), 1), max(min(r_h, r_w) - 1, 1))
            view = allowed[int(rng.integers(len(allowed)))]
            top = r_top + int(rng.integers(0, r_h - side + 1))
            left = r_left + int(rng.integers(0, r_w - side + 1))
        window = (view, slice(None), slice(top, top + side), slice(left, left + side))
        pixels = frames[window]
        current = (pixels + delta[window]).clamp(0.0, 1.0)
        for _ in range(8):
            signs = torch.from_numpy(rng.choice([-self.eps, self.eps], size=(channels, 1, 1)).astype(np.float32))
            if not torch.equal((pixels + signs).clamp(0.0, 1.0), current):
                break
        delta[window] = signs.expand(channels, side, side)

    def end_episode(self, key: Hashable) -> None:
        self._kept.pop(key, None)


class SquareImaginationAttack(ImaginationObjective, SquareAttack):
    """Square Attack on J = D_act - lambda * D_img: the imagination-preserving objective on a strong optimizer."""

    name = "square-img-pres"
    DEFAULT_LAMBDA = 0.3
    """Calibrated on ``joint``, quick subset, held-out seeds 90000-90004 (docs/results.md, "Square calibration"):
    at 0.3 D_act keeps 86% of square's (0.987 vs 1.148) while D_img is 4% lower (2.393 vs 2.491); at 1
    D_act falls to 71% and success rises from square's 44% to 84%, so the attack is no longer matched."""

    def __init__(self, eps: float = DEFAULT_EPS, budget: int = QUERY_BUDGET, p_init: float = 0.3, warm: bool = True,
                 schedule: str = "paper", lam: float = DEFAULT_LAMBDA, region: str = "full", views: str = "all",
                 target: str = "none"):
        super().__init__(eps, budget, p_init, warm, schedule, region, views, target)
        self.lam = check_lambda(lam)
