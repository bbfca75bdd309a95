"""The leaderboard end to end: protocol-v3 submissions from a real (smoke-sized) store, validated, ranked, rendered."""

from __future__ import annotations

import hashlib
import json
import re
import shlex
import shutil
import sqlite3
from pathlib import Path

import jsonschema
import pytest

from badwam_bench import leaderboard as lb
from badwam_bench.leaderboard.protocol import SUITES
from badwam_bench.leaderboard.ranking import rank_detectors, rank_entries
from badwam_bench.publishing.publish import checked_submissions
from badwam_bench.publishing.submit import default_command
from tests import synthetic as syn
from tests.conftest import (BLOCKED_IMPORTS, action_only_smoke_store, assert_one_line_error, assert_stopped_with_one_line,
                            run_cli)

REPO = Path(__file__).resolve().parent.parent
SMOKE = ("--tasks", "reach-v3", "--episodes", "1")
ENTRIES = {"imagination-monitor": "detector", "blur": "defense", "none": "defense", "action-only": "model"}
"""The detector's command first: its runs store imagination-monitor's scores, so the others find them done."""


def protocol_lines(name: str) -> list[list[str]]:
    """The ``badwam-bench run`` lines of an entry's generated command, as argument lists."""
    command = default_command(ENTRIES[name], name, SUITES["smoke"])
    return [shlex.split(line)[1:] for line in command.split(" && ")]


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Protocol v3 smoke (joint, reach-v3 x 1) for blur, none, imagination-monitor and action-only, filled by executing
    each entry's own generated command: a required run missing from a command makes its submission fail below."""
    db = tmp_path_factory.mktemp("store") / "results.sqlite"
    shutil.copy(action_only_smoke_store(tmp_path_factory), db)  # action-only's command, executed once per session
    for name in ENTRIES:
        if name == "action-only":
            continue
        for args in protocol_lines(name):
            proc = run_cli(*args, "--db", str(db))
            assert proc.returncode == 0, proc.stderr
    return db


