"""A configuration is resolved once: its attack, defense and detectors are built once per process and then travel
through validation, the store key, every job and the store without being rebuilt."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest

from badwam_bench import registry
from badwam_bench.running.configs import build_config
from badwam_bench.running.execution import execute
from badwam_bench.results.store import Store


@pytest.fixture
def builds(monkeypatch: pytest.MonkeyPatch) -> Counter:
    """Every registry build of an attack, defense or detector from here on, by (kind, name), in a process that has
    built no configuration's plugins yet."""
    from badwam_bench.running import configs

    monkeypatch.setattr(configs, "_BUILT", {})
    counted: Counter = Counter()
    real_build, real_create = registry.build, registry.create

    def build(kind: str, name: str, params: dict) -> object:
        counted[(kind, name)] += 1
        return real_build(kind, name, params)

    def create(kind: str, name: str, **options: object) -> object:
        counted[(kind, name)] += 1
        return real_create(kind, name, **options)

    monkeypatch.setattr(registry, "build", build)
    monkeypatch.setattr(registry, "create", create)
    return counted


def test_a_run_builds_each_configurations_plugins_once(tmp_path: Path, builds: Counter) -> None:
    """Two configurations through blur with a detector, 2 episodes each in 1-episode jobs, in this process: before,
    every stage (task check, validation, key, scores key, each job) built its own copies."""
    configs = [build_config("joint", "spsa", {"budget": 2}, "blur", None, True, ("aug-consistency",), 7),
               build_config("joint", "none", None, "blur", None, False, ("aug-consistency",), 7)]
    builds.clear()  # build_config reads each plugin's default parameters from a throw-away instance
    with Store(tmp_path / "r.sqlite") as store:
        results = execute(configs, "reach-v3", 2, workers=1, store=store, progress=False, batch_size=1)
    assert [len(r) for r in results.values()] == [2, 2]
    assert builds == {("attack", "spsa"): 1, ("attack", "none"): 1, ("defense", "blur"): 2,
                      ("detector", "aug-consistency"): 2}, builds  # one of each per configuration


def test_an_equal_configuration_shares_the_plugins_already_built(builds: Counter) -> None:
    first = build_config("joint", "square", {"budget": 2}, "jpeg", None, True, ("sync",))
    again = build_config("joint", "square", {"budget": 2}, "jpeg", None, True, ("sync",))
    builds.clear()
    assert first == again and first is not again
    assert first.plugins is again.plugins and first.key() == again.key()
    assert builds == {("attack", "square"): 1, ("defense", "jpeg"): 1, ("detector", "sync"): 1}


def test_the_command_line_and_the_python_api_plan_the_same_run(tmp_path: Path) -> None:
    """``badwam-bench run`` is a thin layer over ``plan_run``: the configurations it stores are the ones the API
    plans from the same settings, and ``bb.evaluate`` computes the episode ``run --attack none`` stored."""
    import badwam_bench as bb
    from badwam_bench.running.plan import RunSettings, plan_run
    from tests.conftest import run_cli

    db = tmp_path / "r.sqlite"
    proc = run_cli("run", "--model", "joint", "--attack", "none", "--defense", "blur", "--tasks", "reach-v3",
                   "--episodes", "1", "--detectors", "none", "--db", str(db))
    assert proc.returncode == 0, proc.stderr
    plan = plan_run(RunSettings("joint", "none", "blur", "reach-v3", 1))
    assert [c.defense for c in plan.configs] == ["none", "blur"]  # run always plans the undefended baseline
    assert plan_run(RunSettings("joint", "none", "blur", "reach-v3", 1, max_steps=16)).configs[1].key() != \
        plan.configs[1].key()  # a step limit is keyed
    with Store(db) as store:
        assert set(store.configs()) == {c.key() for c in plan.configs}
        (stored,) = store.episodes(plan.configs[1].key())
    (result,) = bb.evaluate("joint", "reach-v3", episodes=1, workers=1, progress=False, defense="blur")
    assert (result.seed, result.success, result.steps) == (stored["seed"], bool(stored["success"]), stored["steps"])
