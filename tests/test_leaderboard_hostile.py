"""Hostile submission folders through the CLI: each is refused in one line naming the file, the field and what is valid.

Every submission here is a committed one copied into ``tmp_path`` and mutated, so no episode runs.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any, Callable

import pytest

from tests.conftest import assert_one_line_error, run_cli

PUBLISHED = Path(__file__).resolve().parent.parent / "leaderboard" / "submissions"


def _folder(tmp_path: Path, mutate: Callable[[dict], Any] | None = None, file: str = "blur.json",
            extra: tuple[str, ...] = ()) -> Path:
    """A submissions folder holding the published blur entry (mutated, saved as ``file``) and ``extra`` entries."""
    folder = tmp_path / "subs"
    folder.mkdir()
    data = json.loads((PUBLISHED / "blur.json").read_text())
    if mutate:
        mutate(data)
    (folder / file).write_text(json.dumps(data, indent=1))
    for name in extra:
        shutil.copy(PUBLISHED / name, folder / name)
    return folder


def _check(folder: Path):
    return run_cli("leaderboard", "--check", "--submissions", str(folder))


def _first(field: str, value: Any) -> Callable[[dict], None]:
    return lambda d: d["results"][0].__setitem__(field, value)


def _outcome(d: dict) -> None:
    d["results"][0]["outcomes"]["push-v3"] = "abc<script>"


# ------------------------------------------------------------------------ the schema names the field, value and rule

SCHEMA = {
    "value a string": (_first("value", "0.5"), ['results/0/value is "0.5"', 'rule type ["number", "null"]']),
    "value a boolean": (_first("value", True), ["results/0/value is true", 'rule type ["number", "null"]']),
    "value negative": (_first("value", -3), ["results/0/value is -3", "rule minimum 0"]),
    "ci a string": (_first("ci", "x"), ['results/0/ci is "x"', 'rule type ["array", "null"]']),
    "episodes fractional": (_first("episodes", 1.5), ["results/0/episodes is 1.5", 'rule type "integer"']),
    "outcomes not 0/1/-": (_outcome, ['results/0/outcomes/push-v3 is "abc<script>"', 'rule pattern "^[01-]+$"']),
    "unknown metric": (_first("metric", "bogus"), ['results/0/metric is "bogus"', '"strength_check"', '"detection"']),
    "100,000-character name": (lambda d: d.__setitem__("name", "a" * 100_000),
                               ["fails the schema at name: ", "(100000 characters)", "rule maxLength 64"]),
}


@pytest.fixture(scope="module")
def schema_errors(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """One ``leaderboard --check`` over a folder holding every mutated file (one CLI start for all the cases): each
    case's error line, by case."""
    folder = tmp_path_factory.mktemp("schema") / "subs"
    folder.mkdir()
    files = {}
    for i, (case, (mutate, _)) in enumerate(SCHEMA.items()):
        data = json.loads((PUBLISHED / "blur.json").read_text())
        mutate(data)
        files[case] = folder / f"case{i}.json"
        files[case].write_text(json.dumps(data, indent=1))
    proc = _check(folder)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == len(SCHEMA), proc.stderr  # one line per bad file
    return {case: next(line for line in lines if line.startswith(f"error: {path}: ")) for case, path in files.items()}


@pytest.mark.parametrize("case", list(SCHEMA))
def test_a_schema_error_names_the_field_its_value_and_the_rule(case: str, schema_errors: dict[str, str]) -> None:
    line = schema_errors[case]
    assert ": fails the schema at " in line and all(needle in line for needle in SCHEMA[case][1]), line
    assert len(line) < 400 and "'adaptive'" not in line, line  # the record is not dumped


# ------------------------------------------------------------------------ submitted text is escaped exactly once

