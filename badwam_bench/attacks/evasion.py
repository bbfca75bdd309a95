"""Detector evasion (``--evade DETECTOR``): the attacker also pays for being seen, J - mu * suspicion.

A deployed monitor is part of the pipeline the attacker queries, so an adaptive attacker against a
detector scores every candidate with it too (Carlini & Wagner 2017). Each evaded detector's score
is divided by its score on the clean frames of the same replan: the penalty counts "times as
suspicious as the clean view", so one ``mu`` means the same for detectors on different scales.
"""

from __future__ import annotations

import math
from typing import Any

import torch

from badwam_bench.detection import Detector, Observation, differentiable, run_detector
from badwam_bench.errors import BadInputError, IncompatibleError

DEFAULT_MU = 0.3
"""Calibrated against the strongest detector (sync on joint; square, run seed 9, quick x 2, docs/results.md
"Detector evasion: calibrating mu"): mu 0.03 / 0.1 / 0.3 / 1 left 50 / 60 / 70 / 70% success with sync's replan
TPR@5%FPR at 46 / 30 / 3.5 / 2.2%. 0.3 is the smallest weight that blinds sync to chance level, and
failed-and-unflagged (failure x (1 - TPR)) is 0.27 / 0.28 / 0.29 / 0.29: flat from 0.3 on."""
FLOOR = 1e-6
"""A clean score below this is taken as this, so a detector that reads ~0 on clean frames cannot divide by zero."""


def check_mu(mu: Any) -> float:
    if isinstance(mu, bool) or not isinstance(mu, (int, float)) or not math.isfinite(mu) or mu < 0:
        raise BadInputError(f"--mu (the evasion weight) must be a number >= 0, got {mu!r}")
    return float(mu)


class DetectorPenalty:
    """``mu * sum_d score_d(candidate) / score_d(clean)`` per candidate, for the detectors being evaded."""

    def __init__(self, detectors: list[Detector], mu: float = DEFAULT_MU):
        if not detectors:
            raise BadInputError("evasion needs at least one detector")
        self.detectors, self.mu = detectors, check_mu(mu)
        self._scale: tuple[Any, list[torch.Tensor]] | None = None

    def check(self, wam: Any, model_name: str, white_box: bool) -> None:
        """Refuse a detector the model cannot feed, or one a white-box attack cannot differentiate."""
        for detector in self.detectors:
            detector.check(wam, model_name)
            if white_box and not differentiable(detector):
                raise IncompatibleError(f"detector {detector.name!r} has no differentiable_score, so a gradient attack "
                                        f"cannot evade it; evade it with a query attack (square, spsa)")

    def _observation(self, frames: torch.Tensor, actions: torch.Tensor, future: torch.Tensor | None, batch: Any,
                     reps: int) -> Observation:
        return Observation(frames, batch.proprio.repeat(reps, 1), list(batch.tasks) * reps, actions, future,
                           list(batch.rngs) * reps)

    def _clean(self, wam: Any, batch: Any) -> list[torch.Tensor]:
        """Each detector's score on the clean frames of this replan (computed once per batch)."""
        if self._scale is None or self._scale[0] is not batch:
            obs = self._observation(batch.frames, batch.reference_actions, batch.reference_future, batch, 1)
            scores = [torch.from_numpy(run_detector(d, wam, obs)).float().clamp_min(FLOOR) for d in self.detectors]
            self._scale = (batch, scores)
        return self._scale[1]

    def _penalty(self, score: Any, wam: Any, frames: torch.Tensor, actions: torch.Tensor, future: torch.Tensor | None,
                 batch: Any, reps: int) -> torch.Tensor:
        """``mu * sum_d score(d, wam, obs) / clean score of d`` for ``reps`` stacked candidates ``[reps * B]``."""
        scale = self._clean(wam, batch)
        obs = self._observation(frames, actions, future, batch, reps)
        total = torch.zeros(actions.shape[0])
        for detector, clean in zip(self.detectors, scale):
            total = total + score(detector, wam, obs).float() / clean.repeat(reps)
        return self.mu * total

    def __call__(self, wam: Any, frames: torch.Tensor, actions: torch.Tensor, future: torch.Tensor | None,
                 batch: Any, reps: int) -> torch.Tensor:
        """The penalty of ``reps`` stacked candidates (no gradient), as the plugin's checked ``score`` gives it."""
        return self._penalty(lambda d, w, o: torch.from_numpy(run_detector(d, w, o)), wam, frames, actions, future, batch, reps)

    def differentiable(self, wam: Any, frames: torch.Tensor, actions: torch.Tensor, future: torch.Tensor | None,
                       batch: Any, reps: int) -> torch.Tensor:
        """The same penalty with its gradient, for apgd (every detector must be differentiable)."""
        return self._penalty(lambda d, w, o: d.differentiable_score(w, o), wam, frames, actions, future, batch, reps)
