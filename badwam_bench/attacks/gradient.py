"""White-box attacks: PGD (the paper's reference) and Auto-PGD (Croce & Hein, ICML 2020), both on D_act.

Both differentiate whatever model they are given; behind a defense that is the defended model,
whose transform passes gradients by the defense's ``backward`` (BPDA) and whose random views are
redrawn at every query (expectation over transformation).
"""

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
    Queryable,
    apply,
    check_warm,
    search_query,
    uniform,
)
from badwam_bench.errors import BadInputError


def _rows(batch: AttackBatch, rows: torch.Tensor) -> AttackBatch:
    keep = rows.tolist()
    pick = lambda xs: [x for x, r in zip(xs, keep) if r]  # noqa: E731
    return AttackBatch(batch.frames[rows], batch.proprio[rows], pick(batch.tasks), batch.reference_actions[rows],
                       None if batch.reference_future is None else batch.reference_future[rows], pick(batch.rngs),
                       pick(batch.episode_keys), pick(batch.replans), pick(batch.max_replans))


def eot_samples(wam: Queryable, eot: int, penalty: Any = None) -> int:
    """Samples per gradient step: ``eot``, or 1 for a model that says it is not ``randomized`` and no detector
    penalty (a plugin detector may draw from the episode's generators)."""
    return eot if penalty is not None or getattr(wam, "randomized", True) else 1


