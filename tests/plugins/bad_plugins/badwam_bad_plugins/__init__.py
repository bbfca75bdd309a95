"""Plugins that break the protocol, each in one way."""

import numpy as np

from badwam_bench.defense import Defense
from badwam_bench.detection import Detector


class RaisingDefense(Defense):
    name = "raises"

    def transform(self, frames, rng):
        raise RuntimeError("out of film")


class WrongShapeDefense(Defense):
    name = "wrong-shape"

    def transform(self, frames, rng):
        return frames[:, :, :32]


class WrongDtypeDefense(Defense):
    name = "wrong-dtype"

    def transform(self, frames, rng):
        return frames[None].astype(np.float64)


class WrongArgsDefense(Defense):
    name = "wrong-args"

    def transform(self, frames):
        return frames[None]


class WrongShapeDetector(Detector):
    name = "bad-scores"

    def score(self, wam, obs):
        return np.zeros((len(obs.tasks), 2))


class WrongShapeModel:
    """A WAM whose chunk has one step too few."""

    exposes_future = False

    def predict(self, frames, proprio, task):
        import torch

        return torch.zeros(frames.shape[0], 7, 4), None


def raising_model():
    raise RuntimeError("weights not downloaded")
