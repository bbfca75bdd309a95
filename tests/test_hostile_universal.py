"""Hostile universal cards and attack spellings (issue 37): a delta replays only on the model and tasks its card names,
every card field is checked, one attack spelled two ways is one store key, and an option an attack ignores, or an
empty value, is a one-line error."""

from __future__ import annotations

import hashlib
import json
import re
import tempfile
from pathlib import Path
from typing import Any

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from badwam_bench import registry
from badwam_bench.running import options
from badwam_bench.attacks.base import TARGETS
from badwam_bench.attacks.region import POSITIONS, Region
from badwam_bench.attacks.universal import CARD_FIELDS, load_delta
from badwam_bench.running.configs import CODE_VERSION, build_config, check_trained_tasks
from badwam_bench.sim.envs import DEMO_SEED_BASE, MT50
from badwam_bench.errors import BadInputError, IncompatibleError
from badwam_bench.running.execution import validate
from badwam_bench.running.identity import model_id
from badwam_bench.results.store import Store
from badwam_bench.training.universal import save_delta
from tests.conftest import assert_one_line_error, run_cli, run_main

FAST = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def card_for(fitted_on: str = "joint", **changes: Any) -> dict[str, Any]:
    """The card ``badwam-bench universal`` writes for a shared full-frame delta fitted on ``fitted_on`` for push-v3,
    with ``changes``."""
    card = {"model": fitted_on, "model_id": model_id(fitted_on), "tasks": ["push-v3"], "per_task": False, "eps": 0.03,
            "region": "full", "views": "all", "target": "none", "method": "gradient", "steps": 1,
            "train_seeds": [DEMO_SEED_BASE + 1_000_000], "frames": 1, "seed": 0, "code_version": CODE_VERSION,
            "train_objective": {"*": 0.1}}
    return {**card, **changes}


def write(path: Path, card: dict[str, Any], delta: torch.Tensor | None = None) -> Path:
    """A delta file written by the project's own ``save_delta`` (no fit: the card is the subject)."""
    save_delta(path, {"*": torch.zeros(2, 3, 64, 64) if delta is None else delta}, card)
    return path


def one_line(code: int, err: str, *needles: str) -> None:
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2 and len(lines) == 1 and "Traceback" not in err, (code, err)
    for needle in needles:
        assert needle in lines[0], lines[0]


# --- 1. universal cards ------------------------------------------------------------------------------------------

json_values = st.recursive(st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=8),
                           lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=4), inner, max_size=3),
                           max_leaves=6)
field_values = {
    "eps": st.floats(allow_nan=False) | st.integers() | st.booleans() | st.text(max_size=5),
    "train_seeds": st.lists(st.integers(-5, 3 * DEMO_SEED_BASE) | st.booleans() | st.floats(allow_nan=False), max_size=3),
    "tasks": st.lists(st.sampled_from([*MT50[:3], "push-v3", "push-v2", ""]) | st.integers(), max_size=3),
    "target": st.sampled_from([*TARGETS, "Reverse", "", "none "]) | json_values,
    "region": st.sampled_from(["full", "patch:32@bottom-right", "patch:0032@center", "patch:٣٢@center", "blob"]) | json_values,
    "code_version": st.sampled_from([CODE_VERSION, "0.2.0", "", CODE_VERSION + " "]) | json_values,
}


@FAST
@given(field=st.sampled_from(CARD_FIELDS), data=st.data())
def test_any_card_field_value_loads_valid_or_is_one_line_naming_the_file(field: str, data: st.DataObject) -> None:
    value = data.draw(field_values.get(field, json_values), label=field)
    with tempfile.TemporaryDirectory() as tmp:
        path = write(Path(tmp) / "d.safetensors", card_for(**{field: value}))
        try:
            card = load_delta(path).card
        except BadInputError as exc:
            assert str(path) in str(exc) and "\n" not in str(exc)
            return
    assert type(card["eps"]) is float and 0 < card["eps"] <= 1
    assert card["train_seeds"] and all(type(s) is int and s >= DEMO_SEED_BASE for s in card["train_seeds"])
    assert card["tasks"] and set(card["tasks"]) <= set(MT50) and card["target"] in TARGETS
    assert card["code_version"] == CODE_VERSION and card["model"] and card["model_id"]