def _loss_and_grad(attack: Attack, wam: Queryable, adv: torch.Tensor, batch: AttackBatch, eot: int = 1,
                   penalty: Any = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """The attack's action objective per episode at ``adv`` averaged over ``eot`` queries, its gradient (zero
    outside the attack's region), and the first query's outputs.

    With a detector ``penalty`` the loss is the objective minus the differentiable detector penalty.

    Behind a randomized defense each of the ``eot`` stacked copies draws its own views (one batched
    query), so the gradient is an expectation over the defense's randomness. A model that says it is
    not ``randomized`` (a WAM, a deterministic defense) would give identical copies: it is queried once.
    """
    adv = adv.detach().requires_grad_(True)
    b = adv.shape[0]
    eot = eot_samples(wam, eot, penalty)
    with torch.enable_grad():
        stacked = adv.repeat(eot, *([1] * (adv.dim() - 1))) if eot > 1 else adv
        actions, future = search_query(attack, wam, stacked, batch.proprio.repeat(eot, 1), list(batch.tasks) * eot)
        loss = attack.action_objective(actions, batch.reference_actions.repeat(eot, 1, 1))
        if penalty is not None:
            loss = loss - penalty.differentiable(wam, stacked, actions, future, batch, eot)
        loss = loss.view(eot, b).mean(0)
        (grad,) = torch.autograd.grad(loss.sum(), adv)
    return loss.detach(), attack.confine(grad), actions[:b].detach(), None if future is None else future[:b].detach()


def check_eot(eot: Any) -> int:
    if isinstance(eot, bool) or not isinstance(eot, int) or not 1 <= eot <= 64:
        raise BadInputError(f"eot must be an integer in 1..64 (defense samples per gradient step), got {eot!r}")
    return eot


class PGDAttack(Attack):
    """White-box projected gradient ascent on D_act: the upper-bound reference.

    ``scope="replan"`` recomputes at every replan; ``scope="episode"`` (the paper's form) optimizes
    once at an episode's first replan and keeps that perturbation. ``eot`` defense samples are
    averaged per gradient step (expectation over transformation).
    """

    name = "pgd"
    needs_gradients = True
    supports_target = True

    def __init__(self, eps: float = DEFAULT_EPS, steps: int = 16, step: float = 0.005, scope: str = "replan",
                 eot: int = 1, region: str = "full", views: str = "all", target: str = "none"):
        super().__init__(eps, region, views, target)
        self.eot = check_eot(eot)
        if scope not in ("replan", "episode"):
            raise BadInputError(f"unknown pgd scope {scope!r}; valid: replan, episode")
        if not 1 <= steps <= MAX_PER_REPLAN or not math.isfinite(step) or step <= 0:
            raise BadInputError(f"pgd needs steps in 1..{MAX_PER_REPLAN} and step > 0, got steps={steps}, step={step}")
        self.steps, self.step, self.scope = int(steps), float(step), scope
        self._kept: dict[Hashable, torch.Tensor] = {}

    def params(self) -> dict[str, Any]:
        """``eot`` appears only when above 1, so stores written before it existed keep their keys."""
        return {"eps": self.eps, "steps": self.steps, "step": self.step, "scope": self.scope,
                **({"eot": self.eot} if self.eot > 1 else {}), **self.scope_params()}

    def perturb(self, wam: Queryable, batch: AttackBatch) -> AttackOutput:
        keep = [self.scope == "episode" and key in self._kept for key in batch.episode_keys]
        todo = torch.tensor([not k for k in keep])
        delta = torch.zeros_like(batch.frames)
        gradients = 0
        if todo.any():
            delta[todo] = self._optimize(wam, _rows(batch, todo))
            gradients = self.steps * eot_samples(wam, self.eot)
        for i, k in enumerate(keep):
            if k:
                delta[i] = self._kept[batch.episode_keys[i]]
            elif self.scope == "episode":
                self._kept[batch.episode_keys[i]] = delta[i].clone()
        adv = apply(batch.frames, delta, self.eps)
        with torch.inference_mode():
            actions, future = wam.predict(adv, batch.proprio, batch.tasks)
        return AttackOutput(adv, actions, future, queries=1, gradients=gradients)

    def _optimize(self, wam: Queryable, batch: AttackBatch) -> torch.Tensor:
        frames = batch.frames
        adv = apply(frames, self.confine(uniform(batch.rngs, tuple(frames.shape[1:]), self.eps)), self.eps)
        for _ in range(self.steps):
            _, grad, _, _ = _loss_and_grad(self, wam, adv, batch, self.eot)
            adv = apply(frames, adv + self.step * grad.sign() - frames, self.eps)
        return adv - frames

    def end_episode(self, key: Hashable) -> None:
        self._kept.pop(key, None)


def checkpoints(steps: int) -> list[int]:
    """Auto-PGD's step-size checkpoints ``ceil(p_j * steps)``: p_0 = 0, p_1 = 0.22, p_j+1 = p_j + max(p_j - p_j-1 - 0.03, 0.06)."""
    p = [0.0, 0.22]
    while p[-1] + max(p[-1] - p[-2] - 0.03, 0.06) <= 1:
        p.append(p[-1] + max(p[-1] - p[-2] - 0.03, 0.06))
    return sorted({math.ceil(x * steps) for x in p} - {0})


class APGDAttack(Attack):
    """Auto-PGD on D_act: momentum ``alpha``, step ``2 eps`` halved at checkpoints where progress stalls, best iterate kept.

    With the same 16 gradients as ``pgd``, no step size to tune: at each checkpoint the step halves
    (and the search restarts from the best point) if fewer than ``rho`` of the steps since the last
    checkpoint improved the objective, or if neither the step nor the best value changed. The last
    iterate is scored by the one query that is executed; the best of all iterates is returned.
    ``eot`` defense samples are averaged per gradient step, as for pgd. With ``warm`` the search starts
    from the episode's previous replan's perturbation instead of a random point (as warm Square does):
    a strength check against a robust model, where 16 steps from scratch may not be enough.
    """

    name = "apgd"
    supports_evasion = True
    needs_gradients = True
    supports_target = True
    RHO = 0.75

    def __init__(self, eps: float = DEFAULT_EPS, steps: int = 16, alpha: float = 0.75, eot: int = 1,
                 warm: bool = False, region: str = "full", views: str = "all", target: str = "none"):
        super().__init__(eps, region, views, target)
        self.eot = check_eot(eot)
        self.warm = check_warm(warm)
        self._kept: dict[Hashable, torch.Tensor] = {}
        if isinstance(steps, bool) or not isinstance(steps, int) or not 1 <= steps <= MAX_PER_REPLAN:
            raise BadInputError(f"apgd steps must be an integer in 1..{MAX_PER_REPLAN}, got {steps}")
        if not isinstance(alpha, (int, float)) or not 0 < alpha <= 1:
            raise BadInputError(f"apgd momentum alpha must be in (0, 1], got {alpha}")
        self.steps, self.alpha = steps, float(alpha)

    def params(self) -> dict[str, Any]:
        """``eot`` appears only when above 1 and ``warm`` only when on, so earlier stores keep their keys."""
        return {"eps": self.eps, "steps": self.steps, "alpha": self.alpha, **({"eot": self.eot} if self.eot > 1 else {}),
                **({"warm": True} if self.warm else {}), **self.scope_params()}

    def perturb(self, wam: Queryable, batch: AttackBatch) -> AttackOutput:
        frames, b = batch.frames, len(batch.tasks)
        project = lambda x: apply(frames, x - frames, self.eps)  # noqa: E731
        start = self.confine(uniform(batch.rngs, tuple(frames.shape[1:]), self.eps))
        if self.warm:
            for i, key in enumerate(batch.episode_keys):
                if key in self._kept:
                    start[i] = self._kept[key]
        x = project(frames + start)
        x_prev = x
        eta = torch.full((b,), 2 * self.eps)
        values = []
        best_j = torch.full((b,), -float("inf"))
        best_x, best_grad = x.clone(), torch.zeros_like(x)
        best_actions, best_future = batch.reference_actions.clone(), None
        marks = checkpoints(self.steps)
        last, eta_last, best_last = 0, eta.clone(), best_j.clone()
        for k in range(self.steps):
            j, grad, actions, future = _loss_and_grad(self, wam, x, batch, self.eot, self.penalty)
            values.append(j)
            better = j > best_j
            if k == 0:
                best_last = j.clone()
            best_j = torch.where(better, j, best_j)
            best_x[better], best_grad[better], best_actions[better] = x[better], grad[better], actions[better]
            if future is not None:
                best_future = future.clone() if best_future is None else torch.where(_wide(better, future), future, best_future)
            if k in marks:
                increases = sum((values[i + 1] > values[i]).float() for i in range(last, k))
                stalled = (increases < self.RHO * (k - last)) | ((eta == eta_last) & (best_j == best_last))
                eta_last, best_last, last = eta.clone(), best_j.clone(), k
                eta = torch.where(stalled, eta / 2, eta)
                x, grad = torch.where(_wide(stalled, x), best_x, x), torch.where(_wide(stalled, x), best_grad, grad)
            z = project(x + _wide(eta, x) * grad.sign())
            step = z if k == 0 else project(x + self.alpha * (z - x) + (1 - self.alpha) * (x - x_prev))
            x_prev, x = x, step
        with torch.inference_mode():
            actions, future = wam.predict(x, batch.proprio, batch.tasks)
            final = self.action_objective(actions, batch.reference_actions) - self.price(wam, x, actions, future, batch, 1) > best_j
        keep = _wide(final, x)
        adv = torch.where(keep, x, best_x)
        if self.warm:
            for i, key in enumerate(batch.episode_keys):
                self._kept[key] = (adv[i] - frames[i]).clone()
        actions = torch.where(_wide(final, actions), actions, best_actions)
        if future is not None and best_future is not None:
            future = torch.where(_wide(final, future), future, best_future)
        elif future is not None and not final.all():  # the search left the kept iterates' futures undecoded:
            with torch.inference_mode():  # decode them in a batch of the search's size, as the search would have
                _, kept = wam.predict(adv, batch.proprio, batch.tasks)
            future = torch.where(_wide(final, future), future, kept)
        return AttackOutput(adv, actions, future, queries=1, gradients=self.steps * eot_samples(wam, self.eot, self.penalty))

    def end_episode(self, key: Hashable) -> None:
        self._kept.pop(key, None)


def _wide(mask: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """A per-episode ``[B]`` tensor shaped to broadcast against ``like``."""
    return mask.view(-1, *([1] * (like.dim() - 1)))
