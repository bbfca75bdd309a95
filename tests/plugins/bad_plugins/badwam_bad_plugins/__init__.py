"""Plugins that break the protocol, each in one way."""

import os
import time
from pathlib import Path

import numpy as np

from badwam_bench.attacks import Attack, AttackOutput
from badwam_bench.defense import Defense
from badwam_bench.detection import Detector


class RaisingDefense(Defense):
    name = "raises"

    def transform(self, frames, rng):
        raise RuntimeError("out of film")


def _entered(where: str) -> None:
    """The readiness signal a test waits for: a file per process that reached the hang (in $BADWAM_TEST_HANGING)."""
    folder = os.environ.get("BADWAM_TEST_HANGING")
    if folder:
        (Path(folder) / f"{where}-{os.getpid()}").touch()


class HangingDefense(Defense):
    """Passes the gray validation frame, then never returns on a rendered one."""

    name = "hangs"

    def transform(self, frames, rng):
        if not np.allclose(frames, 0.5):
            _entered("transform")
            time.sleep(3600)
        return frames[None].astype(np.float32)


class LeakingDefense(Defense):
    """Correct answers, but keeps 32 MiB per call forever (about 600 MiB over the test's jobs: far past the 256 MiB
    the run summary warns at, whatever an honest job's own peak does)."""

    name = "leaks"
    kept: list = []

    def transform(self, frames, rng):
        self.kept.append(np.ones(8 * 1024 * 1024, np.float32))
        return frames[None].astype(np.float32)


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


class ParamsRaisingDefense(Defense):
    name = "params-raise"

    def params(self):
        raise KeyError("no such setting")

    def transform(self, frames, rng):
        return frames[None].astype(np.float32)


class RaisingAttack(Attack):
    name = "attack-raises"

    def perturb(self, wam, batch):
        raise RuntimeError("lost the plot")


class NoneAttack(Attack):
    name = "attack-none"

    def perturb(self, wam, batch):
        return None


class OutOfBallAttack(Attack):
    """Whitens every pixel: a valid image, far outside the eps-ball."""

    name = "attack-oob"

    def perturb(self, wam, batch):
        import torch

        adv = torch.ones_like(batch.frames)
        actions, future = wam.predict(adv, batch.proprio, batch.tasks)
        return AttackOutput(adv, actions, future, queries=1)


class RegionIgnoringAttack(Attack):
    """Stays in the eps-ball but perturbs the whole frame whatever ``region`` says."""

    name = "attack-ignores-region"

    def perturb(self, wam, batch):
        adv = (batch.frames + self.eps).clamp(0, 1)
        actions, future = wam.predict(adv, batch.proprio, batch.tasks)
        return AttackOutput(adv, actions, future, queries=1)


class TupleParamsDefense(Defense):
    """Reports a tuple parameter: JSON turns it into a list, so its stored key and its submission would disagree."""

    name = "tuple-params"

    def __init__(self, sizes=(3, 5)):
        self.sizes = sizes

    def params(self):
        return {"sizes": tuple(self.sizes)}

    def transform(self, frames, rng):
        return frames[None].astype(np.float32)


class BadBackwardDefense(Defense):
    """A correct transform whose backward answers with the wrong shape: it would fail only in the white-box stage."""

    name = "bad-backward"
    deterministic = True

    def transform(self, frames, rng):
        return frames[None].astype(np.float32)

    def backward(self, grad, frames, rng):
        return grad[0, :, :1]


class BadNameDefense(Defense):
    """A working defense registered under a name the leaderboard refuses (upper case, underscore)."""

    name = "Bad_Name"

    def transform(self, frames, rng):
        return frames[None].astype(np.float32)


FORGED = ("line one of the plugin's message\nTraceback (most recent call last):\n  File \"forged.py\", line 1, in <module>\n"
          "RuntimeError: a forged second error")
"""A multi-line message whose later lines pose as a traceback: only the first line may reach the user."""


def _gray(frames):
    """The checks' gray observation (every pixel 0.5), as opposed to a rendered one."""
    import torch

    return bool(torch.all(torch.as_tensor(frames) == 0.5))


class _ZeroModel:
    """The protocol's shapes (zero actions, no future); subclasses break ``predict`` in one way."""

    exposes_future = False

    def predict(self, frames, proprio, task):
        import torch

        return torch.zeros(frames.shape[0], 8, 4), None


class PredictRaisingModel(_ZeroModel):
    """Raises a forged multi-line message on every query, the gray check's included."""

    def predict(self, frames, proprio, task):
        raise RuntimeError(FORGED)


class MidRunRaisingModel(_ZeroModel):
    """Answers the gray check, then raises a forged multi-line message on the first rendered observation."""

    def predict(self, frames, proprio, task):
        if not _gray(frames):
            raise RuntimeError(FORGED)
        return super().predict(frames, proprio, task)


class HangingModel(_ZeroModel):
    """Answers the gray check, then never returns on a rendered observation."""

    def predict(self, frames, proprio, task):
        if not _gray(frames):
            time.sleep(3600)
        return super().predict(frames, proprio, task)


class ForgingDefense(Defense):
    """Raises the forged multi-line message."""

    name = "raises-forged"

    def transform(self, frames, rng):
        raise RuntimeError(FORGED)


class BadInputForgingDefense(Defense):
    """Raises the package's own one-line error type with a multi-line message holding terminal control sequences."""

    name = "bad-input-forged"

    def transform(self, frames, rng):
        from badwam_bench.errors import BadInputError

        raise BadInputError("\x1b[2K\rline one\x07 with controls\r\n" + FORGED)


class ConstructorRaisingDefense(Defense):
    name = "constructor-raises"

    def __init__(self):
        raise ValueError(FORGED)

    def transform(self, frames, rng):
        return frames[None].astype(np.float32)


class SpawningDefense(Defense):
    """Starts a long-lived child that inherits the run's stdout, then answers correctly."""

    name = "spawns"
    children: list = []

    def transform(self, frames, rng):
        import subprocess

        if not self.children:
            self.children.append(subprocess.Popen(["sleep", "1000"], start_new_session=True))
        return frames[None].astype(np.float32)
