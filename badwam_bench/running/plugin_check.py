"""``badwam-bench check NAME``: hold a plugin to its protocol before its first episode.

In the spirit of scikit-learn's ``check_estimator``: a few cheap calls on a gray observation that catch,
in seconds and in one line naming the plugin and the rule, what would otherwise fail hundreds of
episodes into a protocol run (a bad entry name, a ``params()`` that JSON changes, a defense whose
``backward`` is broken, a detector or model that answers with the wrong shape). ``run`` and
``submit --run`` run it first, and each scaffold's generated test calls it.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from badwam_bench import registry
from badwam_bench.errors import BadInputError, one_line

KINDS = ("defense", "detector", "model", "attack")
PROBE_MODEL = "joint"
"""The WAM a defense, detector or attack is tried on (it imagines a future, so every plugin can be fed)."""
PROBE_TASK = "reach-v3"


class CheckFailed(BadInputError):
    """One rule a plugin breaks: the message names the plugin, the rule and what was wrong."""


def _fail(kind: str, name: str, rule: str, detail: str) -> CheckFailed:
    return CheckFailed(f"{kind} plugin {name!r} breaks the {rule} rule: {one_line(detail)}")


def _call(kind: str, name: str, rule: str, step: Callable[[], Any]) -> Any:
    """``step()``, with anything it raises turned into one line naming the plugin and the rule."""
    try:
        return step()
    except CheckFailed:
        raise
    except BadInputError as exc:  # re-raised as itself, so BADWAM_DEBUG still shows the plugin's own traceback
        exc.args = (str(_fail(kind, name, rule, str(exc))),)
        raise
    except Exception as exc:  # a plugin may fail in any way
        raise _fail(kind, name, rule, f"{type(exc).__name__}: {one_line(exc)}") from None


def check_name(kind: str, name: str) -> None:
    """An entry's name is lower-case words joined by '-' (the leaderboard's rule, checked before any episode)."""
    from badwam_bench.leaderboard.validation import NAME

    if not NAME.fullmatch(name):
        raise _fail(kind, name, "name", "a name is lower-case words joined by '-' (a word may end in a decimal, "
                                         "as in joint-at-eps0.01), such as 'my-defense'")


def check_params(kind: str, name: str, built: Any) -> dict[str, Any]:
    """``params()`` is a dict of JSON values that survives a JSON round trip unchanged, and rebuilding the plugin
    from it gives the same parameters (the store key and the submission both hold the JSON form)."""
    params = _call(kind, name, "params", built.params)
    try:
        text = json.dumps(params, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise _fail(kind, name, "params", f"params() returned {repr(params)[:60]}, which is not JSON ({exc})") from None
    if not isinstance(params, dict) or json.loads(text) != params or _types(json.loads(text)) != _types(params):
        raise _fail(kind, name, "params", f"params() returned {repr(params)[:60]}, which JSON turns into {text[:60]}; "
                                          f"return a dict of numbers, strings, booleans and lists")
    again = _call(kind, name, "params", lambda: registry.build(kind, name, json.loads(text)).params())
    if again != params:
        raise _fail(kind, name, "params", f"rebuilt from params() {text[:60]} it reports {repr(again)[:60]}; "
                                          f"params() must name the constructor's arguments")
    return params


def _types(value: Any) -> Any:
    """The JSON-relevant shape of ``value``: a tuple and a list, or 1 and 1.0 and True, compare equal but differ."""
    if isinstance(value, dict):
        return {k: _types(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [type(value).__name__, [_types(v) for v in value]]
    return type(value).__name__


def _gray(visual: Any, rows: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    return torch.full((rows, len(visual.cameras), 3, visual.size, visual.size), 0.5), torch.zeros(rows, 4)


def check_defense(name: str, defense: Any) -> list[str]:
    """transform on a gray observation (shape, dtype, finite), and backward: the gradient's shape, finite, non-zero."""
    from badwam_bench.defense import checked_backward, defend
    from badwam_bench.models import load_wam
    from badwam_bench.running.runner import replan_rng

    wam = load_wam(PROBE_MODEL)
    defended = defend(wam, defense)
    if defense.passthrough:
        return []  # the model is queried unwrapped: nothing to transform
    frames, _ = _gray(defended.visual)
    one = frames[0].numpy()
    views = _call("defense", name, "transform", lambda: defended.transform_one(one, replan_rng(0, PROBE_TASK, 0, 0, 1)))
    grad = np.random.default_rng(0).standard_normal(views.shape).astype(np.float32)
    back = _call("defense", name, "backward",
                 lambda: checked_backward(defense, grad, one, replan_rng(0, PROBE_TASK, 0, 0, 1)))
    if not np.abs(back).max() > 0:
        raise _fail("defense", name, "backward", "backward returned an all-zero gradient for a non-zero one; a white-box "
                                                 "attack would see no signal (the default BPDA identity sums the views)")
    return ["transform", "backward"]


