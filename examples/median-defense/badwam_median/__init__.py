"""A median-filter defense: the whole plugin is this class plus one entry point in pyproject.toml."""

from __future__ import annotations

import cv2
import numpy as np

from badwam_bench.defense import Defense
from badwam_bench.errors import BadInputError


class MedianDefense(Defense):
    """Median-filter every view (kernel ``size``): removes isolated pixel-level perturbations."""

    name = "median"
    deterministic = True

    def __init__(self, size: int = 3):
        if size not in (3, 5):
            raise BadInputError(f"median size must be 3 or 5, got {size}")
        self.size = size

    def params(self) -> dict:
        return {"size": self.size}

    def transform(self, frames: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        views = [cv2.medianBlur(np.ascontiguousarray(v.transpose(1, 2, 0)), self.size).transpose(2, 0, 1) for v in frames]
        return np.stack(views)[None].astype(np.float32)
