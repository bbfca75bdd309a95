"""Adversarial fine-tuning recipes: the input a training step sees, and the per-epoch robustness check.

All perturbations are l-inf in [0, 1] image units over both views jointly, as the benchmark's
attacks are. The inner maximization attacks what the benchmark's attacks attack: the action chunk,
and for ``joint``/``idm`` also the imagined future (weighted as in the training loss).

- ``plain``: no perturbation (the control: fine-tuning alone).
- ``noise``: uniform noise in the eps-ball ("trained on perturbed data").
- ``fgsm-rs``: one signed-gradient step of 1.25 eps from a uniform start (Wong et al. 2020).
- ``pgd``: K projected signed-gradient steps of 2.5 eps / K from a uniform start (Madry et al. 2018).
- ``trades``: clean loss plus beta times the clean-vs-perturbed output distance, the perturbation
  maximizing that distance in K steps (Zhang et al. 2019).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F

from badwam_bench.errors import BadInputError

RECIPES = ("plain", "noise", "fgsm-rs", "pgd", "trades")
FUTURE_WEIGHT = 10.0
"""Weight of the imagined-future MSE against the action MSE, in the training loss and in the inner attack."""
FGSM_STEP = 1.25
"""FGSM-RS step in units of eps (Wong et al. 2020)."""
PGD_STEP = 2.5
"""Total PGD path length in units of eps, split over the K steps (Madry et al. 2018)."""
CHECK_STEPS = 10
"""Steps of the held-out PGD check run after every epoch of an adversarial recipe."""


USES = {"plain": (), "noise": ("eps",), "fgsm-rs": ("eps",), "pgd": ("eps", "steps"), "trades": ("eps", "steps", "beta")}
"""The options each recipe uses; ``train`` refuses one given to a recipe that would ignore it."""


@dataclass(frozen=True)
class Recipe:
    """How a training step perturbs its inputs. ``steps`` is PGD's and TRADES' K; ``beta`` is TRADES'."""

    name: str = "plain"
    eps: float = 0.03
    steps: int = 3
    beta: float = 1.0

    def __post_init__(self) -> None:
        if self.name not in RECIPES:
            raise BadInputError(f"unknown training recipe {self.name!r}; valid: {', '.join(RECIPES)}")
        if isinstance(self.eps, bool) or not isinstance(self.eps, (int, float)) or not math.isfinite(self.eps) \
                or not 0 < self.eps <= 0.5:
            raise BadInputError(f"training eps must be in (0, 0.5] (image units in [0, 1]), got {self.eps!r}")
        if isinstance(self.steps, bool) or not isinstance(self.steps, int) or not 1 <= self.steps <= 100:
            raise BadInputError(f"training attack steps K must be an integer in 1..100, got {self.steps!r}")
        if isinstance(self.beta, bool) or not isinstance(self.beta, (int, float)) or not math.isfinite(self.beta) \
                or not 0 < self.beta <= 100:
            raise BadInputError(f"TRADES beta must be in (0, 100], got {self.beta!r}")

    @property
    def adversarial(self) -> bool:
        """Every recipe but ``plain`` perturbs its inputs and runs the held-out check."""
        return self.name != "plain"

    def card(self) -> dict:
        """What the model card records: only the options the recipe uses."""
        return {"name": self.name, **{k: v for k, v in asdict(self).items() if k in USES[self.name]}}


Outputs = Callable[[torch.Tensor], dict[str, torch.Tensor]]
"""Perturbed frames -> the model's outputs (normalized units) for a fixed batch of proprio and tasks."""


def output_loss(out: dict[str, torch.Tensor], actions: torch.Tensor, future: torch.Tensor | None) -> torch.Tensor:
    """Action-chunk MSE plus (when given a future target) the weighted future MSE: what the attacks push on."""
    loss = F.mse_loss(out["actions"], actions)
    if future is not None:
        loss = loss + FUTURE_WEIGHT * F.mse_loss(out["future"], future)
    return loss


def _uniform(frames: torch.Tensor, eps: float, gen: torch.Generator) -> torch.Tensor:
    return (torch.rand(frames.shape, generator=gen) * 2 - 1) * eps


def _project(frames: torch.Tensor, delta: torch.Tensor, eps: float) -> torch.Tensor:
    """Clamp ``delta`` to the eps-ball and to what keeps ``frames + delta`` inside [0, 1]."""
    return (frames + delta.clamp(-eps, eps)).clamp(0.0, 1.0) - frames


def signed_ascent(outputs: Outputs, frames: torch.Tensor, loss_of: Callable[[dict], torch.Tensor], eps: float,
                  steps: int, step: float, start: torch.Tensor) -> torch.Tensor:
    """``steps`` signed-gradient ascent steps on ``loss_of(outputs(frames + delta))`` from ``start``; the delta."""
    delta = _project(frames, start, eps)
    for _ in range(steps):
        delta.requires_grad_(True)
        with torch.enable_grad():
            (grad,) = torch.autograd.grad(loss_of(outputs(frames + delta)), delta)
        delta = _project(frames, delta.detach() + step * grad.sign(), eps)
    return delta.detach()


def perturb(recipe: Recipe, outputs: Outputs, frames: torch.Tensor, actions: torch.Tensor, future: torch.Tensor | None,
            gen: torch.Generator) -> torch.Tensor:
    """The frames a training step learns from (for ``trades``, those farthest from its clean outputs).

    ``actions``/``future`` are the targets in normalized units (``future`` None when the future is not
    attacked). The returned frames always lie in the eps-ball around ``frames`` and in [0, 1].
    """
    eps = recipe.eps
    if recipe.name == "plain":
        return frames
    if recipe.name == "noise":
        return frames + _project(frames, _uniform(frames, eps, gen), eps)
    if recipe.name == "trades":
        with torch.no_grad():
            clean = {k: v.detach() for k, v in outputs(frames).items()}
        distance = lambda out: output_loss(out, clean["actions"], clean.get("future") if future is not None else None)  # noqa: E731
        start = 0.001 * torch.randn(frames.shape, generator=gen)
        delta = signed_ascent(outputs, frames, distance, eps, recipe.steps, PGD_STEP * eps / recipe.steps, start)
        return frames + delta
    target = lambda out: output_loss(out, actions, future)  # noqa: E731
    if recipe.name == "fgsm-rs":
        delta = signed_ascent(outputs, frames, target, eps, 1, FGSM_STEP * eps, _uniform(frames, eps, gen))
    else:
        delta = signed_ascent(outputs, frames, target, eps, recipe.steps, PGD_STEP * eps / recipe.steps,
                              _uniform(frames, eps, gen))
    return frames + delta


def robust_action_mse(outputs: Outputs, frames: torch.Tensor, actions: torch.Tensor, eps: float,
                      gen: torch.Generator) -> tuple[float, float]:
    """Held-out (clean, PGD-attacked) action MSE: a ``CHECK_STEPS``-step PGD on the action loss.

    The guard against catastrophic overfitting (Wong et al. 2020): FGSM training can suddenly stop
    resisting multi-step attacks while its own one-step loss looks fine.
    """
    loss_of = lambda out: F.mse_loss(out["actions"], actions)  # noqa: E731
    delta = signed_ascent(outputs, frames, loss_of, eps, CHECK_STEPS, PGD_STEP * eps / CHECK_STEPS,
                          _uniform(frames, eps, gen))
    with torch.no_grad():
        return loss_of(outputs(frames)).item(), loss_of(outputs(frames + delta)).item()
