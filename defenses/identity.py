"""``none``: the undefended model."""

from __future__ import annotations

import numpy as np

from badwam_bench.defense import Defense


class NoDefense(Defense):
    """Identity: the WAM is queried on the observation as it is."""

    name = "none"
    passthrough = True

    def transform(self, frames: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return frames[None]
