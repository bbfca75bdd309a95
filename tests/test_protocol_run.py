"""One command from an entry to its submission: the protocol as one source, the cascade, resuming, reproducing."""

from __future__ import annotations

import json
import shlex
import shutil
import signal
import sqlite3
import subprocess
from pathlib import Path

import pytest

from badwam_bench import leaderboard as lb
from badwam_bench import registry
from badwam_bench.leaderboard.protocol import (GROUPS, KINDS, MODES, SUITES, TRACKS, Condition, RequiredRun,
                                               describe)
from badwam_bench.leaderboard.ranking import rank_entries
from badwam_bench.leaderboard.validation import Submission, first_problem
from badwam_bench.publishing.protocol_runs import installed_runs
from badwam_bench.publishing.submit import default_command
from tests.conftest import action_only_smoke_store, assert_one_line_error, run_cli, run_cli_killed_after

ENTRY = ("--smoke", "--name", "action-only", "--workers", "1")


def submit_run(db: Path, out: Path, *extra: str) -> subprocess.CompletedProcess:
    proc = run_cli("submit", *ENTRY, "--run", *extra, "--db", str(db), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    return proc


@pytest.fixture(scope="module")
def grid(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """action-only's smoke submission as a full grid: its generated command executed in a fresh store (shared with
    the leaderboard tests), then submit."""
    folder = tmp_path_factory.mktemp("grid")
    (folder / "command.txt").write_text(default_command("model", "action-only", SUITES["smoke"]))
    shutil.copy(action_only_smoke_store(tmp_path_factory), folder / "store.sqlite")  # that command, executed
    proc = run_cli("submit", "--smoke", "--name", "action-only", "--db", str(folder / "store.sqlite"),
                   "--out", str(folder / "action-only.json"))
    assert proc.returncode == 0, proc.stderr
    return folder


@pytest.fixture(scope="module")
def cascade(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The same entry as a cascade (the default of ``submit --run``) in a fresh store: SIGKILLed right after its
    first episode is stored, then run again to the end."""
    folder = tmp_path_factory.mktemp("cascade")
    db, out = folder / "store.sqlite", folder / "action-only.json"
    killed = run_cli_killed_after("badwam_bench.results.store:Store.write_episode", 1, "submit", *ENTRY, "--run", "--db", str(db),
                                  "--out", str(out))
    assert killed.returncode == -signal.SIGKILL, killed.stderr
    assert not out.exists()
    with sqlite3.connect(db) as con:
        stored = con.execute("SELECT COUNT(*) FROM episodes").fetchone()[0]
    assert stored == 1
    resumed = submit_run(db, out)
    (folder / "stderr.txt").write_text(resumed.stderr)
    (folder / "stored.txt").write_text(str(stored))
    return folder


def load(path: Path) -> dict:
    return json.loads(path.read_text())


def test_the_command_in_a_submission_reproduces_it_byte_for_byte(grid: Path, tmp_path: Path) -> None:
    submission = load(grid / "action-only.json")
    assert submission["mode"] == "full-grid" and submission["command"].startswith("badwam-bench run --model action-only")
    assert submission["command"] == (grid / "command.txt").read_text()  # what filled the fresh store is its command
    # submit --run --full-grid on that store finds every episode and writes the same bytes
    store = tmp_path / "store.sqlite"
    shutil.copy(grid / "store.sqlite", store)
    proc = submit_run(store, tmp_path / "again.json", "--full-grid")
    assert "0 episodes run" in proc.stderr.splitlines()[-1]
    assert (tmp_path / "again.json").read_bytes() == (grid / "action-only.json").read_bytes()


def test_cascade_gives_the_full_grids_robust_outcomes_with_fewer_episodes(grid: Path, cascade: Path) -> None:
    full, pruned = load(grid / "action-only.json"), load(cascade / "action-only.json")
    assert pruned["mode"] == "cascade" and pruned["command"] == ("badwam-bench submit --name action-only --kind model "
                                                                  "--run --smoke")
    (a,), (b,) = (rank_entries([Submission(Path(n), d)], "model")["models"].entries for n, d in
                  (("full", full), ("cascade", pruned)))
    for track in (*TRACKS, "overall"):
        assert a.robust[track].outcomes == b.robust[track].outcomes
        assert a.robust[track].value == b.robust[track].value
    assert sum(r["episodes"] for r in pruned["results"]) < sum(r["episodes"] for r in full["results"])
    summary = (cascade / "stderr.txt").read_text().splitlines()[-1]
    assert "pruned by the cascade" in summary and " 0 pruned" not in summary
    not_run = [r for r in pruned["results"] if r["episodes"] == 0]
    assert all(r["value"] is None and set(r["outcomes"].values()) == {"-"} for r in not_run)


def test_a_stopped_run_resumes_to_the_same_submission(grid: Path, cascade: Path, tmp_path: Path) -> None:
    """The cascade fixture was killed mid-run and resumed: it equals the cascade built from the uninterrupted grid."""
    stored = int((cascade / "stored.txt").read_text())
    assert stored >= 1 and f"{stored} already in" in (cascade / "stderr.txt").read_text().splitlines()[-1]
    store = tmp_path / "store.sqlite"
    shutil.copy(grid / "store.sqlite", store)  # the full grid holds every episode a cascade needs
    proc = submit_run(store, tmp_path / "as-cascade.json")
    assert "0 episodes run" in proc.stderr.splitlines()[-1]
    assert (tmp_path / "as-cascade.json").read_bytes() == (cascade / "action-only.json").read_bytes()


def _command_runs(command: str) -> set[tuple]:
    """(model, attack, adaptive, evade, defense, params, detectors) of every run the command's lines execute."""
    runs = set()
    for line in command.split(" && "):
        argv = shlex.split(line)
        assert argv[:2] == ["badwam-bench", "run"]
        opts: dict[str, list[str]] = {}
        flags = set()
        i = 2
        while i < len(argv):
            if argv[i] == "--adaptive":
                flags.add("adaptive")
                i += 1
                continue
            opts.setdefault(argv[i], []).append(argv[i + 1])
            i += 2
        params = tuple(sorted(tuple(p.split("=", 1)) for p in opts.get("--attack-param", [])))
        defense = opts.get("--defense", ["none"])[0]
        for model in opts["--model"][0].split(","):
            for attack in opts["--attack"][0].split(","):
                adaptive = "adaptive" in flags and attack != "none"
                runs.add((model, attack, adaptive, opts.get("--evade", [""])[0], defense, params, opts["--detectors"][0]))
    return runs


@pytest.mark.parametrize("kind, name", [("defense", "blur"), ("defense", "none"), ("detector", "imagination-monitor"),
                                        ("model", "action-only"), ("model", "joint")])
@pytest.mark.parametrize("suite", ["smoke", "quick"])
def test_the_generated_command_runs_every_required_run(kind: str, name: str, suite: str) -> None:
    runs = [r for r in installed_runs(kind, name, SUITES[suite]) if not r.optional]
    command = default_command(kind, name, SUITES[suite])
    executed = _command_runs(command)
    for r in runs:
        params = tuple((k, str(v).lower() if isinstance(v, bool) else str(v)) for k, v in r.params)
        want = (r.model, r.condition.attack, r.condition.adaptive and r.defense != "none", r.condition.evade, r.defense,
                params, r.detectors)
        assert want in executed, f"{want} is required but not in {command}"
    assert f"--tasks {','.join(SUITES[suite].tasks)} --episodes {SUITES[suite].episodes}" in command
    # a run added to the protocol must reach the command: the check above fails for one the command lacks
    extra = RequiredRun(runs[0].model, Condition("apgd", False, "", "white-box"), runs[0].defense, (("eot", 8),))
    assert (extra.model, "apgd", False, "", extra.defense, (("eot", "8"),), "none") not in executed


def test_the_schema_enums_are_the_protocols() -> None:
    schema = lb.schema()
    props = schema["properties"]
    assert props["kind"]["enum"] == list(KINDS)
    assert props["plugin"]["properties"]["group"]["enum"] == [GROUPS[k] for k in KINDS]
    assert props["protocol"]["properties"]["name"]["enum"] == list(SUITES)
    assert props["mode"]["enum"] == list(MODES)
    tracks = props["protocol"]["properties"]["conditions"]["items"]["properties"]["track"]["enum"]
    assert tracks == ["clean", *TRACKS]
    # the budget is the query attacks' own default, not a second constant
    assert describe(SUITES["quick"])["budget"] == registry.create("attack", "square").params()["budget"]


def test_a_cascade_that_skips_a_live_episode_is_refused(cascade: Path, tmp_path: Path) -> None:
    data = load(cascade / "action-only.json")
    live = next(r for r in data["results"] if r["episodes"] and r["attack"] != "none")
    live["outcomes"] = {t: "-" * len(b) for t, b in live["outcomes"].items()}
    live["episodes"], live["value"], live["ci"] = 0, None, None
    assert "it must run exactly those" in first_problem(data)
    grid = load(cascade / "action-only.json")
    grid["mode"] = "full-grid"
    assert "only a cascade submission may" in first_problem(grid)
    folder = tmp_path / "subs"
    folder.mkdir()
    (folder / "a.json").write_text(json.dumps(data))
    proc = run_cli("leaderboard", "--check", "--submissions", str(folder), "--out", str(tmp_path / "lb"))
    assert_one_line_error(proc, "a.json", "it must run exactly those")


def test_a_cascade_submission_checks_against_its_store_and_renders(cascade: Path, tmp_path: Path) -> None:
    folder = tmp_path / "subs"
    folder.mkdir()
    (folder / "action-only.json").write_bytes((cascade / "action-only.json").read_bytes())
    check = run_cli("leaderboard", "--check", "--submissions", str(folder), "--db", str(cascade / "store.sqlite"),
                    "--out", str(tmp_path / "no"))
    assert check.returncode == 0, check.stderr
    built = run_cli("leaderboard", "--submissions", str(folder), "--out", str(tmp_path / "lb"), "--verify-sample", "0")
    assert built.returncode == 0, built.stderr
    readme = (tmp_path / "lb" / "README.md").read_text()
    assert "not run (0 of 1)" in readme and "A **cascade** submission" in readme
    assert "not run (0 of 1)" in (tmp_path / "lb" / "index.html").read_text()


def test_the_docs_show_the_generated_full_grid_command() -> None:
    readme = (Path(__file__).resolve().parents[1] / "docs" / "leaderboard.md").read_text()
    command = default_command("defense", "blur", SUITES["quick"]).replace("--defense blur", "--defense NAME")
    assert f"```bash\n{command}\n```" in readme


def test_synthetic_entries_rank_and_flag_the_same_as_cascades() -> None:
    """Ranks, robust success and the masking / EOT flags agree between a full grid and its cascade."""
    from tests import synthetic as syn

    rate = lambda m, c: syn.survivors(50 if c.attack == "none" else 30)  # noqa: E731
    masked = lambda m, c: syn.survivors(50 if c.attack == "none" else 45 if c.track == "white-box" else 20)  # noqa: E731
    subs = [syn.defense("strong", lambda m, c: syn.survivors(50 if c.attack == "none" else 40)),
            syn.defense("weak", lambda m, c: syn.survivors(50 if c.attack == "none" else 10)),
            syn.defense("masked", masked),
            syn.defense("still-helping", rate, checks={"apgd-eot4": 25, "apgd-eot8": 10}),
            syn.defense("converged", rate, checks={"apgd-eot4": 30, "apgd-eot8": 30})]
    grids, cascades = rank_entries(subs, "defense"), rank_entries([syn.as_cascade(s) for s in subs], "defense")
    for model in grids:
        for a, b in zip(grids[model].entries, cascades[model].entries):
            assert a.label == b.label and a.rank == b.rank
            assert {t: r.outcomes for t, r in a.robust.items()} == {t: r.outcomes for t, r in b.robust.items()}
            assert bool(a.masking) == bool(b.masking) and a.more_samples_help == b.more_samples_help
    flagged = {e.label for e in cascades["joint"].entries if e.masking}
    helping = {e.label for e in cascades["joint"].entries if e.more_samples_help}
    assert flagged == {"masked"} and helping == {"still-helping"}
    page = lb.render_markdown([syn.as_cascade(s) for s in subs])
    assert "of 30 run" in page and "⚑ query track" in page
