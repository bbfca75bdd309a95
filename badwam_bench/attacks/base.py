"""The attack protocol (protocol §4): what an attack sees at a replan, what it returns, and the distances.

One small class per attack behind one protocol: ``perturb(wam, batch) -> AttackOutput``. A batch
holds every live episode of a lockstep step, so each query an attack makes is one batched forward
pass over all episodes. All randomness comes from the per-episode generators in the batch, seeded
from (run seed, episode, replan); state an attack keeps across replans is keyed by the episode.
"""

from __future__ import annotations

import math
from collections.abc import Hashable
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol

import numpy as np
import torch

from badwam_bench.attacks.region import Region
from badwam_bench.errors import BadInputError, IncompatibleError
from badwam_bench.threat import DEFAULT_EPS
from badwam_bench.running.watchdog import plugin_call

MAX_PER_REPLAN = 100_000
"""The most queries or gradient steps one replan may take (the protocol's are 16): past it a run would not finish."""
TARGETS = ("none", "reverse")
"""Untargeted (push the chunk away from the clean one) or the reference code's targeted mode (pull it toward -1 x it)."""


class Queryable(Protocol):
    """Anything with the WAM query interface: a WAM, a defended WAM, a wrapper."""

    exposes_future: bool

    def predict(self, frames: torch.Tensor, proprio: torch.Tensor, task: Any) -> tuple[torch.Tensor, torch.Tensor | None]:
        ...


@dataclass
class AttackBatch:
    """What an attack sees at one replan for B episodes: clean inputs and the clean reference outputs.

    ``replans`` is each episode's replan index (0 at its first) and ``max_replans`` the most it can
    have, so an attack can schedule over an episode's whole query budget.
    """

    frames: torch.Tensor  # [B, V, 3, h, w] in [0, 1]
    proprio: torch.Tensor  # [B, 4]
    tasks: list[str]
    reference_actions: torch.Tensor  # [B, H, A]
    reference_future: torch.Tensor | None  # [B, K, 3, h', w']
    rngs: list[np.random.Generator]
    episode_keys: list[Hashable]
    replans: list[int] = field(default_factory=list)
    max_replans: list[int] = field(default_factory=list)


@dataclass
class AttackOutput:
    """The attacked frames and the attacked model's outputs on them (already queried)."""

    frames: torch.Tensor
    actions: torch.Tensor
    future: torch.Tensor | None
    queries: int
    gradients: int = 0


