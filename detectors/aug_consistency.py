"""``aug-consistency``: how much the action chunk moves when the observation is JPEG-augmented (protocol §6)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from badwam_bench.detection import Detector, Observation
from badwam_bench.errors import BadInputError
from badwam_bench.images import jpeg


class AugConsistencyDetector(Detector):
    """Score = l2 distance between the executed chunk and the chunk predicted on a JPEG(quality) copy."""

    name = "aug-consistency"

    def __init__(self, quality: int = 50):
        if not 1 <= quality <= 100:
            raise BadInputError(f"aug-consistency JPEG quality must be in 1..100, got {quality}")
        self.quality = int(quality)

    def params(self) -> dict[str, Any]:
        return {"quality": self.quality}

    def score(self, wam: Any, obs: Observation) -> np.ndarray:
        return self.differentiable_score(wam, obs).numpy()

    def differentiable_score(self, wam: Any, obs: Observation) -> torch.Tensor:
        """JPEG has no useful gradient, so it is passed straight through (BPDA: the identity backward)."""
        frames = obs.frames
        augmented = torch.from_numpy(np.stack([jpeg(f, self.quality) for f in frames.detach().numpy()]))
        actions, _ = wam.predict(frames + (augmented - frames).detach(), obs.proprio, obs.tasks)
        return (actions - obs.actions).flatten(1).norm(dim=1)
