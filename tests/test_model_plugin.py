"""A WAM as a plugin: the worked example installed for real, run through the suite, submitted as a model entry."""

import json
import sqlite3
from pathlib import Path

from tests.conftest import assert_one_line_error, run_cli
from tests.test_plugins import ROOT, install, install_renamed


def test_example_model_plugin_runs_and_submits(tmp_path: Path) -> None:
    env = install(ROOT / "examples" / "ensemble-wam", tmp_path)
    listing = run_cli("list", env=env)
    assert "ensemble               badwam_ensemble:EnsembleWAM [badwam-ensemble-wam 0.1.0]" in listing.stdout, listing.stdout
    db = tmp_path / "r.sqlite"
    out = tmp_path / "subs" / "ensemble.json"
    submitted = run_cli("submit", "--smoke", "--name", "ensemble", "--run", "--workers", "1", "--db", str(db),
                        "--out", str(out), env=env)  # the whole protocol (a cascade) in one command
    assert submitted.returncode == 0, submitted.stderr
    ids = {json.loads(j)["model_id"] for (j,) in sqlite3.connect(db).execute("SELECT json FROM configs")}
    assert len(ids) == 1 and ids.pop().startswith("ensemble@badwam-ensemble-wam-0.1.0+joint@")
    data = json.loads(out.read_text())
    assert data["kind"] == "model" and data["plugin"]["object"] == "badwam_ensemble:EnsembleWAM"
    assert {c["attack"] for c in data["protocol"]["conditions"]} == {"none", "spsa", "img-pres", "square", "square-img-pres",
                                                                    "apgd"}
    check = run_cli("leaderboard", "--check", "--submissions", str(out.parent), "--db", str(db), env=env)
    assert check.returncode == 0 and "1 submissions valid and matching" in check.stdout, check.stderr


def test_a_model_plugin_is_unknown_where_it_is_not_installed(tmp_path: Path) -> None:
    env = install_renamed(ROOT / "examples" / "ensemble-wam", tmp_path, "ensemble")  # a name no user has installed
    assert "ensemble-private " in run_cli("list", env=env).stdout
    missing = run_cli("run", "--model", "ensemble-private", "--tasks", "reach-v3", "--db", str(tmp_path / "x.sqlite"))
    assert_one_line_error(missing, "unknown model 'ensemble-private'", "joint")
    assert not (tmp_path / "x.sqlite").exists()
