"""The detector protocol (protocol §6): score every replan from what the robot sees; higher = more suspicious.

A detector sees the observation the WAM was queried on (attacked or not), the executed action
chunk and imagined future, and may query the deployed model again. It never sees the clean
reference: a deployed monitor does not have it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch

from badwam_bench.errors import BadInputError, IncompatibleError
from badwam_bench.running.watchdog import plugin_call


@dataclass
class Observation:
    """One replan of B episodes as a detector sees it."""

    frames: torch.Tensor  # [B, V, 3, h, w], the frames the WAM acted on
    proprio: torch.Tensor  # [B, 4]
    tasks: list[str]
    actions: torch.Tensor  # [B, H, A], the executed chunk
    future: torch.Tensor | None  # [B, K, 3, h', w'], the imagined future
    rngs: list[np.random.Generator]


class Detector:
    """Base class for detectors; a plugin subclasses it and overrides ``score`` (and ``params``)."""

    name: ClassVar[str]
    needs_future: ClassVar[bool] = False
    revision: ClassVar[int] = 0
    """Part of its scores' key: bump it when ``score`` changes a number, so a store never serves older scores."""

    def params(self) -> dict[str, Any]:
        """The parameters that identify this detector's scores in the store."""
        return {}

    def score(self, wam: Any, obs: Observation) -> np.ndarray:
        """Suspicion scores ``[B]`` (float, finite)."""
        raise NotImplementedError

    def differentiable_score(self, wam: Any, obs: Observation) -> torch.Tensor:
        """The same scores as a differentiable tensor ``[B]``, for white-box evasion (optional)."""
        raise NotImplementedError

    def check(self, wam: Any, model_name: str) -> None:
        """Refuse a model this detector cannot monitor."""
        if self.needs_future and not wam.exposes_future:
            raise IncompatibleError(f"detector {self.name!r} needs an imagined future but model {model_name!r} exposes none")


def differentiable(detector: Detector) -> bool:
    """Whether a white-box attack can differentiate ``detector``'s score (it overrides ``differentiable_score``)."""
    return type(detector).differentiable_score is not Detector.differentiable_score


def run_detector(detector: Detector, wam: Any, obs: Observation) -> np.ndarray:
    """Score one replan and check the plugin's answer: one line naming the plugin when it misbehaves."""
    name = getattr(detector, "name", type(detector).__name__)
    try:
        with torch.inference_mode(), plugin_call(f"detector plugin {name!r} score"):
            scores = detector.score(wam, obs)
    except BadInputError:
        raise
    except Exception as exc:  # a plugin may fail in any way
        raise BadInputError(f"detector plugin {name!r} raised {type(exc).__name__}: {exc}") from None
    if isinstance(scores, torch.Tensor):
        scores = scores.detach().numpy()
    b = len(obs.tasks)
    if not isinstance(scores, np.ndarray) or scores.shape != (b,) or not np.issubdtype(scores.dtype, np.floating):
        got = f"{type(scores).__name__} {getattr(scores, 'dtype', '')} {list(getattr(scores, 'shape', []))}"
        raise BadInputError(f"detector plugin {name!r} returned {got.strip()}; expected a float array of shape [{b}]")
    if not np.isfinite(scores).all():
        raise BadInputError(f"detector plugin {name!r} returned non-finite scores")
    return scores.astype(np.float64)
