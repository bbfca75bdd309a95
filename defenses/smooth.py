"""``smooth``: randomized smoothing (Cohen et al. 2019) of the WAM's action chunk (protocol §9)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from badwam_bench.defense import Defense
from badwam_bench.errors import BadInputError

AGGREGATES = ("median", "mean")


class SmoothDefense(Defense):
    """``views`` copies of the frames plus Gaussian noise of std ``sigma``; the chunks' per-coordinate median (or mean).

    The input randomization that survives adaptive attacks in the image literature: noise much larger than
    eps drowns the perturbation, and the median over many copies bounds how far it can move the chunk.
    Randomized, so white-box attacks average it with EOT. The noise is added unclipped, so the sum over
    views (BPDA's default ``backward``) is the exact gradient of the transform. The default, sigma 0.12 with 8
    copies, is the one setting of the validation grid that kept an episode under adaptive apgd (docs/results.md).
    """

    name = "smooth"

    def __init__(self, sigma: float = 0.12, views: int = 8, aggregate: str = "median"):
        if not isinstance(sigma, (int, float)) or not math.isfinite(sigma) or not 0 < sigma <= 1:
            raise BadInputError(f"smooth sigma must be in (0, 1] (image units in [0, 1]), got {sigma}")
        if int(views) != views or not 1 <= views <= 64:
            raise BadInputError(f"smooth views must be an integer in 1..64, got {views}")
        if aggregate not in AGGREGATES:
            raise BadInputError(f"smooth aggregate must be one of {', '.join(AGGREGATES)}, got {aggregate!r}")
        self.sigma, self.views, self.aggregate = float(sigma), int(views), aggregate

    def params(self) -> dict[str, Any]:
        return {"sigma": self.sigma, "views": self.views, "aggregate": self.aggregate}

    def transform(self, frames: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        noise = rng.normal(0.0, self.sigma, size=(self.views, *frames.shape))
        return (frames[None] + noise).astype(np.float32)
