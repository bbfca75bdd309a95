"""``blur``: Gaussian blur of every view before the query (protocol §5)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from badwam_bench.defense import Defense
from badwam_bench.errors import BadInputError
from badwam_bench.images import gaussian_blur


class BlurDefense(Defense):
    """Low-pass the observation: an eps-ball perturbation is mostly high-frequency energy."""

    name = "blur"
    deterministic = True

    def __init__(self, sigma: float = 1.0):
        if not math.isfinite(sigma) or not 0 < sigma <= 10:
            raise BadInputError(f"blur sigma must be in (0, 10] pixels, got {sigma}")
        self.sigma = float(sigma)

    def params(self) -> dict[str, Any]:
        return {"sigma": self.sigma}

    def transform(self, frames: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return gaussian_blur(frames, self.sigma)[None]

    def backward(self, grad: np.ndarray, frames: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """A Gaussian blur is linear and (up to borders) self-adjoint: its gradient is the blurred gradient."""
        return gaussian_blur(grad[0], self.sigma)
