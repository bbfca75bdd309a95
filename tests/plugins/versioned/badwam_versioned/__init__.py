"""A pass-through defense identified by its distribution version and by the contents of its weights file."""

from pathlib import Path

import numpy as np

from badwam_bench.defense import Defense

WEIGHTS = Path(__file__).with_name("weights.txt")


class VersionedDefense(Defense):
    name = "versioned"
    deterministic = True

    def identity(self):
        return WEIGHTS.read_text().strip()

    def transform(self, frames, rng):
        return frames[None].astype(np.float32)