@pytest.mark.parametrize("changes, needle", [
    ({"eps": True}, "eps is True"),
    ({"eps": 1}, "eps is 1"),
    ({"eps": "0.03"}, "eps is '0.03'"),
    ({"train_seeds": []}, "train_seeds is []"),
    ({"train_seeds": ["2000000"]}, "train_seeds"),
    ({"train_seeds": [7]}, "evaluation seeds"),
    ({"target": "sideways"}, "target is 'sideways'"),
    ({"target": None}, "target is None"),
    ({"tasks": []}, "tasks is []"),
    ({"tasks": ["push-v2"]}, "tasks"),
    ({"code_version": "0.0.1"}, "code_version is '0.0.1'"),
    ({"model": ""}, "model is ''"),
    ({"region": 32}, "region is 32"),
    ({"region": "patch:٣٢@center"}, "unknown attack region"),
])
def test_a_bad_card_field_is_one_line_naming_the_file(tmp_path: Path, changes: dict, needle: str) -> None:
    path = write(tmp_path / "d.safetensors", card_for(**changes))
    with pytest.raises(BadInputError, match="^universal delta file") as caught:
        registry.create("attack", "universal", delta=str(path))
    assert needle in str(caught.value) and str(path) in str(caught.value) and "\n" not in str(caught.value)


@pytest.mark.parametrize("field", CARD_FIELDS)
def test_a_card_without_a_required_field_is_refused(tmp_path: Path, field: str) -> None:
    card = card_for()
    del card[field]
    with pytest.raises(BadInputError, match=f"{re.escape(str(tmp_path))}.*lacks {field}"):
        load_delta(write(tmp_path / "d.safetensors", card))


def test_malformed_files_name_the_file_not_a_python_error(tmp_path: Path) -> None:
    """The refusals that once read ``failed to construct: TypeError``, ``RuntimeError max()`` and ``RecursionError``."""
    from safetensors.torch import save_file

    deep = tmp_path / "deep.safetensors"
    save_file({"delta/*": torch.zeros(2, 3, 64, 64)}, str(deep), metadata={"badwam_universal": "[" * 100_000})
    cases = {
        "deep": deep,
        "empty": write(tmp_path / "empty.safetensors", card_for(), torch.zeros(2, 3, 0, 64)),
        "string-eps": write(tmp_path / "string-eps.safetensors", card_for(eps="0.03")),
        "list-card": tmp_path / "list-card.safetensors",
        "stray-task": tmp_path / "stray.safetensors",
    }
    save_file({"delta/*": torch.zeros(2, 3, 64, 64)}, str(cases["list-card"]), metadata={"badwam_universal": "[1]"})
    save_delta(cases["stray-task"], {"reach-v3": torch.zeros(2, 3, 64, 64)}, card_for())
    for name, path in cases.items():
        with pytest.raises(BadInputError) as caught:
            registry.create("attack", "universal", delta=str(path))
        message = str(caught.value)
        assert str(path) in message and "failed to construct" not in message and "\n" not in message, (name, message)


def test_a_delta_replays_only_on_its_model_or_as_a_declared_transfer(tmp_path: Path) -> None:
    path = str(write(tmp_path / "idm.safetensors", card_for("idm")))
    with pytest.raises(IncompatibleError, match="fitted on model 'idm'.*not on 'joint'.*--attack-source idm"):
        validate(build_config("joint", "universal", {"delta": path}))
    validate(build_config("idm", "universal", {"delta": path}))
    validate(build_config("joint", "universal", {"delta": path}, attack_source="idm"))  # the transfer, declared
    forged = str(write(tmp_path / "forged.safetensors", card_for("idm", model_id="idm@000000000000")))
    with pytest.raises(BadInputError, match="idm@000000000000"):
        validate(build_config("idm", "universal", {"delta": forged}))


def test_a_delta_replays_only_on_the_tasks_its_card_names(tmp_path: Path) -> None:
    config = build_config("joint", "universal", {"delta": str(write(tmp_path / "d.safetensors", card_for()))})
    check_trained_tasks(config, ("push-v3",), False)
    with pytest.raises(BadInputError, match="not fitted on reach-v3 .its card's tasks: push-v3"):
        check_trained_tasks(config, ("push-v3", "reach-v3"), False)


