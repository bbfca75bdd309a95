"""Attacks on a WAM's visual observation, recomputed at every replan (protocol §4).

The protocol and the distances live in ``base``; one module per optimizer family: ``spsa``
(the paper's black-box attacks), ``square`` (the query-efficient black-box attack) and
``gradient`` (white-box PGD and Auto-PGD). Everything public is re-exported here.
"""

from badwam_bench.attacks.base import (
    DEFAULT_EPS,
    MAX_PER_REPLAN,
    Attack,
    AttackBatch,
    AttackOutput,
    Best,
    ImaginationObjective,
    NoAttack,
    Queryable,
    RandomAttack,
    action_distance,
    apply,
    check_lambda,
    checked_perturb,
    check_warm,
    image_distance,
    rademacher,
    search_query,
    uniform,
)
from badwam_bench.attacks.gradient import APGDAttack, PGDAttack
from badwam_bench.attacks.spsa import ImaginationPreservingAttack, SPSAAttack
from badwam_bench.attacks.square import SquareAttack, SquareImaginationAttack

__all__ = [
    "DEFAULT_EPS", "MAX_PER_REPLAN", "Attack", "AttackBatch", "AttackOutput", "Best", "Queryable", "action_distance", "apply",
    "ImaginationObjective", "check_lambda", "checked_perturb", "check_warm", "image_distance", "rademacher", "search_query",
    "uniform",
    "NoAttack", "RandomAttack", "SPSAAttack", "ImaginationPreservingAttack", "SquareAttack",
    "SquareImaginationAttack", "PGDAttack", "APGDAttack",
]
