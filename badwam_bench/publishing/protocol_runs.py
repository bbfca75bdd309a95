"""The protocol's runs as this installation runs them: each required run's ``RunConfig``, and what the installed
plugins can do (a model's imagined future, a detector's differentiability). The board's ``protocol`` is plain data;
everything that loads a plugin for it is here, on the run side."""

from __future__ import annotations

from typing import Any

from badwam_bench.leaderboard.protocol import RUN_SEED, RequiredRun, Suite, required_runs


def run_config(run: RequiredRun) -> Any:
    """The ``RunConfig`` that produces ``run``, built as ``badwam-bench run`` builds it."""
    from badwam_bench.running.configs import build_config
    from badwam_bench.running.options import detectors_for, evasion

    c = run.condition
    return build_config(run.model, c.attack, dict(run.params), run.defense, {}, c.adaptive,
                        detectors_for(run.model, run.detectors, True), RUN_SEED, None,
                        evasion((c.evade,), None) if c.evade else None, run.max_steps)


def installed_future(model: str) -> bool:
    """Whether the installed model ``model`` imagines a future (loads it once per process, as the runs do)."""
    from badwam_bench.running.identity import cached_model
    from badwam_bench.models import load_wam

    return cached_model(load_wam, model).exposes_future


def installed_differentiable(detector: str) -> bool:
    """Whether a white-box attack can differentiate the installed detector ``detector``."""
    from badwam_bench import registry
    from badwam_bench.detection import differentiable

    return differentiable(registry.create("detector", detector))


def installed_runs(kind: str, name: str, suite: Suite, optional: bool = False) -> list[RequiredRun]:
    """Every run the installed ``kind`` entry ``name`` needs under ``suite`` (``protocol.required_runs``)."""
    return required_runs(kind, name, suite, optional, installed_future, installed_differentiable)
