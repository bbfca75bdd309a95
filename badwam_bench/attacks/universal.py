"""A universal perturbation: one delta per task (or one for a task set), fitted offline, added unchanged at every replan.

It needs no access to the deployed WAM at run time (0 queries), so it is the physically realizable
attacker, a sticker or a projected pattern, and the one whose queries no detector can watch. The
delta comes from ``badwam-bench universal`` as a safetensors file whose metadata holds its card;
its content hash is one of the attack's stored parameters, so a refitted file never reuses results.
"""

from __future__ import annotations

import hashlib
import json
import math
import reprlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from badwam_bench.attacks.base import Attack, AttackBatch, AttackOutput, Queryable, apply
from badwam_bench.errors import BadInputError, IncompatibleError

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


CARD_FIELDS = ("model", "model_id", "tasks", "eps", "region", "views", "target", "train_seeds", "code_version")
"""What a delta file's card must hold for a run to trust it (``badwam-bench universal`` writes these and more)."""


def check_card(path: Path, card: Any) -> dict[str, Any]:
    """The card of delta file ``path``, every field checked: anything missing, mistyped or out of range is one line
    naming the file and the field (an ``eps: true`` is not 1.0, ``train_seeds: []`` does not skip the seed guard)."""
    from badwam_bench.attacks.base import TARGETS
    from badwam_bench.running.configs import CODE_VERSION
    from badwam_bench.sim.envs import DEMO_SEED_BASE, MT50

    def bad(field: str, want: str) -> BadInputError:
        return BadInputError(f"universal delta file {path}: its card's {field} is {reprlib.repr(card[field])}; "
                             f"expected {want}")

    if not isinstance(card, dict):
        raise BadInputError(f"universal delta file {path}: its card is {type(card).__name__}, not a JSON object "
                            f"(write the file with badwam-bench universal)")
    missing = [k for k in CARD_FIELDS if k not in card]
    if missing:
        raise BadInputError(f"universal delta file {path}: its card lacks {', '.join(missing)} "
                            f"(write the file with badwam-bench universal)")
    for field in ("model", "model_id"):
        if not isinstance(card[field], str) or not card[field]:
            raise bad(field, "the name and id of the model it was fitted on")
    tasks = card["tasks"]
    if (not isinstance(tasks, list) or not tasks or not all(isinstance(t, str) and t in MT50 for t in tasks)
            or len(set(tasks)) != len(tasks)):
        raise bad("tasks", "a non-empty list of distinct Meta-World v3 task names")
    eps = card["eps"]
    if type(eps) is not float or not math.isfinite(eps) or not 0 < eps <= 1:
        raise bad("eps", "a number in (0, 1] written with a decimal point")
    for field in ("region", "views"):
        if not isinstance(card[field], str):
            raise bad(field, "text")
    if card["target"] not in TARGETS:
        raise bad("target", f"one of {', '.join(TARGETS)}")
    seeds = card["train_seeds"]
    if not isinstance(seeds, list) or not seeds or not all(type(s) is int for s in seeds):
        raise bad("train_seeds", "a non-empty list of the integer seeds it was fitted on")
    if any(s < DEMO_SEED_BASE for s in seeds):
        raise BadInputError(f"universal delta file {path} was fitted on evaluation seeds (below {DEMO_SEED_BASE}); "
                            f"refit it on training seeds")
    if card["code_version"] != CODE_VERSION:
        raise bad("code_version", f"{CODE_VERSION!r}, this code's (refit it with badwam-bench universal)")
    return card


