"""``jpeg``: the JPEG-noise ensemble (protocol §5)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from badwam_bench.defense import Defense
from badwam_bench.errors import BadInputError
from badwam_bench.images import jpeg


class JpegNoiseDefense(Defense):
    """``views`` copies, each JPEG-compressed at ``quality`` plus Gaussian noise of std ``noise``; outputs averaged."""

    name = "jpeg"

    def __init__(self, views: int = 4, quality: int = 60, noise: float = 0.02):
        if isinstance(quality, float) and not quality.is_integer() or not 1 <= quality <= 100:
            raise BadInputError(f"JPEG quality must be an integer in 1..100, got {quality}")
        if int(views) != views or not 1 <= views <= 64:
            raise BadInputError(f"jpeg views must be an integer in 1..64, got {views}")
        if not math.isfinite(noise) or not 0 <= noise <= 1:
            raise BadInputError(f"jpeg noise std must be in [0, 1], got {noise}")
        self.views, self.quality, self.noise = int(views), int(quality), float(noise)

    def params(self) -> dict[str, Any]:
        return {"views": self.views, "quality": self.quality, "noise": self.noise}

    def transform(self, frames: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        compressed = jpeg(frames, self.quality)
        noisy = compressed[None] + rng.normal(0.0, self.noise, size=(self.views, *frames.shape))
        return noisy.clip(0.0, 1.0).astype(np.float32)
