"""A second defense named ``blur``."""

from badwam_bench.defense import Defense


class Blur(Defense):
    name = "blur"

    def transform(self, frames, rng):
        return frames[None]
