"""``purifier``: a learned image front end trained adversarially through the frozen WAMs (protocol §9)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from badwam_bench.defense import Defense
from badwam_bench.errors import BadInputError

SHIPPED = "purifier.safetensors"
"""The shipped weights, beside the shipped WAMs' checkpoints."""


class PurifierDefense(Defense):
    """Each frame through the purifier network before the WAM sees it; the WAM itself is untouched.

    Adversarial training moves robustness into a model; a front end trained the same way through the frozen WAMs
    (FGSM-RS or PGD on the action loss of purifier-then-WAM, plus a clean-fidelity term) carries it into the
    defense table. It is deterministic and differentiable: ``backward`` is the network's exact vector-Jacobian
    product, so white-box attacks go straight through it. Its weights' hash is its identity in the store.
    """

    name = "purifier"
    deterministic = True

    def __init__(self, weights: str = SHIPPED):
        from badwam_bench.models import CHECKPOINT_DIR
        from badwam_bench.purifier import load_purifier

        if not isinstance(weights, str) or not weights:
            raise BadInputError(f"purifier weights must be a .safetensors path, got {weights!r}")
        self.weights = weights
        self.path = CHECKPOINT_DIR / weights if weights == SHIPPED else Path(weights)
        self.network = load_purifier(self.path)

    def params(self) -> dict[str, Any]:
        return {"weights": self.weights}

    def identity(self) -> str:
        from badwam_bench.purifier import weights_hash

        return weights_hash(self.path)

    def transform(self, frames: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        with torch.no_grad():
            return self.network(torch.from_numpy(frames)[None]).numpy().astype(np.float32)

    def backward(self, grad: np.ndarray, frames: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The exact gradient: the network's vector-Jacobian product at ``frames``."""
        x = torch.from_numpy(frames)[None].requires_grad_(True)
        with torch.enable_grad():
            (g,) = torch.autograd.grad(self.network(x), x, torch.from_numpy(grad))
        return g[0].numpy()