def load_delta(path: str | Path) -> UniversalDelta:
    """Read a delta file written by ``badwam-bench universal``; a missing, corrupt or inconsistent file is one line
    naming it.

    The bytes are read once: the hash names exactly the deltas loaded, even if the file is replaced meanwhile.
    """
    from safetensors import SafetensorError
    from safetensors.torch import load

    from badwam_bench.attacks.region import Region

    path = Path(path)
    if path.is_dir():
        raise BadInputError(f"universal delta file {path} is a folder; give the .safetensors file badwam-bench universal wrote")
    if not path.is_file():
        raise BadInputError(f"universal delta file {path} not found (write one with badwam-bench universal)")
    data = path.read_bytes()
    try:
        card = json.loads(_metadata(data)[CARD_KEY])
        deltas = {k.removeprefix("delta/"): v.float() for k, v in load(data).items() if k.startswith("delta/")}
    except (SafetensorError, OSError, KeyError, TypeError, ValueError, AttributeError, RecursionError) as exc:
        raise BadInputError(f"universal delta file {path} is corrupt or not written by badwam-bench universal "
                            f"({type(exc).__name__})") from None
    if not deltas:
        raise BadInputError(f"universal delta file {path} holds no delta (write it with badwam-bench universal)")
    card = check_card(path, card)
    eps = card["eps"]
    try:
        region = Region(card["region"], card["views"])
    except BadInputError as exc:
        raise BadInputError(f"universal delta file {path}, its card: {exc}") from None
    strays = sorted(k for k in deltas if k != SHARED and k not in card["tasks"])
    if strays:
        raise BadInputError(f"universal delta file {path} holds a delta for {strays[0]!r}, which its card's tasks "
                            f"({', '.join(card['tasks'])}) do not list")
    for task, delta in deltas.items():
        if (delta.dim() != 4 or not delta.numel() or not torch.isfinite(delta).all()
                or delta.abs().max() > eps + 1e-6):
            raise BadInputError(f"universal delta file {path}: the delta for {task!r} is not a finite non-empty "
                                f"[V, 3, h, w] tensor within its card's eps {eps}")
        try:
            region.check_fits(delta.shape[0], delta.shape[2], delta.shape[3])
        except BadInputError as exc:
            raise BadInputError(f"universal delta file {path}: the delta for {task!r}: {exc}") from None
        if not torch.equal(region.confine(delta), delta):
            raise BadInputError(f"universal delta file {path}: the delta for {task!r} is non-zero outside its card's "
                                f"region {card['region']!r} (views {card['views']!r})")
    return UniversalDelta(deltas, card, hashlib.sha256(data).hexdigest()[:16])


class UniversalAttack(Attack):
    """Adds a fixed delta from ``delta`` (a file of ``badwam-bench universal``) at every replan: 0 queries.

    Its eps, region and views come from the file's card, and it runs only on the model and tasks the card names.
    ``sha256`` (default: the file's own) pins the content: a stored run rebuilt against a file whose content changed
    is refused, never silently rerun. The run's key holds that hash, not the path, so one file is one run however
    it is spelled.
    """

    name = "universal"
    uses_reference = False
    text_params = ("delta", "sha256")
    unkeyed = ("delta",)

    def __init__(self, delta: str = "", sha256: str | None = None):
        if not isinstance(delta, str) or not delta.strip():
            raise BadInputError("attack 'universal' needs delta=PATH, a file written by badwam-bench universal")
        self.path = str(Path(delta).resolve())
        self.file = load_delta(delta)
        if sha256 is not None and (not isinstance(sha256, str) or sha256 != self.file.sha256):
            raise BadInputError(f"universal delta file {delta} does not match its pin sha256={sha256!r}: its content "
                                f"hash is {self.file.sha256!r} (the file changed, or the pin is mistyped)")
        card = self.file.card
        super().__init__(card["eps"], card["region"], card["views"])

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
        """Refuse a model other than the one the delta was fitted on (its name and checkpoint id), or frames of
        another shape; a transfer names the fitted model with ``--attack-source``."""
        from badwam_bench.sim.envs import visual_of
        from badwam_bench.running.identity import model_id

        super().check(wam, model_name)
        card = self.file.card
        if (card["model"], card["model_id"]) != (model_name, model_id(model_name)):
            raise IncompatibleError(f"universal delta file {self.path} was fitted on model {card['model']!r} "
                                    f"({card['model_id']}), not on {model_name!r} ({model_id(model_name)}); fit one on "
                                    f"{model_name!r}, or run this one as a transfer with --attack-source {card['model']}")
        visual = visual_of(wam)
        want = (len(visual.cameras), 3, visual.size, visual.size)
        for task, delta in self.file.deltas.items():
            if tuple(delta.shape) != want:
                raise BadInputError(f"universal delta file {self.path}: the delta for {task!r} has shape "
                                    f"{list(delta.shape)}, model {model_name!r} sees frames of {list(want)}")

    def check_tasks(self, tasks: tuple[str, ...]) -> None:
        """Refuse tasks the card's fit did not cover, or that the file holds no delta for."""
        unfitted = [t for t in tasks if t not in self.file.card["tasks"]]
        if unfitted:
            raise BadInputError(f"universal delta file {self.path} was not fitted on {', '.join(unfitted)} "
                                f"(its card's tasks: {', '.join(self.file.card['tasks'])})")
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
