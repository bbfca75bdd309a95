"""The scripts under benchmarks/ run: each is how a published number was measured."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _script(name: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(ROOT / "benchmarks" / name), *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=600)


def test_shipped_models_script_measures_clean_gray_and_the_future():
    proc = _script("shipped_models.py", "--models", "joint", "--tasks", "reach-v3", "--episodes", "1",
                   "--gray-episodes", "1", "--workers", "1")
    assert proc.returncode == 0, proc.stderr
    assert "== joint: 1 episodes per task" in proc.stdout
    assert "reach-v3" in proc.stdout and "imagined-future MSE" in proc.stdout


def test_cascade_cost_script_times_both_modes_and_compares_robust_outcomes(tmp_path):
    proc = _script("cascade_cost.py", "--name", "action-only", "--tasks", "reach-v3", "--episodes", "1",
                   "--max-steps", "64", "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    assert "full-grid:" in proc.stdout and "cascade  :" in proc.stdout and "cascade / full grid CPU time:" in proc.stdout
    assert proc.stdout.count("per-episode outcomes identical") == 3 and "DIFFERENT" not in proc.stdout
    grid = next(line for line in proc.stdout.splitlines() if line.startswith("full-grid:"))
    assert grid.endswith("8 episodes run, 0 pruned, of 8")  # action-only's 8 required runs x 1 episode


def test_robust_cards_script_writes_the_leaderboard_numbers_into_a_card(tmp_path):
    import json

    proc = _script("robust_cards.py", "--models", "joint-at", "--cards", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    card = json.loads((tmp_path / "joint-at.json").read_text())["robust_success"]
    assert card["overall"]["rank"] == 1 and card["versus_undefended"]["model"] == "joint"
    assert 0 < card["versus_undefended"]["mcnemar_p"] < 0.01  # a real p-value, not rounded to 0


def test_clean_speed_script_times_a_tiny_run():
    proc = _script("clean_speed.py", "--tasks", "reach-v3", "--episodes", "1", "--workers", "1")
    assert proc.returncode == 0, proc.stderr
    assert "1 clean episodes of joint on 1 tasks, 1 workers:" in proc.stdout and "time inside the loop: render" in proc.stdout


def test_training_cost_script_times_each_recipe(tmp_path):
    import os

    cache = tmp_path / "cache"
    made = subprocess.run([sys.executable, "-c", "from badwam_bench.cli.commands import main; main()", "collect", "--tasks",
                           "reach-v3", "--demos", "1", "--workers", "1", "--cache", str(cache)],
                          capture_output=True, text=True, timeout=600)
    assert made.returncode == 0, made.stderr
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "training_cost.py"), "--tasks", "reach-v3",
                           "--batches", "1", "--batch-size", "8", "--threads", "1"], capture_output=True, text=True,
                          cwd=ROOT, timeout=600, env={**os.environ, "BADWAM_CACHE": str(cache)})
    assert proc.returncode == 0, proc.stderr
    for recipe in ("plain", "noise", "fgsm-rs", "pgd", "trades"):
        assert recipe in proc.stdout


def test_perf_script_runs_a_tiny_side_by_side():
    proc = _script("perf.py", "--tasks", "reach-v3", "--episodes", "1", "--workers", "1", "--max-steps", "32")
    assert proc.returncode == 0, proc.stderr
    assert "1 episodes of joint (reach-v3), one process, one lockstep batch" in proc.stdout
    assert "projection" in proc.stdout


def test_concurrent_stores_script_counts_crashes_and_duplicated_work():
    proc = _script("concurrent_stores.py", "--pairs", "1", "--episodes", "1")
    assert proc.returncode == 0, proc.stderr
    assert "1 pairs of runs on fresh stores: 0 crashed, 2 episodes computed, 0 computed twice" in proc.stdout


def test_every_benchmark_script_answers_help(capsys, monkeypatch):
    """In this process (one interpreter start for all): each script's argparse answers --help and exits 0."""
    import runpy

    import pytest

    scripts = sorted(p.name for p in (ROOT / "benchmarks").glob("*.py") if "__main__" in p.read_text())
    assert "shipped_models.py" in scripts and len(scripts) >= 7
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    for name in scripts:
        monkeypatch.setattr(sys, "argv", [name, "--help"])
        with pytest.raises(SystemExit) as stop:
            runpy.run_path(str(ROOT / "benchmarks" / name), run_name="__main__")
        out = capsys.readouterr().out
        assert stop.value.code == 0 and "usage:" in out, (name, out)


def test_publish_script_refuses_an_unknown_entry_and_writes_nothing_when_a_rebuild_fails(tmp_path):
    unknown = _script("publish_leaderboard.py", "--db", str(tmp_path / "quick.sqlite"), "--only", "nope")
    assert unknown.returncode != 0 and "--only nope: no committed quick submission" in unknown.stderr
    board = ROOT / "leaderboard" / "full"
    before = sorted((p, p.read_bytes()) for p in board.rglob("*") if p.is_file())
    failed = _script("publish_leaderboard.py", "--full-db", str(tmp_path / "full.sqlite"), "--only", "joint")
    assert failed.returncode != 0  # the committed full joint is rebuilt from a store that does not exist ...
    assert failed.stderr.startswith("full joint: error: ") and "full.sqlite" in failed.stderr, failed.stderr
    assert sorted((p, p.read_bytes()) for p in board.rglob("*") if p.is_file()) == before  # ... and nothing is written


def test_robust_validation_runs_on_validation_seeds_and_writes_the_candidates_card(tmp_path):
    import json
    import shutil
    import sqlite3

    from badwam_bench.models import CHECKPOINT_DIR

    candidate = tmp_path / "candidate.safetensors"
    shutil.copy(CHECKPOINT_DIR / "joint-at.safetensors", candidate)
    shutil.copy(CHECKPOINT_DIR / "joint-at.json", candidate.with_suffix(".json"))
    db = tmp_path / "val.sqlite"
    proc = _script("robust_validation.py", "--models", str(candidate), "--clean-tasks", "reach-v3", "--clean-episodes",
                   "1", "--tasks", "reach-v3", "--episodes", "1", "--max-steps", "16", "--workers", "1", "--db", str(db),
                   "--write-card")
    assert proc.returncode == 0, proc.stderr
    row = next(line for line in proc.stdout.splitlines() if line.startswith(f"| {candidate} |"))
    assert "| fgsm-rs eps 0.03, 4 epochs |" in row and row.endswith("| 0/1 | 0/1 | 0/1 | 0/1 | 0/1 |")  # 16 steps: unsolved
    validation = json.loads(candidate.with_suffix(".json").read_text())["validation"]
    assert validation["run_seed"] == 1 and validation["attacked"]["robust"] == 0 and len(validation["weights_sha256"]) == 64
    seeds = {s for (s,) in sqlite3.connect(db).execute("SELECT DISTINCT seed FROM episodes")}
    assert seeds == {10000}  # run seed 1: never a leaderboard seed