def test_a_code_version_other_than_this_codes_is_refused(tmp_path: Path) -> None:
    proc = _check(_folder(tmp_path, lambda d: d.__setitem__("code_version", "0.2.0")))
    assert_one_line_error(proc, "blur.json: code_version '0.2.0' is not this code's '0.3.0'", "badwam-bench submit --run")


def test_an_overlong_code_version_is_refused(tmp_path: Path) -> None:
    proc = _check(_folder(tmp_path, lambda d: d.__setitem__("code_version", "9" * 10_000)))
    assert proc.returncode == 2
    assert_one_line_error(proc, "blur.json: code_version is 10000 characters long", "at most 200")


# ------------------------------------------------------------------------ a file is named after its entry

def test_a_file_named_after_another_entry_is_refused(tmp_path: Path) -> None:
    proc = _check(_folder(tmp_path, file="jpeg.json"))
    assert proc.returncode == 2
    assert_one_line_error(proc, "jpeg.json: ", "'jpeg.json'", "name field 'blur'", "'blur.json'")


def test_every_published_submission_is_named_after_its_entry() -> None:
    for path in PUBLISHED.parent.glob("**/submissions/*.json"):
        assert json.loads(path.read_text())["name"] == path.stem, path


# ------------------------------------------------------------------------ only regular files are read

def test_a_symlink_out_of_the_folder_is_refused_unread(tmp_path: Path) -> None:
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    shutil.copy(PUBLISHED / "blur.json", outside / "blur.json")  # a valid submission: refused for being a link
    folder = tmp_path / "subs"
    folder.mkdir()
    os.symlink(outside / "blur.json", folder / "blur.json")
    out = tmp_path / "out"
    proc = run_cli("leaderboard", "--submissions", str(folder), "--out", str(out), "--verify-sample", "0")
    assert proc.returncode == 2
    assert_one_line_error(proc, f"{folder / 'blur.json'}: is a symbolic link", "not a regular file")
    assert not out.exists()


def test_a_link_to_a_system_file_is_not_read(tmp_path: Path) -> None:
    folder = tmp_path / "subs"
    folder.mkdir()
    os.symlink("/etc/passwd", folder / "passwd.json")
    proc = _check(folder)
    assert proc.returncode == 2
    assert_one_line_error(proc, "passwd.json: is a symbolic link", "not a regular file")
    assert "not valid JSON" not in proc.stderr


def test_a_folder_named_json_is_reported_per_path(tmp_path: Path) -> None:
    folder = _folder(tmp_path)  # a valid blur.json beside it is still validated
    (folder / "x.json").mkdir()
    proc = _check(folder)
    assert proc.returncode == 2
    assert_one_line_error(proc, f"{folder / 'x.json'}: is not a regular file (a folder)")
    assert "cannot access" not in proc.stderr


# ------------------------------------------------------------------------ publishing verifies what it cannot trust

def _publish(folder: Path, out: Path):
    return run_cli("leaderboard", "--submissions", str(folder), "--out", str(out), "--verify-sample", "1", "--workers", "1")


def test_an_entry_that_is_not_installed_cannot_be_published(tmp_path: Path) -> None:
    from tests import synthetic as syn

    folder, out = tmp_path / "subs", tmp_path / "out"
    folder.mkdir()
    perfect = syn.defense("perfect-wam", lambda m, c: syn.survivors(50), kind="model")  # every episode a success
    (folder / "perfect-wam.json").write_text(json.dumps(perfect.data))
    assert _check(folder).returncode == 0  # well formed and consistent with itself
    assert_one_line_error(_publish(folder, out), "perfect-wam.json: cannot be verified: the model 'perfect-wam' is "
                          "not installed here", "pip install test-plugins==1.0")
    assert not out.exists()


