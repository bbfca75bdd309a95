"""The leaderboard end to end: submit from a real (small) results store, validate, rank, render, refuse bad input."""

from __future__ import annotations

import copy
import json
import re
import shutil
from pathlib import Path

import jsonschema
import pytest

from badwam_bench import leaderboard as lb
from badwam_bench.metrics import Rate, mean_success
from tests.conftest import assert_one_line_error, run_cli

REPO = Path(__file__).resolve().parent.parent
NAMES = ("jpeg", "none", "aug-consistency")


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real store: joint on push-v3, 2 episodes, clean and spsa (budget 2), bare and with jpeg, two detectors."""
    db = tmp_path_factory.mktemp("store") / "results.sqlite"
    proc = run_cli("run", "--model", "joint", "--tasks", "push-v3", "--episodes", "2", "--attack", "none,spsa",
                   "--budget", "2", "--defense", "jpeg", "--detectors", "aug-consistency,imagination-monitor",
                   "--workers", "1", "--db", str(db))
    assert proc.returncode == 0, proc.stderr
    return db


@pytest.fixture(scope="module")
def submissions(store: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("subs") / "submissions"
    for name in NAMES:
        proc = run_cli("submit", "--db", str(store), "--name", name, "--authors", "A. Author,B. Author",
                       "--link", "https://example.org/" + name, "--out", str(folder / f"{name}.json"))
        assert proc.returncode == 0, proc.stderr
        assert f"wrote {folder / f'{name}.json'}" in proc.stdout
    return folder


def load(path: Path) -> dict:
    return json.loads(path.read_text())


def fresh_copy(submissions: Path, tmp_path: Path) -> Path:
    folder = tmp_path / "subs"
    shutil.copytree(submissions, folder)
    return folder


def set_success(record: dict, per_task: dict[str, tuple[int, int]]) -> None:
    """Give a success record new per-task counts, with a consistent mean and CI."""
    rates = {t: Rate(s, n) for t, s_n in per_task.items() for s, n in [s_n]}
    mean = mean_success(rates)
    record["per_task"] = {t: {"successes": r.successes, "trials": r.trials} for t, r in sorted(rates.items())}
    record["value"], record["ci"] = round(mean.value, 6), [round(x, 6) for x in mean.ci]
    record["episodes"] = sum(r.trials for r in rates.values())


# ------------------------------------------------------------------------------------------- submit

def test_submit_writes_a_valid_defense_submission(submissions: Path, store: Path) -> None:
    from badwam_bench.report import _defense_groups, load_groups
    from badwam_bench.runner import CODE_VERSION
    from badwam_bench.store import Store

    data = load(submissions / "jpeg.json")
    jsonschema.Draft202012Validator(lb.schema()).validate(data)
    assert data["name"] == "jpeg" and data["kind"] == "defense"
    assert data["authors"] == ["A. Author", "B. Author"] and data["link"] == "https://example.org/jpeg"
    assert data["plugin"]["distribution"] == "badwam-bench" and data["plugin"]["entry_point"] == "jpeg"
    assert data["plugin"]["object"] == "defenses.jpeg:JpegNoiseDefense" and data["plugin"]["version"]
    assert data["code_version"] == CODE_VERSION
    assert data["protocol"] == {"models": ["joint"], "tasks": ["push-v3"], "episodes": 2, "seeds": [0, 1], "run_seeds": [0],
                                "attacks": ["spsa (budget=2)"], "eps": [0.03], "budget": [2]}
    assert data["command"].startswith("badwam-bench run --model joint --tasks push-v3 --episodes 2")
    assert "--defense jpeg" in data["command"] and "--budget 2" in data["command"]
    by_key = {(r["metric"], r["attack"], r["adaptive"]): r for r in data["results"]}
    assert set(by_key) == {("success", "none", False), ("success", "spsa (budget=2)", False),
                           ("undefended_success", "none", False), ("undefended_success", "spsa (budget=2)", False)}
    with Store(store, readonly=True) as s:
        cells = _defense_groups(load_groups(s), defaults_only=False)
    for (metric, attack, adaptive), rec in by_key.items():
        params = next(p for m, d, p in cells if d == ("jpeg" if metric == "success" else "none"))
        group = cells[("joint", "jpeg" if metric == "success" else "none", params)][(attack, adaptive)]
        assert rec["value"] == round(group.success.value, 6)
        assert rec["ci"] == [round(x, 6) for x in group.success.ci]
        assert rec["episodes"] == 2 and set(rec["per_task"]) == {"push-v3"}
    # the file is the canonical serialization (sorted keys, one trailing newline): rewriting it changes nothing
    assert (submissions / "jpeg.json").read_text() == lb.dumps(data)


def test_submit_writes_a_valid_detector_submission(submissions: Path, store: Path) -> None:
    from badwam_bench.report import detection_cells, load_groups
    from badwam_bench.store import Store

    data = load(submissions / "aug-consistency.json")
    assert data["kind"] == "detector" and data["plugin"]["entry_point"] == "aug-consistency"
    assert "--detectors aug-consistency" in data["command"]
    metrics = {(r["metric"], r["defense"], r["level"]) for r in data["results"]}
    assert metrics == {(m, d, lv) for m in ("auroc", "tpr_at_5fpr", "roc") for d in ("none", "jpeg")
                       for lv in ("replan", "episode")}
    with Store(store, readonly=True) as s:
        groups = load_groups(s)
        pairs = {(e["task"], e["seed"]) for g in groups for e in g.episodes}
        cells = [c for c in detection_cells(s, groups, pairs) if c.detector == "aug-consistency"]
    for c in cells:
        for level, d in (("replan", c.replan), ("episode", c.episode)):
            recs = {r["metric"]: r for r in data["results"] if r["defense"] == c.defense and r["level"] == level}
            assert recs["auroc"]["value"] == round(d.auroc, 6) and recs["tpr_at_5fpr"]["value"] == round(d.tpr, 6)
            assert recs["auroc"]["negatives"] == d.negatives and recs["roc"]["fpr"] == [round(x, 6) for x in d.fpr_curve]


def test_submit_refuses_an_unregistered_name(store: Path, tmp_path: Path) -> None:
    proc = run_cli("submit", "--db", str(store), "--name", "no-such-defense", "--out", str(tmp_path / "x.json"))
    assert_one_line_error(proc, "no-such-defense", "jpeg", "aug-consistency")
    assert not (tmp_path / "x.json").exists()


def test_submit_refuses_a_name_without_results(store: Path, tmp_path: Path) -> None:
    proc = run_cli("submit", "--db", str(store), "--name", "blur", "--out", str(tmp_path / "x.json"))
    assert_one_line_error(proc, "no results", "blur")
    assert not (tmp_path / "x.json").exists()


# ------------------------------------------------------------------------------------------- check + generate

def test_check_against_the_store_and_generate_deterministically(submissions: Path, store: Path, tmp_path: Path) -> None:
    proc = run_cli("leaderboard", "--check", "--submissions", str(submissions), "--db", str(store), "--out", str(tmp_path / "no"))
    assert proc.returncode == 0, proc.stderr
    assert "3 submissions valid and matching" in proc.stdout
    assert not (tmp_path / "no").exists()  # --check writes nothing

    outs = [tmp_path / "a", tmp_path / "b"]
    for out in outs:
        proc = run_cli("leaderboard", "--submissions", str(submissions), "--out", str(out))
        assert proc.returncode == 0, proc.stderr
    again = run_cli("leaderboard", "--submissions", str(submissions), "--out", str(outs[0]))
    assert again.returncode == 0, again.stderr
    for name in ("README.md", "index.html"):
        assert (outs[0] / name).read_bytes() == (outs[1] / name).read_bytes()
    # in-process rendering gives the same bytes as the CLI
    subs, errors = lb.load_submissions(submissions)
    assert not errors
    assert (outs[0] / "README.md").read_text() == lb.render_markdown(subs)
    assert (outs[0] / "index.html").read_text() == lb.render_html(subs)

    readme = (outs[0] / "README.md").read_text()
    assert "## Ranking rules" in readme and "worst-case attacked success" in readme and "TPR at 5% FPR" in readme
    assert "## Defenses on `joint`" in readme and "## Detectors on `joint`, defense `jpeg`" in readme
    assert "2 episodes per task (seeds 0-1; run seed 0)" in readme and "budget 2" in readme and "eps 0.03" in readme
    page = (outs[0] / "index.html").read_text()
    assert page.count("<svg") >= 3 and "<polyline" in page and 'class="heat"' in page
    # self-contained: nothing is fetched
    for needle in ("<link", " src=", "@import", "cdn", "xmlns"):
        assert needle not in page.lower(), needle
    assert not re.search(r"(?<![a-z])url\(", page.lower())


def test_shipped_leaderboard_is_reproduced_byte_for_byte(tmp_path: Path) -> None:
    """``badwam-bench leaderboard`` on the committed submissions regenerates the committed README and page."""
    proc = run_cli("leaderboard", "--submissions", str(REPO / "leaderboard" / "submissions"), "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    for name in ("README.md", "index.html"):
        assert (tmp_path / name).read_bytes() == (REPO / "leaderboard" / name).read_bytes(), \
            f"leaderboard/{name} is stale: run `badwam-bench leaderboard`"


def test_ranking_rules(submissions: Path) -> None:
    base = load(submissions / "jpeg.json")

    def defense(name: str, clean: int, attacked: int, attacks: tuple[str, ...] = ("spsa (budget=2)",)) -> lb.Submission:
        data = copy.deepcopy(base)
        data["name"], data["plugin"]["entry_point"] = name, name
        data["results"] = [r for r in data["results"] if r["attack"] == "none" or r["attack"] in attacks]
        for attack in attacks:
            if not any(r["attack"] == attack for r in data["results"]):
                data["results"] += [dict(copy.deepcopy(r), attack=attack) for r in data["results"] if r["attack"] == "none"]
        for r in data["results"]:
            if r["metric"] == "success":
                set_success(r, {"push-v3": (clean if r["attack"] == "none" else attacked, 100)})
            else:
                set_success(r, {"push-v3": (100, 100)})
        assert lb._first_problem(data) is None
        return lb.Submission(Path(name + ".json"), data)

    both = ("spsa (budget=2)", "pgd")
    subs = [defense("b-tie", 100, 50, both), defense("a-tie", 100, 50, both), defense("strong", 97, 80, both),
            defense("drops-clean", 40, 40, both), defense("five", 95, 45, both), defense("skips-pgd", 100, 100)]
    rows = lb.rank_defenses(subs)["joint"]
    assert [r.submission.name for r in rows] == ["strong", "a-tie", "b-tie", "five", "drops-clean", "skips-pgd"]
    assert [r.rank for r in rows] == [1, 2, 3, 4, 5, 6]
    assert rows[-1].missing == [("pgd", False)]  # lacking an attack the others have: ranked last
    assert [r.drop_pp for r in rows] == [3.0, 0.0, 0.0, 5.0, 60.0, 0.0]
    assert [r.flagged for r in rows] == [False, False, False, False, True, False]  # "more than 5 pp"
    assert rows[0].worst[0] == ("pgd", False)  # a tie between attacks is broken by the attack label
    assert lb.rank_defenses(list(reversed(subs)))["joint"][0].submission.name == "strong"  # order-independent
    md = lb.render_markdown(subs)
    assert "-60.0 pp ⚠" in md and "*incomplete*" in md and "+0.0 pp" in md and "-0.0 pp" not in md
    assert 'class="flag"' in lb.render_html(subs)


def test_submitted_text_is_escaped(submissions: Path) -> None:
    data = load(submissions / "jpeg.json")
    data["name"] = "<b>x|y</b>`*"
    data["authors"] = ["<script>alert(1)</script>"]
    data["link"] = 'https://example.org/"onmouseover="alert(1)'
    sub = lb.Submission(Path("x.json"), data)
    md, page = lb.render_markdown([sub]), lb.render_html([sub])
    assert "&lt;b&gt;x\\|y&lt;/b&gt;\\`\\*" in md and "<b>" not in md and "<script>" not in md
    # the embedded JSON cannot close its <script> element early
    start = page.index('<script type="application/json" id="leaderboard-data">')
    block = page[start:page.index("</script>", start)]
    markup = page.replace(block, "")
    assert "&lt;b&gt;x|y&lt;/b&gt;" in markup and "<b>x" not in page
    assert "<script>alert" not in page and '"onmouseover' not in markup and "&quot;onmouseover" in markup
    assert "<" not in block[block.index(">") + 1:]
    assert json.loads(block[block.index(">") + 1:])["submissions"][0]["name"] == data["name"]


# ------------------------------------------------------------------------------------------- bad input

def _bad_schema(data: dict) -> None:
    del data["authors"]


def _bad_value(data: dict) -> None:
    data["results"][0]["value"] = 1.5


def _bad_metric(data: dict) -> None:
    data["results"][1]["metric"] = "accuracy"


def _kind_metric(data: dict) -> None:
    data["results"][0]["metric"] = "auroc"


def _inconsistent(data: dict) -> None:
    rec = next(r for r in data["results"] if r["metric"] == "success")
    rec["value"] = round(1 - rec["value"] / 2, 6)


def _no_clean(data: dict) -> None:
    data["results"] = [r for r in data["results"] if not (r["metric"] == "success" and r["attack"] == "none")]


@pytest.mark.parametrize(("mutate", "needle"), [
    (_bad_schema, "fails the schema at top level: 'authors' is a required property"),
    (_bad_value, "fails the schema at results/0/value: 1.5 is greater than the maximum of 1"),
    (_bad_metric, "unknown metric 'accuracy' in results[1]; valid: success"),
    (_kind_metric, "metric 'auroc' in results[0] is not a defense metric"),
    (_inconsistent, "is not the mean over tasks of its per-task successes"),
    (_no_clean, "has no clean (attack 'none') success"),
])
def test_a_bad_submission_is_one_line_naming_the_file(submissions: Path, tmp_path: Path, mutate, needle: str) -> None:
    folder = fresh_copy(submissions, tmp_path)
    data = load(folder / "jpeg.json")
    mutate(data)
    (folder / "jpeg.json").write_text(json.dumps(data))
    good, errors = lb.load_submissions(folder)
    assert len(errors) == 1 and errors[0].startswith(f"{folder / 'jpeg.json'}: "), errors
    assert needle in errors[0] and "\n" not in errors[0]
    assert sorted(s.name for s in good) == ["aug-consistency", "none"]


def test_duplicate_names_and_entry_points(submissions: Path, tmp_path: Path) -> None:
    folder = fresh_copy(submissions, tmp_path)
    shutil.copy(folder / "jpeg.json", folder / "jpeg-again.json")
    renamed = load(folder / "jpeg.json")
    renamed["name"] = "JPEG ensemble"
    (folder / "z-jpeg.json").write_text(json.dumps(renamed))
    _, errors = lb.load_submissions(folder)
    assert errors == [f"{folder / 'jpeg.json'}: duplicates the name 'jpeg' of {folder / 'jpeg-again.json'}",
                      f"{folder / 'z-jpeg.json'}: duplicates the defense entry point 'jpeg' of {folder / 'jpeg-again.json'}"]


def test_numbers_must_match_the_store(submissions: Path, store: Path, tmp_path: Path) -> None:
    folder = fresh_copy(submissions, tmp_path)
    data = load(folder / "aug-consistency.json")
    rec = next(r for r in data["results"] if r["metric"] == "auroc")
    rec["value"] = round(1 - rec["value"], 6) if abs(rec["value"] - 0.5) > 0.01 else 0.99
    (folder / "aug-consistency.json").write_text(json.dumps(data))
    good, errors = lb.load_submissions(folder)  # consistent on its own
    assert not errors and len(good) == 3
    _, errors = lb.load_submissions(folder, db=store)
    assert len(errors) == 1 and errors[0].startswith(f"{folder / 'aug-consistency.json'}: does not match --db:"), errors
    assert "auroc joint" in errors[0] and "value" in errors[0] and "the store gives" in errors[0]


def test_cli_refuses_bad_submissions_and_writes_nothing(submissions: Path, store: Path, tmp_path: Path) -> None:
    """Four bad files at once: one ``error:`` line each, naming the file, exit 2, the old output untouched."""
    folder = fresh_copy(submissions, tmp_path)
    jpeg = load(folder / "jpeg.json")
    (folder / "broken.json").write_text('{"name": "broken",')
    schema_bad = copy.deepcopy(jpeg)
    schema_bad["name"], schema_bad["plugin"]["entry_point"], schema_bad["kind"] = "s", "s", "attack"
    (folder / "schema.json").write_text(json.dumps(schema_bad))
    metric_bad = copy.deepcopy(jpeg)
    metric_bad["name"], metric_bad["plugin"]["entry_point"] = "m", "m"
    metric_bad["results"][0]["metric"] = "accuracy"
    (folder / "metric.json").write_text(json.dumps(metric_bad))
    shutil.copy(folder / "none.json", folder / "none-copy.json")
    mismatch = load(folder / "jpeg.json")
    set_success(next(r for r in mismatch["results"] if r["metric"] == "success" and r["attack"] != "none"),
                {"push-v3": (0, 2)})
    (folder / "jpeg.json").write_text(json.dumps(mismatch))

    out = tmp_path / "out"
    out.mkdir()
    (out / "README.md").write_text("old readme\n")
    (out / "index.html").write_text("old page\n")
    for extra in ((), ("--check",)):
        proc = run_cli("leaderboard", "--submissions", str(folder), "--out", str(out), "--db", str(store), *extra)
        assert proc.returncode == 2, proc.stdout
        assert "Traceback" not in proc.stderr
        lines = [line for line in proc.stderr.splitlines() if line.strip()]
        expected = {"broken.json": "not valid JSON", "schema.json": "fails the schema at kind",
                    "metric.json": "unknown metric 'accuracy'", "none.json": "duplicates the name 'none'",
                    "jpeg.json": "does not match --db"}
        assert len(lines) == len(expected), proc.stderr
        for line in lines:
            assert line.startswith("error: "), line
            file = Path(line.removeprefix("error: ").split(": ", 1)[0]).name
            assert expected[file] in line, line
        assert (out / "README.md").read_text() == "old readme\n" and (out / "index.html").read_text() == "old page\n"
        assert sorted(p.name for p in out.iterdir()) == ["README.md", "index.html"]  # no temporary files left


def test_missing_submissions_folder_is_one_line(tmp_path: Path) -> None:
    proc = run_cli("leaderboard", "--submissions", str(tmp_path / "nope"), "--out", str(tmp_path / "out"))
    assert_one_line_error(proc, "nope")
    assert not (tmp_path / "out").exists()
