"""``sync``: does the executed action chunk agree with the action its imagined future implies? (protocol §6)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from badwam_bench.detection import Detector, Observation


class SyncDetector(Detector):
    """Score = l2 distance between the executed chunk and an inverse-dynamics estimate from the imagined future.

    The estimator is the shipped ``idm`` WAM's inverse-dynamics head, applied to (observed frame,
    imagined future): an attack that moves the actions but keeps the dream breaks their agreement.
    On the ``idm`` WAM itself the actions *are* that head's output, so the score only reflects
    ensemble averaging there; the detector is informative for ``joint``-style WAMs.
    """

    name = "sync"
    needs_future = True

    def __init__(self, estimator: str = "idm"):
        self.estimator = estimator
        self._idm: Any = None

    def params(self) -> dict[str, Any]:
        return {"estimator": self.estimator}

    def score(self, wam: Any, obs: Observation) -> np.ndarray:
        return self.differentiable_score(wam, obs).numpy()

    def differentiable_score(self, wam: Any, obs: Observation) -> torch.Tensor:
        if self._idm is None:
            from badwam_bench.models import load_wam

            with torch.inference_mode(False):  # first scored under inference mode; apgd evading it needs real tensors
                self._idm = load_wam(self.estimator)
        implied = self._idm.inverse_dynamics(obs.frames, obs.proprio, obs.tasks, obs.future)
        return (implied - obs.actions).flatten(1).norm(dim=1)
