"""Hostile command lines, in process: every one is refused in one line with exit 2, never a traceback or exit 0."""

from __future__ import annotations


import click
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from badwam_bench.cli.commands import cli
from badwam_bench.running.options import FiniteFloat, NonEmptyPath
from tests.conftest import run_main


CASES = {
    "replay of a suite": (["replay", "--task", "quick", "--out", "x.mp4"], "--task names one task"),
    "threads past int32": (["train", "--variant", "joint", "--threads", "2147483648"], "--threads"),
    "huge oversampling": (["train", "--variant", "joint", "--oversample", "reach-v3=999999999999999999"], "--oversample"),
    "infinite lr": (["train", "--variant", "joint", "--lr", "inf"], "--lr"),
    "nan training eps": (["train", "--variant", "joint", "--train-eps", "nan"], "training eps must be in"),
    "fractional pgd steps": (["run", "--attack", "pgd", "--attack-param", "steps=1.5"], "takes an integer for steps"),
    "fractional apgd steps": (["run", "--attack", "apgd", "--attack-param", "steps=1.5"], "takes an integer for steps"),
    "figures into ''": (["figures", "--out", ""], "--out"),
    "new-defense into ''": (["new-defense", "my-guard", "--out", ""], "--out"),
    "evading on a clean replay": (["replay", "--attack", "none", "--evade", "sync", "--task", "reach-v3", "--out", "x.mp4"],
                                  "--evade"),
    "plugin name with a newline": (["new-defense", "abc\n"], "plugin name"),
    "empty attack item": (["run", "--attack", "spsa,,img-pres"], "has an empty item"),
    "empty eps item": (["run", "--eps", "0.01,,0.03"], "has an empty item"),
    "empty defense": (["run", "--defense", ""], "--defense '' holds no value"),
    "only a comma": (["run", "--detectors", ","], "--detectors ',' holds no value"),
    "empty lambda": (["run", "--lambda", ""], "--lambda '' holds no value"),
    "negative seed": (["run", "--seed", "-1"], "--seed"),
    "zero episodes": (["run", "--episodes", "0"], "--episodes"),
    "nan mu": (["run", "--evade", "sync", "--mu", "nan"], "--mu"),
    "beta without trades": (["train", "--variant", "joint", "--recipe", "fgsm-rs", "--beta", "2"],
                            "--beta applies only with --recipe trades"),
    "attack steps with plain": (["train", "--variant", "joint", "--attack-steps", "5"],
                                "--attack-steps applies only with --recipe pgd or trades"),
    "training eps with plain": (["train", "--variant", "joint", "--train-eps", "0.02"],
                                "--train-eps applies only with --recipe noise or fgsm-rs or pgd or trades"),
    "workers with attacked rollouts": (["collect", "--attacked-model", "joint", "--workers", "2"],
                                       "--workers applies only with expert demos"),
    "visual with attacked rollouts": (["collect", "--attacked-model", "joint", "--visual", "v1"],
                                      "--visual applies only with expert demos"),
}


@pytest.mark.parametrize("name", list(CASES))
def test_a_known_hostile_command_is_one_line_and_exit_2(name: str, capsys, monkeypatch, tmp_path) -> None:
    monkeypatch.chdir(tmp_path)
    args, needle = CASES[name]
    code, err = run_main(args, capsys, monkeypatch)
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2 and len(lines) == 1 and "Traceback" not in err and needle in lines[0], (code, err)
    assert list(tmp_path.iterdir()) == []  # nothing written


class Accepted(AssertionError):
    """A hostile value got as far as real work."""


def _tripwires(monkeypatch: pytest.MonkeyPatch) -> None:
    """Fail at once, instead of running episodes or training, if a hostile value is accepted."""
    import badwam_bench.publishing.cascade
    import badwam_bench.training.dagger
    import badwam_bench.sim.demos
    import badwam_bench.running.execution
    import badwam_bench.running.replay
    import badwam_bench.training.train

    def accepted(*args: object, **kwargs: object) -> None:
        raise Accepted("the hostile value was accepted and real work started")

    for module, name in ((badwam_bench.running.execution, "execute"), (badwam_bench.training.train, "train_and_save"),
                         (badwam_bench.sim.demos, "collect"), (badwam_bench.training.dagger, "collect_attacked"),
                         (badwam_bench.running.replay, "replay"), (badwam_bench.publishing.cascade, "run_protocol")):
        monkeypatch.setattr(module, name, accepted)


def _fuzzable() -> list[tuple[str, str, str]]:
    """(command, option, kind) for every option whose type says what a bad value is."""
    out = []
    for name, command in cli.commands.items():
        for param in command.params:
            if not isinstance(param, click.Option) or param.is_flag or not param.opts[0].startswith("--"):
                continue
            kind = ("int" if isinstance(param.type, click.types.IntParamType) else "float" if isinstance(param.type, FiniteFloat)
                    else "path" if isinstance(param.type, NonEmptyPath) else None)
            if param.opts[0] in ("--attack", "--model", "--defense", "--eps", "--budget", "--detectors", "--lambda",
                                 "--tasks", "--task", "--executor", "--format", "--variant", "--recipe", "--kind"):
                kind = "list"
            if kind:
                out.append((name, param.opts[0], kind))
    return out


BAD = {"int": ["", "1.5", "-1", "99999999999999999999", "inf", "x", "0x10"],
       "float": ["", "inf", "-inf", "nan", "x", "1e999", "-1"],
       "path": ["", " "],
       "list": ["", ",", " , ", "a,,b", "\u200b", "none,,none", "<b>x</b>"]}
FUZZABLE = _fuzzable()
REQUIRED = {"train": ["--variant", "joint"], "replay": ["--task", "reach-v3", "--out", "x.mp4"], "submit": ["--name", "blur"],
            "new-defense": ["x-guard"], "new-detector": ["x-watch"], "new-attack": ["x-attack"]}
"""The arguments a fuzzed command needs besides the fuzzed option."""


def test_the_fuzzer_covers_only_commands_that_exist() -> None:
    assert set(REQUIRED) <= set(cli.commands) and {c for c, _, _ in FUZZABLE} <= set(cli.commands)
    assert {"run", "replay", "train", "submit"} <= {c for c, _, _ in FUZZABLE}


@settings(max_examples=300, derandomize=True, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(target=st.sampled_from(FUZZABLE), data=st.data())
def test_a_fuzzed_option_is_refused_in_one_line(target: tuple[str, str, str], data, capsys, monkeypatch, tmp_path) -> None:
    command, option, kind = target
    value = data.draw(st.sampled_from(BAD[kind]))
    if (option, value) in (("--seed", "-1"),) and command in ("collect",):
        return
    required = [str(tmp_path / a) if a == "x.mp4" else a for a in REQUIRED.get(command, [])]
    extra = [a for a in required if a != option]
    if option in required:
        extra = required[:required.index(option)] + required[required.index(option) + 2:]
    monkeypatch.chdir(tmp_path)
    _tripwires(monkeypatch)
    code, err = run_main([command, *extra, option, value], capsys, monkeypatch)
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2 and len(lines) == 1 and "Traceback" not in err, (command, option, value, code, err)


def test_the_run_seed_range_is_the_runners() -> None:
    from badwam_bench.sim.envs import DEMO_SEED_BASE
    from badwam_bench.running.options import SEED

    assert (SEED.min, SEED.max) == (0, DEMO_SEED_BASE // 10_000 - 1)  # episode seeds stay below the demos'