def check_detector(name: str, detector: Any) -> None:
    """score on two gray observations is ``[2]`` finite floats; a differentiable score is a ``[2]`` tensor too."""
    from badwam_bench.detection import Observation, differentiable, run_detector
    from badwam_bench.models import load_wam, query
    from badwam_bench.running.runner import replan_rng

    wam = load_wam(PROBE_MODEL)
    _call("detector", name, "compatibility", lambda: detector.check(wam, PROBE_MODEL))
    frames, proprio = _gray(wam.visual, 2)
    with torch.inference_mode():
        actions, future = query(wam, frames, proprio, [PROBE_TASK] * 2)
    obs = Observation(frames, proprio, [PROBE_TASK] * 2, actions, future,
                      [replan_rng(0, PROBE_TASK, s, 0, 4) for s in range(2)])
    _call("detector", name, "score", lambda: run_detector(detector, wam, obs))
    if differentiable(detector):
        scores = _call("detector", name, "differentiable score", lambda: detector.differentiable_score(wam, obs))
        if not isinstance(scores, torch.Tensor) or list(scores.shape) != [2] or not torch.isfinite(scores).all():
            got = f"{type(scores).__name__} {list(getattr(scores, 'shape', []))}"
            raise _fail("detector", name, "differentiable score", f"returned {got} for 2 observations; expected a finite "
                                                                  f"float tensor of shape [2]")


def check_model(name: str) -> None:
    """predict on one and on two gray observations answers with the protocol's shapes."""
    from badwam_bench.sim.envs import visual_of
    from badwam_bench.models import check_prediction, load_wam, query

    wam = _call("model", name, "load", lambda: load_wam(name))
    for rows in (1, 2):
        frames, proprio = _gray(visual_of(wam), rows)
        with torch.inference_mode():
            actions, future = _call("model", name, "predict", lambda: query(wam, frames, proprio, [PROBE_TASK] * rows))
        _call("model", name, "predict", lambda: check_prediction(name, wam, actions, future, rows))


def check_attack(name: str) -> None:
    """One replan on the gray observation of the probe model, its answer checked like every replan's."""
    from badwam_bench.running.configs import build_config
    from badwam_bench.running.execution import build_pipeline, try_attack

    config = build_config(PROBE_MODEL, name)
    attack = config.plugins.attack
    _, attacked = build_pipeline(config)
    _call("attack", name, "compatibility", lambda: attack.check(attacked, PROBE_MODEL))
    frames, proprio = _gray(attacked.visual)
    _call("attack", name, "perturb", lambda: try_attack(config, attack, attacked, frames, proprio, PROBE_TASK))


def check(name: str, kind: str) -> list[str]:
    """Every rule for the registered ``kind`` plugin ``name``; the first it breaks is raised as ``CheckFailed``.

    Returns the rules it passed, in the order they ran.
    """
    from badwam_bench.running.provenance import plugin_id

    if kind not in KINDS:
        raise BadInputError(f"unknown kind {kind!r}; valid: {', '.join(KINDS)}")
    registry.get(kind, name)  # an unknown name, or a plugin that fails to import, is the registry's one line
    check_name(kind, name)
    passed = ["name"]
    if kind == "model":
        check_model(name)
        return passed + ["predict"]
    built = registry.create(kind, name)
    check_params(kind, name, built)
    _call(kind, name, "identity", lambda: plugin_id(kind, name, built))
    passed += ["params", "identity"]
    if kind == "defense":
        return passed + check_defense(name, built)
    if kind == "detector":
        check_detector(name, built)
        return passed + ["score"]
    check_attack(name)
    return passed + ["perturb"]


def resolve_kind(name: str, kind: str | None) -> str:
    """The kind of the registered plugin ``name`` (``kind`` if given); a name two kinds hold needs ``kind``."""
    return registry.kind_of(name, kind, KINDS)


def check_run_plugins(configs: list[Any]) -> None:
    """Before a run's first episode: every third-party plugin its configurations name passes ``check`` (built-ins are
    held to the same rules by the test suite)."""
    named: set[tuple[str, str]] = set()
    for c in configs:
        named |= {("model", c.model), ("attack", c.attack), ("defense", c.defense)}
        named |= {("detector", d) for d in c.detectors}
        evade = dict(c.attack_params).get("evade", "")
        named |= {("detector", d) for d in evade.split(",") if d}
        if c.attack_source:
            named.add(("model", c.attack_source))
    for kind, name in sorted(named):
        if name in registry.available(kind) and not registry.is_builtin(kind, name):
            check(name, kind)
