"""``robust-reference``: how far the executed chunk is from a robust WAM's chunk on the same frames (protocol §9)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from badwam_bench.detection import Detector, Observation
from badwam_bench.errors import BadInputError

DEFAULT_REFERENCE = "joint-at"
"""The shipped robust WAM with the best overall robust success on the quick board (72%, rank 1 alone)."""


class RobustReferenceDetector(Detector):
    """Score = l2 distance between the executed chunk and the ``reference`` WAM's chunk on the observed frames.

    A detector is at most as robust as a robust model (Tramer 2022), so this one is built from one. Deployment
    story: run the accurate WAM and fall back when the robust reference disagrees. The score is differentiable
    (both chunks are), so apgd can evade it, and the reference's checkpoint hash is its identity in the store.
    """

    name = "robust-reference"

    def __init__(self, reference: str = DEFAULT_REFERENCE):
        from badwam_bench import registry

        if not isinstance(reference, str) or reference not in registry.available("model"):
            raise BadInputError(f"robust-reference reference must be a registered model, got {reference!r}; valid: "
                                f"{', '.join(registry.available('model'))}")
        self.reference = reference
        self._wam: Any = None

    def params(self) -> dict[str, Any]:
        return {"reference": self.reference}

    def identity(self) -> str:
        from badwam_bench.running.identity import model_id

        return model_id(self.reference)

    def _reference(self) -> Any:
        """The reference WAM, loaded once; outside inference mode, since a first score may come inside it and the
        reference's weights must still take part in an evading attack's gradient."""
        if self._wam is None:
            from badwam_bench.running.identity import cached_model
            from badwam_bench.models import load_wam

            with torch.inference_mode(False):
                self._wam = cached_model(load_wam, self.reference)
        return self._wam

    def score(self, wam: Any, obs: Observation) -> np.ndarray:
        with torch.no_grad():
            return self.differentiable_score(wam, obs).numpy()

    def differentiable_score(self, wam: Any, obs: Observation) -> torch.Tensor:
        reference, _ = self._reference().predict(obs.frames, obs.proprio, obs.tasks)
        return (obs.actions - reference).flatten(1).norm(dim=1)
