"""``resize-crop``: the resize-crop ensemble (protocol §5)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from badwam_bench.defense import Defense
from badwam_bench.errors import BadInputError
from badwam_bench.images import resized_crop, resized_crop_adjoint


class ResizeCropDefense(Defense):
    """``views`` random crops of ``scale`` of each side, resized back; outputs averaged.

    Its backward is the exact adjoint of each crop and resize. The identity (BPDA's default) would
    hand a white-box attacker gradients shifted by the crop offset, and a weak attack.
    """

    name = "resize-crop"
    revision = 1

    def __init__(self, views: int = 4, scale: float = 0.9):
        if not math.isfinite(scale) or not 0 < scale <= 1:
            raise BadInputError(f"crop scale must be in (0, 1], got {scale}")
        if int(views) != views or not 1 <= views <= 64:
            raise BadInputError(f"resize-crop views must be an integer in 1..64, got {views}")
        self.views, self.scale = int(views), float(scale)

    def params(self) -> dict[str, Any]:
        return {"views": self.views, "scale": self.scale}

    def transform(self, frames: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return np.stack([resized_crop(frames, self.scale, rng) for _ in range(self.views)])

    def backward(self, grad: np.ndarray, frames: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return sum(resized_crop_adjoint(g, self.scale, rng) for g in grad)
