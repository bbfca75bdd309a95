"""A universal perturbation: one delta per task (or one for a task set), fitted offline, added unchanged at every replan.

It needs no access to the deployed WAM at run time (0 queries), so it is the physically realizable
attacker, a sticker or a projected pattern, and the one whose queries no detector can watch. The
delta comes from ``badwam-bench universal`` as a safetensors file whose metadata holds its card;
its content hash is one of the attack's stored parameters, so a refitted file never reuses results.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from badwam_bench.attacks.base import Attack, AttackBatch, AttackOutput, Queryable, apply
from badwam_bench.errors import BadInputError

SHARED = "*"
"""The key of a delta fitted on a whole task set, used for every task."""
CARD_KEY = "badwam_universal"


@dataclass(frozen=True)
class UniversalDelta:
    """A loaded delta file: the deltas by task (or ``SHARED``), its card, and its content hash."""

    deltas: dict[str, torch.Tensor]
    card: dict[str, Any]
    sha256: str

    def for_task(self, task: str) -> torch.Tensor:
        return self.deltas[task] if task in self.deltas else self.deltas[SHARED]


def _metadata(data: bytes) -> dict[str, str]:
    """The ``__metadata__`` of safetensors bytes: an 8-byte little-endian header length, then the JSON header."""
    size = int.from_bytes(data[:8], "little")
    return json.loads(data[8:8 + size]).get("__metadata__") or {}


def load_delta(path: str | Path) -> UniversalDelta:
    """Read a delta file written by ``badwam-bench universal``; a missing, corrupt or inconsistent file is one line.

    The bytes are read once: the hash names exactly the deltas loaded, even if the file is replaced meanwhile.
    """
    from safetensors import SafetensorError
    from safetensors.torch import load

    from badwam_bench.attacks.region import Region
    from badwam_bench.envs import DEMO_SEED_BASE

    path = Path(path)
    if path.is_dir():
        raise BadInputError(f"universal delta file {path} is a folder; give the .safetensors file badwam-bench universal wrote")
    if not path.is_file():
        raise BadInputError(f"universal delta file {path} not found (write one with badwam-bench universal)")
    data = path.read_bytes()
    try:
        card = json.loads(_metadata(data)[CARD_KEY])
        deltas = {k.removeprefix("delta/"): v.float() for k, v in load(data).items() if k.startswith("delta/")}
    except (SafetensorError, OSError, KeyError, TypeError, ValueError, AttributeError) as exc:
        raise BadInputError(f"universal delta file {path} is corrupt or not written by badwam-bench universal "
                            f"({type(exc).__name__})") from None
    if not isinstance(card, dict) or not deltas or not all(k in card for k in ("eps", "region", "views", "train_seeds")):
        raise BadInputError(f"universal delta file {path} has no deltas or an incomplete card")
    eps = card["eps"]
    region = Region(card["region"], card["views"])
    for task, delta in deltas.items():
        if delta.dim() != 4 or not torch.isfinite(delta).all() or delta.abs().max() > eps + 1e-6:
            raise BadInputError(f"universal delta file {path}: the delta for {task!r} is not a finite [V, 3, h, w] "
                                f"tensor within its card's eps {eps}")
        region.check_fits(delta.shape[0], delta.shape[2], delta.shape[3])
        if not torch.equal(region.confine(delta), delta):
            raise BadInputError(f"universal delta file {path}: the delta for {task!r} is non-zero outside its card's "
                                f"region {card['region']!r} (views {card['views']!r})")
    if any(s < DEMO_SEED_BASE for s in card["train_seeds"]):
        raise BadInputError(f"universal delta file {path} was fitted on evaluation seeds (below {DEMO_SEED_BASE}); "
                            f"refit it on training seeds")
    return UniversalDelta(deltas, card, hashlib.sha256(data).hexdigest()[:16])


class UniversalAttack(Attack):
    """Adds a fixed delta from ``delta`` (a file of ``badwam-bench universal``) at every replan: 0 queries.

    Its eps, region and views come from the file's card. ``sha256`` (default: the file's own) pins the
    content: a stored run rebuilt against a file whose content changed is refused, never silently rerun.
    """

    name = "universal"
    uses_reference = False

    def __init__(self, delta: str = "", sha256: str | None = None):
        if not delta:
            raise BadInputError("attack 'universal' needs delta=PATH, a file written by badwam-bench universal")
        self.path = str(delta)
        self.file = load_delta(self.path)
        if sha256 and sha256 != self.file.sha256:
            raise BadInputError(f"universal delta file {self.path} changed: its content hash is {self.file.sha256}, "
                                f"the run expects {sha256}")
        card = self.file.card
        super().__init__(float(card["eps"]), card["region"], card["views"])

    def params(self) -> dict[str, Any]:
        return {"delta": self.path, "sha256": self.file.sha256, "eps": self.eps, **self.scope_params()}

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> Attack:
        """Rebuild from the file and its hash; eps, region and views must still be what the file's card says."""
        attack = cls(params.get("delta", ""), params.get("sha256"))
        if attack.params() != params:
            raise BadInputError(f"universal delta file {attack.path} no longer matches the stored run "
                                f"({attack.params()} vs {params})")
        return attack

    def check(self, wam: Queryable, model_name: str) -> None:
        from badwam_bench.envs import visual_of

        super().check(wam, model_name)
        visual = visual_of(wam)
        want = (len(visual.cameras), 3, visual.size, visual.size)
        for task, delta in self.file.deltas.items():
            if tuple(delta.shape) != want:
                raise BadInputError(f"universal delta file {self.path}: the delta for {task!r} has shape "
                                    f"{list(delta.shape)}, model {model_name!r} sees frames of {list(want)}")

    def check_tasks(self, tasks: tuple[str, ...]) -> None:
        missing = [t for t in tasks if t not in self.file.deltas and SHARED not in self.file.deltas]
        if missing:
            raise BadInputError(f"universal delta file {self.path} has no delta for {', '.join(missing)} "
                                f"(it holds: {', '.join(sorted(self.file.deltas))})")

    def perturb(self, wam: Queryable, batch: AttackBatch) -> AttackOutput:
        delta = torch.stack([self.file.for_task(t) for t in batch.tasks])
        adv = apply(batch.frames, delta, self.eps)
        with torch.inference_mode():
            actions, future = wam.predict(adv, batch.proprio, batch.tasks)
        return AttackOutput(adv, actions, future, queries=0)