def test_a_bad_card_through_run_is_one_line_and_writes_nothing(tmp_path: Path) -> None:
    db = tmp_path / "r.sqlite"
    for changes, needle in (({"train_seeds": []}, "train_seeds is []"), ({"model": "idm"}, "fitted on model 'idm'"),
                            ({"tasks": ["reach-v3"]}, "not fitted on push-v3")):
        path = write(tmp_path / "d.safetensors", card_for(**changes))
        proc = run_cli("run", "--model", "joint", "--attack", "universal", "--attack-param", f"delta={path}",
                       "--tasks", "push-v3", "--episodes", "1", "--detectors", "none", "--db", str(db))
        assert_one_line_error(proc, str(path), needle)
    assert not db.exists() or Store(db, readonly=True).configs() == {}


# --- 2. one spelling, one key --------------------------------------------------------------------------------------

NON_ASCII_DIGITS = st.characters(categories=["Nd"]).filter(lambda c: not c.isascii())


@FAST
@given(size=st.integers(1, 64), zeros=st.integers(0, 6), where=st.sampled_from(POSITIONS))
def test_leading_zeros_in_a_patch_size_are_one_spelling_and_one_key(size: int, zeros: int, where: str) -> None:
    padded = Region("patch:" + "0" * zeros + f"{size}@{where}")
    assert padded == Region(f"patch:{size}@{where}") and padded.region == f"patch:{size}@{where}"


@FAST
@given(row=st.integers(0, 9), col=st.integers(0, 9), zeros=st.tuples(*[st.integers(0, 3)] * 3),
       views=st.sampled_from(["0", "1", "0+1"]), view_zeros=st.integers(0, 2))
def test_leading_zeros_in_a_position_or_view_are_one_spelling(row: int, col: int, zeros: tuple[int, int, int],
                                                             views: str, view_zeros: int) -> None:
    z = ["0" * n for n in zeros]
    spelled = "+".join("0" * view_zeros + v for v in views.split("+"))
    region = Region(f"patch:{z[0]}8@{z[1]}{row}x{z[2]}{col}", spelled)
    assert (region.region, region.views) == (f"patch:8@{row}x{col}", views)


@FAST
@given(digit=NON_ASCII_DIGITS, where=st.sampled_from(["size", "row", "view"]))
def test_a_non_ascii_digit_in_a_region_or_view_is_refused(digit: str, where: str) -> None:
    region, views = {"size": (f"patch:3{digit}@center", "all"), "row": (f"patch:8@1{digit}x2", "all"),
                     "view": ("full", f"0+{digit}")}[where]
    with pytest.raises(BadInputError, match="unknown attack (region|views)"):
        Region(region, views)


REGION_TEXT = st.text(st.sampled_from("patch:0123456789@x-topbmlefrigcn+ \u0663\u06f3\uff13"), max_size=24)


@FAST
@given(region=st.one_of(REGION_TEXT, st.builds("patch:{}{}@{}".format, st.text("0", max_size=3),
                                               st.integers(0, 99).map(str) | REGION_TEXT,
                                               st.sampled_from(POSITIONS) | REGION_TEXT)),
       views=st.one_of(st.just("all"), st.text(st.sampled_from("0123+\u0661"), max_size=6)))
def test_any_region_text_is_refused_or_has_one_ascii_spelling(region: str, views: str) -> None:
    try:
        parsed = Region(region, views)
    except BadInputError as exc:
        assert "\n" not in str(exc)
        return
    assert parsed.region.isascii() and parsed.views.isascii()
    assert Region(parsed.region, parsed.views) == parsed  # the canonical spelling is its own canonical spelling
    assert parsed.region == "full" or parsed.region.split(":")[1].split("@")[0] == str(int(region.split(":")[1].split("@")[0]))


def test_a_padded_patch_keys_as_the_canonical_one_and_canonical_keys_are_unchanged() -> None:
    padded = build_config("joint", "square", {"region": "patch:0032@bottom-right", "views": "01"})
    canonical = build_config("joint", "square", {"region": "patch:32@bottom-right", "views": "1"})
    assert padded.key() == canonical.key() and dict(padded.attack_params)["region"] == "patch:32@bottom-right"
    for config in (canonical, build_config("joint", "square"), build_config("joint", "pgd"), build_config("joint", "none")):
        identity = {k: v for k, v in config.describe().items() if k != "training_tasks"}
        assert config.key() == hashlib.sha256(json.dumps(identity, sort_keys=True).encode()).hexdigest()[:20]


