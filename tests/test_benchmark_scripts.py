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
                   "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    assert "full-grid:" in proc.stdout and "cascade  :" in proc.stdout and "cascade / full grid CPU time:" in proc.stdout
    assert proc.stdout.count("per-episode outcomes identical") == 3 and "DIFFERENT" not in proc.stdout
    grid = next(line for line in proc.stdout.splitlines() if line.startswith("full-grid:"))
    assert grid.endswith("6 episodes run, 0 pruned, of 6")  # action-only's 6 required runs x 1 episode
