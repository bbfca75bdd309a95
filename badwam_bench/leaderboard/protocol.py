"""Protocol v2: which episodes and attack conditions every submission of a kind must hold.

Like RobustBench's threat models, two tracks are ranked on their own: the *query* track (black-box
attacks, the paper's threat model of a WAM behind an API, adaptive ones included) and the
*white-box* track (adaptive apgd through the defense, BPDA/EOT, with its required strength checks:
apgd with more EOT samples and plain PGD). The overall worst case spans both.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from badwam_bench.attacks.base import DEFAULT_EPS
from badwam_bench.envs import MT10, QUICK

SCHEMA_VERSION = 2
KINDS = ("defense", "detector", "model")
GROUPS = {"defense": "badwam_bench.defenses", "detector": "badwam_bench.detectors", "model": "badwam_bench.models"}
TRACKS = ("query", "white-box")
QUERY_ATTACKS = ("spsa", "img-pres", "square", "square-img-pres")
"""The query track's attack set; img-pres and square-img-pres need a model with an imagined future."""
FUTURE_ATTACKS = ("img-pres", "square-img-pres")
WHITE_BOX_ATTACKS = ("apgd",)
EVADING_ATTACKS = ("square", "apgd")
"""Detectors are ranked against these, run with ``--evade DETECTOR`` (apgd only for a differentiable detector)."""
WHITE_BOX_CHECKS = (("apgd", {"eot": 4}), ("pgd", {}))
"""White-box variants every defense and model submission holds (adaptive, every protocol episode): apgd
with 4 EOT samples per step, and plain PGD. The white-box track is the per-episode worst case over apgd
and these, the same set for every entry (the strongest attacker counts; a deterministic defense's EOT
samples are one query, so they cost it nothing)."""
CONVERGENCE_CHECKS = (("apgd", {"eot": 8}), ("apgd", {"steps": 64}), ("apgd", {"warm": True}))
"""Optional variants a submission carries when its store has them (more EOT samples, 4x the steps, the
perturbation kept across replans): shown beside the entry and, when present, counted in its white-box
worst case, since the strongest attacker counts. If the most EOT samples tried still lower success, the
page flags the white-box number as an upper bound."""
STRENGTH_CHECKS = WHITE_BOX_CHECKS + CONVERGENCE_CHECKS
DEFENSE_MODELS = ("idm", "joint")
"""The WAMs a defense or detector is evaluated on under the quick and full protocols."""
RUN_SEED = 0
BUDGET = 16


@dataclass(frozen=True)
class Suite:
    """Tasks and episodes of one published protocol."""

    name: str
    tasks: tuple[str, ...]
    episodes: int
    models: tuple[str, ...] = DEFENSE_MODELS
    """The WAMs a defense or detector entry runs on (a model entry runs on itself)."""

    @property
    def seeds(self) -> list[int]:
        return [RUN_SEED * 10_000 + e for e in range(self.episodes)]


SUITES = {"quick": Suite("quick", tuple(sorted(QUICK)), 10), "full": Suite("full", tuple(sorted(MT10)), 20),
          "smoke": Suite("smoke", ("reach-v3",), 1, ("joint",))}
"""``quick`` is the published default, ``full`` the paper-scale sweep (``submit --full``), ``smoke`` one episode
per condition on joint alone, for checking a plugin end to end in minutes (``submit --smoke``; never comparable
to the others)."""


@dataclass(frozen=True, order=True)
class Condition:
    """One attacked (or clean) run a submission must hold: attack, adaptive, evaded detector, track."""

    attack: str
    adaptive: bool = False
    evade: str = ""
    track: str = "clean"

    def label(self) -> str:
        text = "clean" if self.attack == "none" else self.attack
        if self.evade:
            text += f" evading {self.evade}"
        return text + (" (adaptive)" if self.adaptive else "")

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def success_conditions(defense: str, exposes_future: bool) -> list[Condition]:
    """The conditions of a defense (or, with ``defense`` 'none', a model) entry: clean, the query track, white-box.

    Against the identity defense an adaptive attack is the non-adaptive one, so 'none' holds only those.
    """
    modes = (False,) if defense == "none" else (False, True)
    query = [Condition(a, ad, "", "query") for a in QUERY_ATTACKS if exposes_future or a not in FUTURE_ATTACKS
             for ad in modes]
    white = [Condition(a, defense != "none", "", "white-box") for a in WHITE_BOX_ATTACKS]
    return [Condition("none"), *query, *white]


def detector_conditions(detector: str, differentiable: bool) -> list[Condition]:
    """A detector entry's positives: the undefended query and white-box attacks, and the attacks evading it."""
    plain = [Condition(a, False, "", "query") for a in QUERY_ATTACKS] + [Condition(a, False, "", "white-box")
                                                                          for a in WHITE_BOX_ATTACKS]
    evading = [Condition(a, False, detector, "white-box" if a in WHITE_BOX_ATTACKS else "query")
               for a in EVADING_ATTACKS if differentiable or a not in WHITE_BOX_ATTACKS]
    return [Condition("none"), *plain, *evading]


def checks_adaptive(kind: str, entry_point: str) -> bool:
    """Whether an entry's strength checks run adaptive: through a defense, yes; undefended (none, a model), no."""
    return kind == "defense" and entry_point != "none"


def describe(suite: Suite) -> dict[str, Any]:
    """The protocol fields every v2 submission carries, checked against the store and against this code."""
    return {"version": SCHEMA_VERSION, "name": suite.name, "tasks": list(suite.tasks), "seeds": suite.seeds,
            "run_seed": RUN_SEED, "eps": DEFAULT_EPS, "budget": BUDGET}