def test_one_delta_file_however_spelled_is_one_key(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = write(tmp_path / "d.safetensors", card_for())
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "copy.safetensors").write_bytes(path.read_bytes())
    (tmp_path / "link.safetensors").symlink_to(path)
    monkeypatch.chdir(tmp_path / "sub")
    spellings = ["../d.safetensors", str(path), f"{tmp_path}/./sub/../d.safetensors", "copy.safetensors",
                 "./copy.safetensors", "../link.safetensors"]
    keys = {build_config("joint", "universal", {"delta": s}).key() for s in spellings}
    assert len(keys) == 1
    assert build_config("joint", "universal", {"delta": "../d.safetensors"}) == \
        build_config("joint", "universal", {"delta": str(path)})  # one configuration, so a sweep runs it once
    other = write(tmp_path / "other.safetensors", card_for(eps=0.02))
    assert build_config("joint", "universal", {"delta": str(other)}).key() not in keys


def test_a_hash_pin_stays_text_and_is_checked(tmp_path: Path, capsys, monkeypatch) -> None:
    path = write(tmp_path / "d.safetensors", card_for())
    digest = load_delta(path).sha256
    assert options.attack_options(("sha256=0000", "delta=0001"), ["universal"]) == {"sha256": ["0000"], "delta": ["0001"]}
    assert options.attack_options(("steps=0032",), ["pgd"]) == {"steps": [32]}  # other attacks parse as before
    registry.create("attack", "universal", delta=str(path), sha256=digest)
    for pin in ("0000", "0", digest.upper(), digest[:8]):
        with pytest.raises(BadInputError, match=f"pin sha256={pin!r}"):
            registry.create("attack", "universal", delta=str(path), sha256=pin)
    monkeypatch.chdir(tmp_path)
    code, err = run_main(["run", "--model", "joint", "--attack", "universal", "--attack-param", f"delta={path}",
                          "--attack-param", "sha256=0000", "--tasks", "push-v3", "--episodes", "1"], capsys, monkeypatch)
    one_line(code, err, "sha256='0000'", digest)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.safetensors"]


