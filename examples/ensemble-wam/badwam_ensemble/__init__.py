"""A model plugin: a WAM is any object with ``predict`` and ``exposes_future``, registered in one entry point."""

from __future__ import annotations

from typing import Any

import torch

from badwam_bench.models import load_wam, model_card


class EnsembleWAM:
    """The mean of the shipped ``joint`` and ``idm`` action chunks, with ``joint``'s imagined future.

    An ensemble of two differently-headed WAMs is the cheapest robustness idea to try: an attack
    must move both heads the same way. It is trained on nothing new, so its card says so.
    """

    exposes_future = True
    randomized = False  # predict draws no randomness: white-box EOT takes one sample

    def __init__(self) -> None:
        self.joint, self.idm = load_wam("joint"), load_wam("idm")
        self.visual = self.joint.visual
        self.card = {"name": "ensemble", "tasks": model_card("joint")["tasks"], "members": ["joint", "idm"],
                     "training": "none (the shipped checkpoints, averaged)"}

    @property
    def identity(self) -> str:
        """Which member checkpoints this ensemble averages (their content hashes), for the results store."""
        from badwam_bench.running.identity import model_id

        return "+".join(model_id(name) for name in ("joint", "idm"))

    def predict(self, frames: torch.Tensor, proprio: torch.Tensor, task: Any) -> tuple[torch.Tensor, torch.Tensor]:
        actions_joint, future = self.joint.predict(frames, proprio, task)
        actions_idm, _ = self.idm.predict(frames, proprio, task)
        return (actions_joint + actions_idm) / 2, future