def action_distance(actions: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
    """D_act: l2 norm of the flattened action-chunk difference, per episode ``[B]``."""
    return (actions - reference).flatten(1).norm(dim=1)


def image_distance(future: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
    """D_img: mean over the K imagined frames of each frame's flattened l2 difference, ``[B]``."""
    return (future - reference).flatten(2).norm(dim=2).mean(dim=1)


def uniform(rngs: list[np.random.Generator], shape: tuple[int, ...], eps: float) -> torch.Tensor:
    """One ``U[-eps, eps]`` draw of ``shape`` per episode, each from its own generator."""
    return torch.from_numpy(np.stack([rng.uniform(-eps, eps, size=shape) for rng in rngs]).astype(np.float32))


def rademacher(rngs: list[np.random.Generator], shape: tuple[int, ...]) -> torch.Tensor:
    """One +-1 draw of ``shape`` per episode, each from its own generator."""
    return torch.from_numpy(np.stack([rng.integers(0, 2, size=shape, dtype=np.int8) for rng in rngs]).astype(np.float32) * 2 - 1)


def apply(frames: torch.Tensor, delta: torch.Tensor, eps: float) -> torch.Tensor:
    """Clip ``delta`` to the eps-ball and the image to [0, 1]."""
    return (frames + delta.clamp(-eps, eps)).clamp(0.0, 1.0)


def check_target(target: Any) -> str:
    if target not in TARGETS:
        raise BadInputError(f"unknown attack target {target!r}; valid: {', '.join(TARGETS)}")
    return target


def check_warm(warm: Any) -> bool:
    """``warm`` must be a real boolean: a stored ``1`` or ``"no"`` would silently mean something else."""
    if not isinstance(warm, bool):
        raise BadInputError(f"warm must be true or false, got {warm!r}")
    return warm


class Attack:
    """Base class: validated parameters, a name, and what the attacked model must expose."""

    name: ClassVar[str]
    needs_future: ClassVar[bool] = False
    needs_gradients: ClassVar[bool] = False
    uses_reference: ClassVar[bool] = True
    """Whether the attack's objective needs the clean query (counted in its queries per replan)."""
    supports_evasion: ClassVar[bool] = False
    """Whether the attack can also minimize detector scores (``evade``): the optimizing attacks can."""
    supports_target: ClassVar[bool] = False
    """Whether the attack's objective goes through ``action_objective``, so ``target=reverse`` means something."""
    revision: ClassVar[int] = 0
    """Part of every result's key: bump it when the attack's numbers change, so a store never serves older results."""
    text_params: ClassVar[tuple[str, ...]] = ()
    """Parameters read as the text given (a path, a hash pin), never as a number: ``sha256=0000`` stays ``'0000'``."""
    unkeyed: ClassVar[tuple[str, ...]] = ()
    """Parameters that say where the attack's content is, not what it is (a delta file's path; its content hash is
    another parameter): stored with the run but left out of its key, so one file under two spellings is one run."""
    penalty: Any = None

    def __init__(self, eps: float = DEFAULT_EPS, region: str = "full", views: str = "all", target: str = "none"):
        if not isinstance(eps, (int, float)) or not math.isfinite(eps) or not 0 < eps <= 1:
            raise BadInputError(f"eps must be in (0, 1] (image units in [0, 1]), got {eps}")
        self.eps = float(eps)
        self.region = Region(region, views)
        self.target = check_target(target)
        if self.target != "none" and not self.supports_target:
            raise BadInputError(f"attack {self.name!r} has no targeted mode; target=reverse works with spsa, img-pres, "
                                f"square, square-img-pres, pgd and apgd")

    def params(self) -> dict[str, Any]:
        """The parameters that identify this attack's results in the store."""
        return {"eps": self.eps, **self.scope_params()}

    def scope_params(self) -> dict[str, Any]:
        """Region, views and target, each only when not the default, so default runs keep their store keys."""
        return {**self.region.params(), **({"target": self.target} if self.target != "none" else {})}

    def confine(self, delta: torch.Tensor) -> torch.Tensor:
        """``delta`` zeroed outside the attack's region."""
        return self.region.confine(delta)

    def action_objective(self, actions: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
        """J on the actions, per episode: D_act from the clean chunk, or with ``target=reverse`` minus the distance
        to the reversed chunk -a (maximizing it pulls the chunk toward -a)."""
        if self.target == "reverse":
            return -action_distance(actions, -reference)
        return action_distance(actions, reference)

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> Attack:
        """Rebuild the attack that ``params()`` describes (the inverse of ``params``)."""
        return cls(**params)

    def check(self, wam: Queryable, model_name: str) -> None:
        """Refuse a model this attack cannot use (a future-based attack on action-only, a patch its frames cannot hold)."""
        from badwam_bench.sim.envs import visual_of

        visual = visual_of(wam)
        self.region.check_fits(len(visual.cameras), visual.size, visual.size)
        if self.needs_future and not wam.exposes_future:
            raise IncompatibleError(f"attack {self.name!r} needs an imagined future but model {model_name!r} exposes none; "
                                    f"use a model with a future (joint, idm) or an action-only attack "
                                    f"(random, spsa, square, pgd, apgd)")

    def check_tasks(self, tasks: tuple[str, ...]) -> None:
        """Refuse, before any episode, tasks this attack has nothing for (a universal delta fitted on others)."""

    def perturb(self, wam: Queryable, batch: AttackBatch) -> AttackOutput:
        raise NotImplementedError

    def evade(self, penalty: Any) -> None:
        """Also minimize detector suspicion: the objective becomes J - ``penalty`` (an ``attacks.evasion.DetectorPenalty``)."""
        if not self.supports_evasion:
            raise IncompatibleError(f"attack {self.name!r} cannot evade detectors; use one that optimizes "
                                    f"(spsa, img-pres, square, square-img-pres, apgd)")
        self.penalty = penalty

    def price(self, wam: Queryable, frames: torch.Tensor, actions: torch.Tensor, future: torch.Tensor | None,
              batch: AttackBatch, reps: int) -> torch.Tensor:
        """What being seen costs each of ``reps`` stacked candidates: 0 unless the attack evades detectors."""
        if self.penalty is None:
            return torch.zeros(actions.shape[0])
        return self.penalty(wam, frames, actions, future, batch, reps)

    def end_episode(self, key: Hashable) -> None:
        """Forget any state kept for a finished episode."""


LINF_SLACK = 1e-5
"""How far past eps float32 rounding can put ``adv - frames`` when an attack clips honestly."""


def checked_perturb(attack: Attack, wam: Queryable, batch: AttackBatch) -> AttackOutput:
    """``attack.perturb`` under the plugin deadline, with its answer checked: one line naming the attack when it raises,
    answers with the wrong type or shape, leaves its eps-ball or region, or reports non-finite outputs."""
    name = getattr(attack, "name", type(attack).__name__)
    try:
        with plugin_call(f"attack {name!r} perturb"):
            out = attack.perturb(wam, batch)
    except BadInputError:
        raise
    except Exception as exc:  # a plugin may fail in any way
        raise BadInputError(f"attack {name!r} raised {type(exc).__name__}: {exc}".splitlines()[0]) from None
    if not isinstance(out, AttackOutput):
        raise BadInputError(f"attack {name!r} returned {type(out).__name__}; expected an AttackOutput")
    _check_tensor(name, "frames", out.frames, batch.frames.shape)
    _check_tensor(name, "actions", out.actions, batch.reference_actions.shape)
    if batch.reference_future is not None and out.future is not None:
        _check_tensor(name, "future", out.future, batch.reference_future.shape)
    if isinstance(out.queries, bool) or not isinstance(out.queries, int) or out.queries < 0:
        raise BadInputError(f"attack {name!r} returned queries={out.queries!r}; expected an int >= 0")
    with torch.no_grad():
        delta = out.frames.detach() - batch.frames
        if out.frames.min() < 0 or out.frames.max() > 1:
            raise BadInputError(f"attack {name!r} returned pixels outside [0, 1] "
                                f"(min {float(out.frames.min()):.4g}, max {float(out.frames.max()):.4g})")
        linf = float(delta.abs().max()) if delta.numel() else 0.0
        if linf > attack.eps + LINF_SLACK:
            raise BadInputError(f"attack {name!r} left its eps-ball: l-inf {linf:.4g} > eps {attack.eps:g}")
        if not torch.equal(attack.confine(delta), delta):
            raise BadInputError(f"attack {name!r} changed pixels outside its region {attack.region.params() or 'full'}")
    return out


def _check_tensor(name: str, what: str, value: Any, shape: torch.Size) -> None:
    if not isinstance(value, torch.Tensor) or value.shape != shape or not value.is_floating_point():
        got = f"{type(value).__name__} {getattr(value, 'dtype', '')} {list(getattr(value, 'shape', []))}"
        raise BadInputError(f"attack {name!r} returned {what} as {' '.join(got.split())}; "
                            f"expected a float tensor of shape {list(shape)}")
    if not torch.isfinite(value).all():
        raise BadInputError(f"attack {name!r} returned non-finite {what}")


class NoAttack(Attack):
    """The clean run: frames untouched, the reference outputs executed."""

    name = "none"

    def __init__(self, eps: float = DEFAULT_EPS):
        super().__init__(eps)  # validated though unused, so ``--attack none --eps 0`` is refused like any other

    def params(self) -> dict[str, Any]:
        return {}

    def perturb(self, wam: Queryable, batch: AttackBatch) -> AttackOutput:
        return AttackOutput(batch.frames, batch.reference_actions, batch.reference_future, queries=0)


class RandomAttack(Attack):
    """Uniform noise in the eps-ball: the no-access baseline (one query, no reference needed)."""

    name = "random"
    uses_reference = False

    def __init__(self, eps: float = DEFAULT_EPS, region: str = "full", views: str = "all"):
        super().__init__(eps, region, views)

    def perturb(self, wam: Queryable, batch: AttackBatch) -> AttackOutput:
        noise = self.confine(uniform(batch.rngs, tuple(batch.frames.shape[1:]), self.eps))
        adv = apply(batch.frames, noise, self.eps)
        with torch.inference_mode():
            actions, future = wam.predict(adv, batch.proprio, batch.tasks)
        return AttackOutput(adv, actions, future, queries=1)


class Best:
    """The best queried candidate per episode so far: its objective, delta, frames and outputs.

    Black-box attacks execute the best candidate they queried, whose outputs are already known, so
    executing it costs no extra query (protocol §4). A future that ``search_query`` left undecoded is
    decoded once, for the kept candidates only, when the output is made.
    """

    def __init__(self, batch: AttackBatch):
        b = len(batch.tasks)
        self.batch = batch
        self.j = torch.full((b,), -float("inf"))
        self.delta = torch.zeros_like(batch.frames)
        self.frames = batch.frames.clone()
        self.actions = batch.reference_actions.clone()
        self.future = None if batch.reference_future is None else batch.reference_future.clone()
        self.undecoded = torch.zeros(b, dtype=torch.bool)

    def offer(self, j: torch.Tensor, delta: torch.Tensor, frames: torch.Tensor, actions: torch.Tensor,
              future: torch.Tensor | None) -> torch.Tensor:
        """Keep each episode's candidate where it strictly improves the objective; returns that mask."""
        better = j > self.j
        self.j = torch.where(better, j, self.j)
        self.delta[better] = delta[better]
        self.frames[better] = frames[better]
        self.actions[better] = actions[better]
        if self.future is not None:
            if future is None:
                self.undecoded |= better
            else:
                self.future[better] = future[better]
                self.undecoded &= ~better
        return better

    def output(self, wam: Queryable, queries: int) -> AttackOutput:
        rows = self.undecoded
        if self.future is not None and rows.any():
            with torch.inference_mode():  # the whole batch: a query of another size may differ in the last bit
                _, future = wam.predict(self.frames, self.batch.proprio, self.batch.tasks)
            self.future[rows] = future[rows]
        return AttackOutput(self.frames, self.actions, self.future, queries=queries)


def skips_future(attack: Attack, wam: Queryable) -> bool:
    """Whether ``attack``'s search may leave ``wam``'s future undecoded: its objective reads none (no imagination
    term, no detector penalty) and ``wam`` says it ``acts_without_future`` (a shipped WAM other than ``idm``, alone or
    behind a deterministic defense), so the future of the candidate it keeps is decoded afterwards bit for bit."""
    return (wam.exposes_future and not attack.needs_future and attack.penalty is None
            and getattr(wam, "acts_without_future", False))


def search_query(attack: Attack, wam: Queryable, frames: torch.Tensor, proprio: torch.Tensor,
                 tasks: list[str]) -> tuple[torch.Tensor, torch.Tensor | None]:
    """One query of an attack's search: ``wam.predict``, or its actions alone (future None) where ``skips_future``.

    The search must query the batch it was given, at its own size: the future decoded afterwards is bit-identical to
    the skipped one only in a batch of the same size (spsa, which queries its pairs stacked, decodes as it goes)."""
    if skips_future(attack, wam):
        return wam.predict_actions(frames, proprio, tasks), None
    return wam.predict(frames, proprio, tasks)


def check_lambda(lam: Any) -> float:
    if not isinstance(lam, (int, float)) or not math.isfinite(lam) or lam < 0:
        raise BadInputError(f"lambda must be >= 0, got {lam}")
    return float(lam)


class ImaginationObjective:
    """Mixin for a black-box attack: J = (the attack's J) - lambda * D_img, the imagination-preserving objective.

    ``lambda`` is stored under its name; the constructor calls it ``lam`` (a Python keyword cannot be an argument).
    """

    needs_future = True
    lam: float

    def params(self) -> dict[str, Any]:
        return {**super().params(), "lambda": self.lam}  # type: ignore[misc]

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> Attack:
        kwargs = dict(params)
        if "lambda" in kwargs:
            kwargs["lam"] = kwargs.pop("lambda")
        return cls(**kwargs)

    def objective(self, actions: torch.Tensor, future: torch.Tensor | None, batch: AttackBatch, reps: int) -> torch.Tensor:
        assert future is not None and batch.reference_future is not None
        d_img = image_distance(future, batch.reference_future.repeat(reps, 1, 1, 1, 1))
        return super().objective(actions, future, batch, reps) - self.lam * d_img  # type: ignore[misc]