def test_a_fitted_card_holds_the_canonical_region_and_three_spellings_run_once(tmp_path: Path) -> None:
    out = tmp_path / "u.safetensors"
    proc = run_cli("universal", "--model", "joint", "--tasks", "reach-v3", "--train-seeds", "2000000", "--steps", "1",
                   "--threads", "1", "--region", "patch:0032@bottom-right", "--views", "01", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    card = load_delta(out).card
    assert (card["region"], card["views"]) == ("patch:32@bottom-right", "1")
    db = tmp_path / "r.sqlite"
    proc = run_cli("run", "--model", "joint", "--attack", "universal", "--attack-param",
                   f"delta=u.safetensors,./u.safetensors,{out}", "--tasks", "reach-v3", "--episodes", "1",
                   "--detectors", "none", "--workers", "1", "--db", str(db), cwd=tmp_path)
    assert proc.returncode == 0 and "1 episodes run, 0 already" in proc.stderr, proc.stderr
    (tmp_path / "sub").mkdir()
    proc = run_cli("run", "--model", "joint", "--attack", "universal", "--attack-param", "delta=../u.safetensors",
                   "--tasks", "reach-v3", "--episodes", "1", "--detectors", "none", "--workers", "1", "--db", str(db),
                   cwd=tmp_path / "sub")
    assert proc.returncode == 0 and "0 episodes run, 1 already" in proc.stderr, proc.stderr
    with Store(db, readonly=True) as store:
        assert len(store.configs()) == 1
    proc = run_cli("universal", "--model", "joint", "--tasks", "reach-v3", "--region", "patch:٣٢@bottom-right",
                   "--out", str(tmp_path / "arabic.safetensors"))
    assert_one_line_error(proc, "unknown attack region", "patch:٣٢@bottom-right")
    assert not (tmp_path / "arabic.safetensors").exists()


# --- 3. ignored options ----------------------------------------------------------------------------------------------

IGNORED = {
    "universal eps": (["run", "--attack", "universal", "--eps", "0.01"], "--eps 0.01 is ignored by attack universal"),
    "universal budget": (["run", "--attack", "universal", "--budget", "3"], "--budget 3 is ignored by attack universal"),
    "clean and universal eps": (["run", "--attack", "none,universal", "--eps", "0.01"], "ignored by attack universal"),
    "pgd lambda": (["run", "--attack", "pgd", "--lambda", "0.5"], "--lambda 0.5 is ignored by attack pgd"),
    "square pgd-scope": (["run", "--attack", "square", "--pgd-scope", "episode"], "--pgd-scope episode is ignored"),
    "apgd budget": (["run", "--attack", "apgd,pgd", "--budget", "4"], "ignored by attack apgd, pgd, which takes no budget"),
    "clean attack source": (["run", "--attack", "none", "--attack-source", "idm"], "--attack-source idm is ignored"),
    "clean evasion": (["run", "--attack", "none", "--evade", "sync"], "--evade sync is ignored by attack none"),
    "replay universal eps": (["replay", "--attack", "universal", "--task", "push-v3", "--eps", "0.01", "--out", "x.mp4"],
                             "--eps 0.01 is ignored by attack universal"),
    "replay apgd budget": (["replay", "--attack", "apgd", "--task", "push-v3", "--budget", "8", "--out", "x.mp4"],
                           "--budget 8 is ignored by attack apgd"),
}


@pytest.mark.parametrize("name", list(IGNORED))
def test_an_option_every_chosen_attack_ignores_is_one_line(name: str, capsys, monkeypatch, tmp_path) -> None:
    monkeypatch.chdir(tmp_path)
    args, needle = IGNORED[name]
    one_line(*run_main(args, capsys, monkeypatch), needle)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("args", [["--attack", "none,spsa,pgd", "--budget", "2"], ["--attack", "none", "--eps", "0.02"],
                                  ["--attack", "square,img-pres", "--lambda", "0.5"], ["--attack", "pgd", "--pgd-scope", "episode"]])
def test_an_option_some_chosen_attack_takes_is_not_refused(args: list[str], capsys, monkeypatch, tmp_path) -> None:
    """The run stops at the next check (an unknown --attack-param), past the ignored-option one."""
    monkeypatch.chdir(tmp_path)
    one_line(*run_main(["run", *args, "--attack-param", "nope=1"], capsys, monkeypatch), "'nope' is not a parameter")


# --- 4. empty and look-alike values ----------------------------------------------------------------------------------

EMPTY = {
    "empty evade": (["run", "--attack", "square", "--evade", ""], "--evade '' names no detector", "valid: aug-consistency"),
    "blank evade": (["run", "--attack", "square", "--evade", " "], "--evade ' ' names no detector", "sync"),
    "evade trailing comma": (["run", "--attack", "square", "--evade", "sync,"], "--evade 'sync,'", "valid:"),
    "replay empty evade": (["replay", "--attack", "square", "--evade", "", "--task", "push-v3", "--out", "x.mp4"],
                           "--evade ''", "valid:"),
    "empty attack source": (["run", "--attack", "square", "--attack-source", ""], "--attack-source '' is not a model",
                            "valid: action-only"),
    "spaced attack source": (["run", "--attack", "square", "--attack-source", " idm"], "--attack-source ' idm'", "joint"),
    "empty visual to collect": (["collect", "--visual", ""], "unknown visual spec ''", "valid: v1"),
    "empty visual to train": (["train", "--variant", "joint", "--visual", ""], "unknown visual spec ''", "valid: v1"),
}


@pytest.mark.parametrize("name", list(EMPTY))
def test_an_empty_value_is_one_line_naming_it_and_the_choices(name: str, capsys, monkeypatch, tmp_path) -> None:
    monkeypatch.chdir(tmp_path)
    args, *needles = EMPTY[name]
    one_line(*run_main(args, capsys, monkeypatch), *needles)
    assert list(tmp_path.iterdir()) == []


UNICODE_BLANKS = st.characters(categories=["Zs", "Zl", "Zp"]).filter(lambda c: not c.isascii())


@FAST
@given(blank=UNICODE_BLANKS, name=st.sampled_from(["spsa", "square", "universal", "none"]), after=st.booleans())
def test_an_attack_name_with_a_unicode_blank_is_not_read_as_another(blank: str, name: str, after: bool, capsys,
                                                                    monkeypatch, tmp_path) -> None:
    monkeypatch.chdir(tmp_path)
    spelled = name + blank if after else blank + name
    one_line(*run_main(["run", "--attack", spelled], capsys, monkeypatch), f"unknown attack {spelled!r}", "valid: apgd")