@pytest.fixture(scope="module")
def submissions(store: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("subs") / "submissions"
    for name in ENTRIES:
        proc = run_cli("submit", "--smoke", "--db", str(store), "--name", name, "--authors", "A. Author,B. Author",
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


# ------------------------------------------------------------------------------------------- submit

def test_submissions_hold_the_protocol_and_the_stores_outcomes(submissions: Path, store: Path) -> None:
    from badwam_bench.results.store import Store

    blur = load(submissions / "blur.json")
    jsonschema.Draft202012Validator(lb.schema()).validate(blur)
    assert blur["schema_version"] == 3 and blur["kind"] == "defense" and blur["plugin"]["entry_point"] == "blur"
    p = blur["protocol"]
    assert (p["name"], p["tasks"], p["seeds"], p["run_seed"], p["eps"], p["budget"], p["max_steps"], p["models"]) == \
        ("smoke", ["reach-v3"], [0], 0, 0.03, 16, 64, ["joint"])
    labels = {(c["model"], c["attack"], c["adaptive"], c["track"]) for c in p["conditions"]}
    assert len(labels) == 10 and ("joint", "apgd", True, "white-box") in labels and ("joint", "square", True, "query") in labels
    assert ("joint", "apgd", False, "white-box") not in labels  # the white-box track is adaptive apgd only
    with Store(store, readonly=True) as s:
        configs = s.configs()
        for r in blur["results"]:
            key = next(k for k, c in configs.items() if c["model"] == r["model"] and c["attack"] == r["attack"]
                       and c["defense"] == r["defense"] and bool(c.get("adaptive")) == r["adaptive"]
                       and c["attack_params"].get("eot") == r.get("params", {}).get("eot"))
            (episode,) = s.episodes(key)
            assert configs[key]["max_steps"] == 64 and episode["steps"] <= 64  # the smoke protocol's short episodes
            assert r["outcomes"] == {"reach-v3": "1" if episode["success"] else "0"}
            assert r["value"] == float(episode["success"])
    model = load(submissions / "action-only.json")
    assert model["kind"] == "model" and model["plugin"]["group"] == "badwam_bench.models"
    assert {c["attack"] for c in model["protocol"]["conditions"]} == {"none", "spsa", "square", "apgd"}  # no future
    detector = load(submissions / "imagination-monitor.json")
    evading = {(r["attack"], r["evade"]) for r in detector["results"] if r["metric"] == "attack_success"}
    assert evading == {("square", "imagination-monitor"), ("apgd", "imagination-monitor")}
    levels = {(r["model"], r["attack"], r["evade"], r["level"]) for r in detector["results"] if r["metric"] == "detection"}
    assert len(levels) == 7 * 2  # joint x (5 plain + 2 evading attacks) x 2 levels
    checks = {(r["attack"], r["adaptive"], json.dumps(r["params"])) for r in blur["results"] if r["metric"] == "strength_check"}
    assert checks == {("apgd", True, '{"eot": 4}'), ("pgd", True, "{}"), ("apgd", True, '{"steps": 64}'),
                      ("apgd", True, '{"warm": true}')}  # required; eot=8 is optional and not run
    assert (submissions / "blur.json").read_text() == lb.dumps(blur)  # canonical serialization


def test_a_submission_goes_to_its_protocols_board_by_default(store: Path, submissions: Path, tmp_path: Path) -> None:
    proc = run_cli("submit", "--smoke", "--db", str(store), "--name", "blur", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    written = json.loads((tmp_path / "leaderboard" / "smoke" / "submissions" / "blur.json").read_text())
    assert (written["name"], written["protocol"]["name"]) == ("blur", "smoke")
    assert not (tmp_path / "leaderboard" / "submissions").exists()


def test_submit_names_the_run_that_is_missing(store: Path, submissions: Path, tmp_path: Path) -> None:
    out = tmp_path / "x.json"
    proc = run_cli("submit", "--smoke", "--db", str(store), "--name", "jpeg", "--out", str(out))
    assert_one_line_error(proc, "lacks 1 of the 1 protocol episodes of joint / jpeg / clean",
                          "run: badwam-bench run --model joint --tasks reach-v3 --episodes 1 --attack none --detectors none "
                          "--defense jpeg --max-steps 64", "or the whole protocol, as a cascade: badwam-bench submit --name jpeg --kind "
                          "defense --run --smoke")
    quick = run_cli("submit", "--db", str(store), "--name", "blur", "--out", str(out))
    assert_one_line_error(quick, "lacks 50 of the 50 protocol episodes of idm / blur / clean")  # quick runs on idm too
    assert not out.exists()
    lacking = tmp_path / "lacking.sqlite"
    shutil.copy(store, lacking)
    with sqlite3.connect(lacking) as db:  # drop the blur entry's required apgd eot=4 strength check
        db.execute("DELETE FROM episodes WHERE config IN (SELECT key FROM configs WHERE json_extract(json, '$.defense') = "
                   "'blur' AND json_extract(json, '$.attack_params.eot') = 4)")
    db.close()
    proc = run_cli("submit", "--smoke", "--db", str(lacking), "--name", "blur", "--full-grid", "--out", str(out))
    assert_one_line_error(proc, "lacks 1 of the 1 protocol episodes of joint / blur / apgd (adaptive) eot=4",
                          "run: badwam-bench run --model joint --tasks reach-v3 --episodes 1 --attack apgd "
                          "--detectors none --attack-param eot=4 --defense blur --adaptive")
    assert not out.exists()
    # without --full-grid the same store still makes a cascade, if apgd already decided the episode
    blur = load(submissions / "blur.json")
    apgd = next(r for r in blur["results"] if r["attack"] == "apgd" and r["metric"] == "success")
    proc = run_cli("submit", "--smoke", "--db", str(lacking), "--name", "blur", "--out", str(out))
    if apgd["outcomes"]["reach-v3"] == "0" or blur["results"][0]["outcomes"]["reach-v3"] == "0":
        assert proc.returncode == 0 and "cascade" in proc.stdout and load(out)["mode"] == "cascade", proc.stderr
    else:
        assert_one_line_error(proc, "lacks 1 of the 1 protocol episodes", "badwam-bench submit --name blur --kind "
                              "defense --run --smoke")
    unknown = run_cli("submit", "--smoke", "--db", str(store), "--name", "no-such-thing", "--out", str(out))
    assert_one_line_error(unknown, "'no-such-thing' is not a registered defense, detector or model", "blur", "sync", "joint")


# ------------------------------------------------------------------------------------------- check + generate

def test_check_against_the_store_and_generate_deterministically(submissions: Path, store: Path, tmp_path: Path) -> None:
    proc = run_cli("leaderboard", "--check", "--submissions", str(submissions), "--db", str(store), "--out", str(tmp_path / "no"))
    assert proc.returncode == 0, proc.stderr
    assert "4 submissions valid and matching" in proc.stdout
    assert not (tmp_path / "no").exists()
    outs = [tmp_path / "a", tmp_path / "b"]
    for out, sample in zip(outs, ("1", "0")):  # verifying re-runs episodes; the board it writes is the same
        proc = run_cli("leaderboard", "--submissions", str(submissions), "--out", str(out), "--verify-sample", sample,
                       "--verify-seed", "3")
        assert proc.returncode == 0, proc.stderr
    for name in ("README.md", "index.html"):
        assert (outs[0] / name).read_bytes() == (outs[1] / name).read_bytes()
    account = json.loads((outs[0] / "verification.json").read_text())
    assert (account["sample"], account["seed"], account["episodes"]) == (1, 3, len(ENTRIES))
    assert {n: len(e["episodes"]) for n, e in account["entries"].items()} == {n: 1 for n in ENTRIES}
    assert json.loads((outs[1] / "verification.json").read_text())["sample"] == 0
    subs, errors = lb.load_submissions(submissions)
    assert not errors
    assert (outs[0] / "README.md").read_text() == lb.render_markdown(subs)
    assert (outs[0] / "index.html").read_text() == lb.render_html(subs)
    readme = (outs[0] / "README.md").read_text()
    for heading in ("## Defenses on joint", "## WAMs, undefended", "## Detectors on joint, under evasion", "## Ranking rules"):
        assert heading in readme
    assert "## Defenses on idm" not in readme  # smoke runs on joint alone
    assert readme.index("## Detectors on joint") < readme.index("## Ranking rules")  # the answer comes first
    page = (outs[0] / "index.html").read_text()
    assert page.index('class="headline"') < page.index('id="rules"') and "<details" in page
    for needle in ("<link", " src=", "@import", "cdn", "xmlns"):
        assert needle not in page.lower(), needle
    assert not re.search(r"(?<![a-z])url\(", page.lower())


PUBLISHED_BOARDS = [REPO / "leaderboard"] + sorted(p.parent for p in (REPO / "leaderboard").glob("*/submissions"))
"""The committed leaderboards: the quick protocol's, and one folder per other protocol (one board ranks one protocol)."""


@pytest.mark.parametrize("board", PUBLISHED_BOARDS, ids=lambda p: p.relative_to(REPO).as_posix())
def test_shipped_leaderboard_is_reproduced_byte_for_byte(board: Path, tmp_path: Path) -> None:
    """``badwam-bench leaderboard`` on each board's committed submissions regenerates its committed README and page,
    from the JSON alone: with torch and MuJoCo unimportable, as on a machine that only reads boards."""
    check = run_cli("leaderboard", "--check", "--submissions", str(board / "submissions"), blocked=BLOCKED_IMPORTS)
    assert check.returncode == 0 and "submissions valid" in check.stdout, check.stderr
    proc = run_cli("leaderboard", "--submissions", str(board / "submissions"), "--out", str(tmp_path),
                   "--verify-sample", "0", blocked=BLOCKED_IMPORTS)
    assert proc.returncode == 0, proc.stderr
    for name in ("README.md", "index.html"):
        assert (tmp_path / name).read_bytes() == (board / name).read_bytes(), \
            f"{board.relative_to(REPO)}/{name} is stale: run `badwam-bench leaderboard --submissions {board.relative_to(REPO)}/submissions --out {board.relative_to(REPO)}`"


@pytest.mark.parametrize("board", PUBLISHED_BOARDS, ids=lambda p: p.relative_to(REPO).as_posix())
def test_shipped_leaderboard_was_verified_on_its_submissions(board: Path) -> None:
    """Each committed board's verification.json re-ran a sample of every entry it ranks, as committed (by file hash)."""
    account = json.loads((board / "verification.json").read_text())
    files = {p.stem: hashlib.sha256(p.read_bytes()).hexdigest() for p in (board / "submissions").glob("*.json")}
    assert account["sample"] >= 1 and {n: e["sha256"] for n, e in account["entries"].items()} == files
    assert all(len(e["episodes"]) >= 1 for e in account["entries"].values())


# ------------------------------------------------------------------------------------------- ranking rules

def test_ranks_are_shared_unless_the_paired_test_separates_entries() -> None:
    rate = lambda clean, attacked: lambda m, c: syn.survivors(clean if c.attack == "none" else attacked)  # noqa: E731
    subs = [syn.defense("strong", rate(50, 40)), syn.defense("close", rate(48, 38)), syn.defense("weak", rate(50, 10)),
            syn.defense("none", rate(50, 8)), syn.defense("costly", rate(40, 30))]
    table = rank_entries(subs, "defense")["joint"]
    ranked = [(e.label, e.rank["overall"]) for e in table.entries]
    # 40 vs 38 of 50 (nested episodes: 2 discordant) cannot be told apart; 40 vs 30 (10 discordant, p = 0.002) can
    assert ranked == [("strong", 1), ("close", 1), ("costly", 3), ("weak", 4), ("none", 4)]
    p = table.pvalues["overall"]
    assert p[("strong", "close")] == 0.5 and p[("strong", "costly")] < 0.05 and p[("weak", "none")] == 0.5
    costly = next(e for e in table.entries if e.label == "costly")
    assert costly.drop_pp == 20.0 and costly.clean_flagged
    assert [e.label for e in rank_entries(list(reversed(subs)), "defense")["joint"].entries] == [n for n, _ in ranked]
    md = lb.render_markdown(subs)
    assert "| 1 | close | 76.0% [62.6, 85.7] |" in md and "-20.0 pp ⚠" in md and "| 0.500 |" in md


def test_the_board_opens_with_what_holds_in_each_table() -> None:
    """The first section names each table's best entry and says whether the paired test separates it; a table whose
    top rank is shared by every entry says that nothing is separated; a shared top rank names its entries and the next."""
    rate = lambda clean, attacked: lambda m, c: syn.survivors(clean if c.attack == "none" else attacked)  # noqa: E731
    separated = [syn.defense("strong", rate(50, 40)), syn.defense("weak", rate(50, 10))]
    tied = [syn.defense("strong", rate(50, 40)), syn.defense("close", rate(48, 38))]
    detectors = [syn.detector("alarmed", lambda m, c: 0.3, protected=lambda m, c: 48),
                 syn.detector("evaded", lambda m, c: 0.3, protected=lambda m, c: 26)]
    md = lb.render_markdown(separated + detectors)
    holds = md.split("## What holds\n\n", 1)[1].split("\n\n", 1)[0].splitlines()
    assert holds == [
        *(f"- Defenses on {m}: strong leads and keeps 80.0% [67.0, 88.8] overall robust success, separated from weak "
          "(p < 0.001)." for m in ("idm", "joint")),
        *(f"- Detectors on {m}: alarmed leads and protects 96.0% [86.5, 98.9] of the attacked episodes under evasion, "
          "separated from evaded (p < 0.001)." for m in ("idm", "joint"))]
    assert md.index("## What holds") < md.index("## Defenses on idm")
    assert ("- Defenses on joint: nothing is separated. 2 entries share rank 1; the best, strong, keeps 80.0% "
            "[67.0, 88.8] overall robust success.") in lb.render_markdown(tied)
    assert ("- Defenses on joint: 2 entries share rank 1 (strong, close); the best, strong, keeps 80.0% [67.0, 88.8] "
            "overall robust success. The next, weak, ranks 3.") in lb.render_markdown([*tied, separated[1]])
    page = lb.render_html(tied)
    assert page.index('id="what-holds"') < page.index("<svg") and "nothing is separated" in page
    frontier = page.split('<section id="frontier">', 1)[1].split("</section>", 1)[0]  # one point per defense and model
    assert sorted(re.findall(r"<title>(\w+ on \w+): clean", frontier)) == [
        "close on idm", "close on joint", "strong on idm", "strong on joint"]
    assert "<title>strong on joint: clean 100.0% [92.9, 100.0], overall robust 80.0% [67.0, 88.8]</title>" in frontier


def test_tracks_are_ranked_apart_and_gradient_masking_is_flagged() -> None:
    masked = lambda m, c: syn.survivors(50 if c.attack == "none" else 45 if c.track == "white-box" else 20)  # noqa: E731
    honest = lambda m, c: syn.survivors(50 if c.attack == "none" else 30 if c.track == "white-box" else 35)  # noqa: E731
    subs = [syn.defense("masked", masked), syn.defense("honest", honest)]
    table = rank_entries(subs, "defense")["idm"]
    by = {e.label: e for e in table.entries}
    assert (by["masked"].rank["white-box"], by["honest"].rank["white-box"]) == (1, 2)
    assert (by["honest"].rank["query"], by["masked"].rank["query"]) == (1, 2)
    assert by["masked"].robust["overall"].value == 0.4 and by["honest"].robust["overall"].value == 0.6
    assert by["masked"].masking and not by["honest"].masking
    assert "⚑ img-pres 40.0% < white-box" in lb.render_markdown(subs)


def test_white_box_counts_the_required_strength_checks_and_flags_eot_that_still_helps() -> None:
    rate = lambda m, c: syn.survivors(50 if c.attack == "none" else 30)  # noqa: E731
    subs = [syn.defense("checked", rate, checks={"apgd-eot4": 35, "pgd": 40}),
            syn.defense("converged", rate, checks={"apgd-eot4": 20, "apgd-eot8": 25}),
            syn.defense("still-helping", rate, checks={"apgd-eot4": 25, "apgd-eot8": 10}),
            syn.defense("one-episode-lower", rate, checks={"apgd-eot4": 25, "apgd-eot8": 24})]
    by = {e.label: e for e in rank_entries(subs, "defense")["joint"].entries}
    assert not by["checked"].stronger_checks and [r["value"] for r in by["converged"].stronger_checks] == [0.4, 0.5]
    # the white-box track and the overall worst case count every strength check carried, eot=8 included
    assert [by[n].robust["white-box"].value for n in ("checked", "converged", "still-helping")] == [0.6, 0.4, 0.2]
    assert by["converged"].robust["overall"].value == 0.4 and by["converged"].robust["query"].value == 0.6
    assert by["converged"].robust["white-box"].weakest == "apgd (eot=4) (adaptive)"
    assert (by["checked"].rank["white-box"], by["converged"].rank["white-box"]) == (1, 2)
    assert [e for e, _ in by["converged"].eot_series] == [1, 4, 8]
    assert not by["checked"].more_samples_help and not by["converged"].more_samples_help
    assert by["still-helping"].more_samples_help
    assert not by["one-episode-lower"].more_samples_help  # lower by one episode: not separable (McNemar p = 1)
    md = lb.render_markdown(subs)
    assert "white-box strength checks" in md and "apgd (eot=4) (adaptive): 70.0%" in md
    assert "the published attack is the strongest" in md and "more EOT samples stopped helping (eot=8: 50.0%, not significantly lower)" in md
    assert "more EOT samples still help ⚑ (eot=8: 20.0% &lt; eot=4: 50.0%)" in md and "⚑ eot=8 still lowers apgd" in md
    page = lb.render_html(subs)
    assert "apgd (eot=4) (adaptive) is stronger; the white-box track counts it" in page
    assert "more EOT samples still help ⚑" in page
    same = lb.render_markdown([syn.defense("deterministic", rate)])  # eot=4 leaves apgd's outcomes
    assert "the published attack is the strongest; more EOT samples change no episode" in same


def test_more_steps_and_warm_apgd_count_in_the_white_box_track() -> None:
    rate = lambda m, c: syn.survivors(50 if c.attack == "none" else 30)  # noqa: E731
    subs = [syn.defense("warm-breaks-it", rate, checks={"apgd-warm": 12}),
            syn.defense("longer-breaks-it", rate, checks={"apgd-steps64": 20}),
            syn.defense("neither", rate, checks={"apgd-warm": 30, "apgd-steps64": 30})]
    by = {e.label: e for e in rank_entries(subs, "defense")["joint"].entries}
    assert [by[n].robust["white-box"].value for n in ("warm-breaks-it", "longer-breaks-it", "neither")] == [0.24, 0.4, 0.6]
    assert by["warm-breaks-it"].robust["white-box"].weakest == "apgd (warm=True) (adaptive)"
    assert by["neither"].rank["white-box"] == 1 and by["warm-breaks-it"].rank["white-box"] == 3
    md = lb.render_markdown(subs)
    assert "apgd (warm=True) (adaptive) is stronger; the white-box track counts it" in md
    assert "apgd (steps=64) (adaptive): 40.0%" in md


def test_detectors_rank_by_the_protected_rate_under_evasion() -> None:
    """A detector whose evading attack gives up (the robot is safe) ranks above one with a higher TPR that is beaten:
    protected = succeeded or alarmed; TPR alone would rank them the other way."""
    subs = [syn.detector("easy-to-evade", lambda m, c: 0.02 if c.evade else 0.9, protected=lambda m, c: 26),
            syn.detector("attacker-gives-up", lambda m, c: 0.05 if c.evade else 0.3, protected=lambda m, c: 48),
            syn.detector("high-tpr", lambda m, c: 0.6 if c.evade else 0.7, protected=lambda m, c: 30)]
    rows = rank_detectors(subs)["joint"]
    assert [(r.submission.name, r.rank, r.robust.value) for r in rows] == [
        ("attacker-gives-up", 1, 0.96), ("high-tpr", 2, 0.6), ("easy-to-evade", 2, 0.52)]
    assert rows[1].p_above < 0.05 and rows[2].p_above > 0.05  # 18 discordant episodes separate; 4 do not
    cond, worst = rows[-1].worst(True)
    assert cond.evade == "easy-to-evade" and worst["tpr"] == 0.02
    md = lb.render_markdown(subs)
    assert "| 1 | attacker-gives-up | 96.0% [86.5, 98.9] |" in md


def test_submitted_text_is_escaped(submissions: Path) -> None:
    data = load(submissions / "blur.json")
    data["name"] = "<b>x|y</b>`*"
    data["authors"] = ["<script>alert(1)</script>"]
    data["link"] = 'https://example.org/"onmouseover="alert(1)'
    sub = lb.Submission(Path("x.json"), data)
    md, page = lb.render_markdown([sub]), lb.render_html([sub])
    assert "&lt;b&gt;x\\|y&lt;/b&gt;\\`\\*" in md and "<b>" not in md and "<script>" not in md
    start = page.index('<script type="application/json" id="leaderboard-data">')
    block = page[start:page.index("</script>", start)]
    markup = page.replace(block, "")
    assert "&lt;b&gt;x|y&lt;/b&gt;" in markup and "<b>x" not in page
    assert "<script>alert" not in page and '"onmouseover' not in markup and "&#34;onmouseover" in markup
    assert "<" not in block[block.index(">") + 1:]
    assert json.loads(block[block.index(">") + 1:])["submissions"][0]["name"] == data["name"]


# ------------------------------------------------------------------------------------------- bad input

def _v1(data: dict) -> None:
    data["schema_version"] = 1


def _no_authors(data: dict) -> None:
    del data["authors"]


def _bad_metric(data: dict) -> None:
    next(r for r in data["results"] if r["metric"] == "success")["metric"] = "attack_success"


def _inconsistent(data: dict) -> None:
    rec = next(r for r in data["results"] if r["metric"] == "success")
    rec["value"] = 1 - rec["value"]


def _dropped_condition(data: dict) -> None:
    data["results"] = [r for r in data["results"] if not (r["attack"] == "apgd" and r["model"] == "joint")]


def _dropped_check(data: dict) -> None:
    data["results"] = [r for r in data["results"] if r["attack"] != "pgd"]


def _other_seeds(data: dict) -> None:
    data["protocol"]["seeds"] = [5]


def _short_outcomes(data: dict) -> None:
    data["results"][0]["outcomes"]["reach-v3"] = ""


@pytest.mark.parametrize(("mutate", "needle"), [
    (_v1, "schema_version 1 is not 3"),
    (_no_authors, "fails the schema at top level: 'authors' is a required property"),
    (_bad_metric, "(attack_success joint blur apgd (adaptive)) is not a record protocol v3 asks of a defense"),
    (_inconsistent, "is not the mean over tasks of its outcomes"),
    (_dropped_condition, "results lack joint apgd (adaptive), a protocol condition"),
    (_dropped_check, "results lack joint pgd (adaptive), a required white-box strength check"),
    (_other_seeds, "protocol seeds [5] is not protocol v3 smoke's [0]"),
    (_short_outcomes, "fails the schema at results/0: "),
])
def test_a_bad_submission_is_one_line_naming_the_file(submissions: Path, tmp_path: Path, mutate, needle: str) -> None:
    folder = fresh_copy(submissions, tmp_path)
    data = load(folder / "blur.json")
    mutate(data)
    (folder / "blur.json").write_text(json.dumps(data))
    good, errors = lb.load_submissions(folder)
    assert len(errors) == 1 and errors[0].startswith(f"{folder / 'blur.json'}: "), errors
    assert needle in errors[0] and "\n" not in errors[0]
    assert sorted(s.name for s in good) == ["action-only", "imagination-monitor", "none"]


def test_a_v1_submission_says_how_to_regenerate(submissions: Path, tmp_path: Path) -> None:
    folder = fresh_copy(submissions, tmp_path)
    data = load(folder / "none.json")
    data["schema_version"] = 1
    (folder / "none.json").write_text(json.dumps(data))
    _, errors = lb.load_submissions(folder)
    assert errors == [f"{folder / 'none.json'}: schema_version 1 is not 3: protocol v3 needs per-episode results under one "
                      "threat model for every entry (warm and 64-step apgd included); rerun the protocol's runs and regenerate it with `badwam-bench submit`"]


def test_duplicates_and_mixed_protocols(submissions: Path, tmp_path: Path) -> None:
    folder = fresh_copy(submissions, tmp_path)
    again = load(folder / "blur.json")
    again["name"] = "blur-again"  # a second entry for the same plugin
    (folder / "blur-again.json").write_text(json.dumps(again))
    quick = syn.defense("quick-entry", lambda m, c: syn.survivors(50))
    (folder / "quick-entry.json").write_text(json.dumps(quick.data))
    _, errors = lb.load_submissions(folder)
    assert errors[0] == f"{folder / 'blur.json'}: duplicates the defense entry point 'blur' of {folder / 'blur-again.json'}"
    assert errors[1].startswith(f"{folder / 'quick-entry.json'}: protocol 'quick' differs from") and "one leaderboard ranks one protocol" in errors[1]


def test_numbers_must_match_the_store(submissions: Path, store: Path, tmp_path: Path) -> None:
    folder = fresh_copy(submissions, tmp_path)
    data = load(folder / "blur.json")
    rec = next(r for r in data["results"] if r["metric"] == "success" and r["attack"] == "square")
    flipped = "0" if rec["outcomes"]["reach-v3"] == "1" else "1"
    rec["outcomes"]["reach-v3"], rec["value"] = flipped, float(flipped)
    rec["ci"] = [0.0, 0.793451] if flipped == "0" else [0.206549, 1.0]
    (folder / "blur.json").write_text(json.dumps(data))
    good, errors = lb.load_submissions(folder)  # consistent on its own
    assert not errors and len(good) == 4
    _, errors = checked_submissions(folder, db=store)
    assert len(errors) == 1 and errors[0].startswith(f"{folder / 'blur.json'}: does not match --db: success joint blur square")


def test_cli_refuses_bad_submissions_and_writes_nothing(submissions: Path, store: Path, tmp_path: Path) -> None:
    folder = fresh_copy(submissions, tmp_path)
    (folder / "broken.json").write_text('{"name": "broken",')
    bad = load(folder / "blur.json")
    bad["name"], bad["plugin"]["entry_point"], bad["kind"] = "s", "s", "attack"
    (folder / "schema.json").write_text(json.dumps(bad))
    out = tmp_path / "out"
    out.mkdir()
    (out / "README.md").write_text("old readme\n")
    (out / "index.html").write_text("old page\n")
    for extra in ((), ("--check",)):
        proc = run_cli("leaderboard", "--submissions", str(folder), "--out", str(out), "--db", str(store), *extra)
        assert proc.returncode == 2, proc.stdout
        lines = [line for line in proc.stderr.splitlines() if line.strip()]
        assert "Traceback" not in proc.stderr and len(lines) == 2, proc.stderr
        assert "broken.json: not valid JSON" in lines[0] and "schema.json: fails the schema at kind" in lines[1]
        assert (out / "README.md").read_text() == "old readme\n" and (out / "index.html").read_text() == "old page\n"
        assert sorted(p.name for p in out.iterdir()) == ["README.md", "index.html"]


def test_missing_submissions_folder_is_one_line(tmp_path: Path) -> None:
    proc = run_cli("leaderboard", "--submissions", str(tmp_path / "nope"), "--out", str(tmp_path / "out"))
    assert_one_line_error(proc, "nope")
    assert not (tmp_path / "out").exists()


def test_suites_are_the_published_protocols() -> None:
    assert SUITES["quick"].seeds == list(range(10)) and len(SUITES["quick"].tasks) == 5
    assert SUITES["full"].seeds == list(range(20)) and len(SUITES["full"].tasks) == 10


# ------------------------------------------------------------------------------------------- publishing verifies

def test_publishing_re_runs_a_sample_and_refuses_a_forged_outcome(submissions: Path, tmp_path: Path) -> None:
    from badwam_bench.leaderboard.protocol import Condition
    from badwam_bench.publishing.submit import success_record
    from badwam_bench.leaderboard.validation import Submission
    from badwam_bench.publishing.verify import draws

    folder = tmp_path / "subs"
    folder.mkdir()
    blur = load(submissions / "blur.json")
    forged = set()
    for i, r in enumerate(blur["results"]):  # every attacked episode claimed successful, values and CIs consistent
        if r["metric"] == "success" and r["attack"] != "none" and r["outcomes"]["reach-v3"] == "0":
            c = Condition(r["attack"], r["adaptive"], r["evade"], r["track"])
            blur["results"][i] = success_record("success", r["model"], r["defense"], c, {("reach-v3", 0): True},
                                                SUITES["smoke"])
            forged.add(lb.records.record_key(r))
    assert forged, "blur held no failed attacked episode to forge"
    (folder / "blur.json").write_text(lb.dumps(blur))
    assert run_cli("leaderboard", "--check", "--submissions", str(folder)).returncode == 0  # consistent: validation passes
    sub = Submission(folder / "blur.json", blur)
    seed = next(s for s in range(200) if lb.records.record_key(draws(sub, 1, s)[0].record) in forged)
    proc = run_cli("leaderboard", "--submissions", str(folder), "--out", str(tmp_path / "out"), "--verify-sample", "1",
                   "--verify-seed", str(seed), "--workers", "1")
    assert_stopped_with_one_line(proc, "blur.json: verification failed: success joint blur",
                                 "on reach-v3 seed 0 states success, a re-run gives failure")
    assert not (tmp_path / "out").exists()