def test_an_entry_that_is_not_installed_refuses_the_board_before_any_episode_runs(tmp_path: Path) -> None:
    """Beside a verifiable entry (blur), an uninstalled one makes verification stop before it re-runs anything."""
    from badwam_bench.publishing.publish import checked_submissions
    from badwam_bench.publishing.verify import verify
    from tests import synthetic as syn

    folder = _folder(tmp_path)
    perfect = syn.defense("perfect-wam", lambda m, c: syn.survivors(50), kind="model")
    (folder / "perfect-wam.json").write_text(json.dumps(perfect.data))
    subs, errors = checked_submissions(folder)
    assert not errors and sorted(s.name for s in subs) == ["blur", "perfect-wam"]
    checked, errors = verify(subs, sample=1, seed=0, workers=1, progress=False)
    assert len(errors) == 1 and "perfect-wam.json: cannot be verified: the model 'perfect-wam' is not" in errors[0]
    assert checked.draws == []


def test_a_recorded_checkpoint_hash_that_is_not_installed_cannot_be_published(tmp_path: Path) -> None:
    folder = _folder(tmp_path, lambda d: d["provenance"]["models"].__setitem__("joint", "joint@000000000000"))
    assert _check(folder).returncode == 0
    assert_one_line_error(_publish(folder, tmp_path / "out"), "blur.json: cannot be verified: model 'joint' is",
                          "the submission records 'joint@000000000000'")
    assert not (tmp_path / "out").exists()


def test_a_variant_the_installed_plugin_is_not_cannot_be_published(tmp_path: Path) -> None:
    """The board reads the variant a submission claims (here: sync not differentiable, so no apgd evading it); the
    check passes on the JSON alone, and publishing holds the claim against the installed plugin."""
    data = json.loads((PUBLISHED / "sync.json").read_text())
    evading_apgd = lambda r: r.get("attack") == "apgd" and r.get("evade") == "sync"  # noqa: E731
    data["results"] = [r for r in data["results"] if not evading_apgd(r)]
    data["protocol"]["conditions"] = [c for c in data["protocol"]["conditions"] if not evading_apgd(c)]
    folder = tmp_path / "subs"
    folder.mkdir()
    (folder / "sync.json").write_text(json.dumps(data))
    assert _check(folder).returncode == 0
    assert_one_line_error(_publish(folder, tmp_path / "out"), "sync.json: cannot be verified: its conditions claim "
                          "another variant than the installed detector 'sync'", "apgd evading sync")
    assert not (tmp_path / "out").exists()


def test_a_detection_record_must_agree_with_its_own_roc_points(tmp_path: Path) -> None:
    def forge(d: dict) -> None:
        r = next(r for r in d["results"] if r["metric"] == "detection")
        r["tpr"], r["tpr_ci"], r["auroc"], r["auroc_ci"] = 0.99, [0.98, 1.0], 0.999, [0.99, 1.0]
    folder = tmp_path / "subs"
    folder.mkdir()
    data = json.loads((PUBLISHED / "sync.json").read_text()) if (PUBLISHED / "sync.json").exists() else None
    if data is None:
        from tests import synthetic as syn

        data = syn.detector("sync", lambda m, c: 0.3).data
    forge(data)
    (folder / "sync.json").write_text(json.dumps(data))
    assert_one_line_error(_check(folder), "sync.json: results[", "is not the area under its own roc points")


def test_a_defense_cannot_carry_an_undefended_run_other_than_the_model_entrys(tmp_path: Path) -> None:
    def copy_clean(d: dict) -> None:  # the defended clean run copied into the undefended record: hides the clean cost
        clean = next(r for r in d["results"] if r["metric"] == "success" and r["attack"] == "none" and r["model"] == "joint")
        undefended = next(r for r in d["results"] if r["metric"] == "undefended_success" and r["model"] == "joint")
        undefended.update(outcomes=clean["outcomes"], value=clean["value"], ci=clean["ci"])
    folder = _folder(tmp_path, copy_clean, extra=("joint.json",))
    assert_one_line_error(_check(folder), "blur.json: its undefended clean record on joint differs from the joint "
                          "entry's own clean run")
