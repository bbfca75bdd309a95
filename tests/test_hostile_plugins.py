"""Hostile plugins through the CLI: whatever a plugin raises, prints or starts, the user sees one line and the run's
processes end with it."""

import os
import re
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from badwam_bench.errors import DEBUG_HINT
from tests.conftest import assert_one_line_error, run_cli
from tests.test_plugins import ROOT, _processes_marked, install

QUICK = ("--tasks", "reach-v3", "--episodes", "1", "--attack", "none", "--detectors", "none")
POOLED = ("--tasks", "reach-v3", "--episodes", "2", "--batch-size", "1", "--attack", "none", "--detectors", "none",
          "--workers", "2")
FIRST_LINE = "line one of the plugin's message"


@pytest.fixture(scope="module")
def hostile(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """The misbehaving plugins, installed once for this file's tests."""
    return install(ROOT / "tests" / "plugins" / "bad_plugins", tmp_path_factory.mktemp("hostile"))


def assert_error_after_progress(proc: subprocess.CompletedProcess, *needles: str) -> str:
    """Exit 2 and, after the progress bar's redraws, one error line holding ``needles``; no traceback, no escapes."""
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and not re.search(r"[\x00-\x08\x0b\x0c\x0e-\x1f\x7f]", proc.stderr), proc.stderr
    lines = [line for line in re.split(r"[\r\n]", proc.stderr) if line.strip()]
    assert all(line.startswith("episodes:") for line in lines[:-1]), proc.stderr
    for needle in needles:
        assert needle in lines[-1], lines[-1]
    return lines[-1]


@pytest.mark.parametrize(("args", "message"), [
    (("--model", "predict-raises", *QUICK, "--workers", "1"),
     "model plugin 'predict-raises' breaks the predict rule: model 'predict-raises' predict raised RuntimeError: "),
    (("--model", "raises-mid-run", *QUICK, "--workers", "1"), "error: model 'raises-mid-run' predict raised RuntimeError: "),
    (("--model", "raises-mid-run", *POOLED), "error: model 'raises-mid-run' predict raised RuntimeError: "),
    (("--defense", "raises-forged", *QUICK, "--workers", "1"),
     "defense plugin 'raises-forged' breaks the transform rule: defense plugin 'raises-forged' raised RuntimeError: "),
    (("--defense", "constructor-raises", *QUICK, "--workers", "1"),
     "defense plugin 'constructor-raises' failed to construct: ValueError: "),
], ids=["model-gray-check", "model-mid-run", "model-mid-run-pool", "defense", "constructor"])
def test_a_raising_plugin_is_the_first_line_of_its_message_and_the_debug_hint(tmp_path: Path, hostile: dict,
                                                                              args: tuple, message: str) -> None:
    db = tmp_path / "r.sqlite"
    line = assert_error_after_progress(run_cli("run", *args, "--db", str(db), env=hostile), message)
    assert line.endswith(f"{message}{FIRST_LINE} ({DEBUG_HINT})"), line  # the forged traceback lines are gone


def test_a_plugins_own_error_type_loses_its_control_characters_and_later_lines(tmp_path: Path, hostile: dict) -> None:
    proc = run_cli("run", "--defense", "bad-input-forged", *QUICK, "--workers", "1", "--db", str(tmp_path / "r.sqlite"),
                   env=hostile)
    assert_one_line_error(proc, f"breaks the transform rule: line one with controls ({DEBUG_HINT})")
    assert not re.search(r"[\x00-\x08\x0b-\x1f\x7f]", proc.stderr.rstrip("\n")), repr(proc.stderr)


def test_badwam_debug_shows_the_plugins_traceback_instead_of_the_hint(tmp_path: Path, hostile: dict) -> None:
    proc = run_cli("run", "--model", "raises-mid-run", *QUICK, "--workers", "1", "--db", str(tmp_path / "r.sqlite"),
                   env={**hostile, "BADWAM_DEBUG": "1"})
    assert proc.returncode == 2
    assert "Traceback" in proc.stderr and "badwam_bad_plugins" in proc.stderr, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("error: model 'raises-mid-run' predict raised RuntimeError") and DEBUG_HINT not in last


def test_a_deadline_names_the_registered_model_not_its_wrapper(tmp_path: Path, hostile: dict) -> None:
    proc = run_cli("run", "--model", "hangs-model", "--defense", "blur", *QUICK, "--workers", "1", "--plugin-timeout", "3",
                   "--db", str(tmp_path / "r.sqlite"), env=hostile, timeout=180)
    assert_error_after_progress(proc, "error: model 'hangs-model' predict ran past its 3 s deadline", DEBUG_HINT)


@pytest.mark.parametrize("args", [(*QUICK, "--workers", "1"), POOLED], ids=["in-process", "pool"])
def test_a_plugins_child_process_ends_with_the_run(tmp_path: Path, hostile: dict, args: tuple) -> None:
    env = {**os.environ, **hostile, "BADWAM_TEST_MARK": uuid.uuid4().hex}
    command = [sys.executable, "-c", "from badwam_bench.cli.commands import main; main()", "run", "--defense", "spawns", *args,
               "--db", str(tmp_path / "r.sqlite")]
    proc = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        out, err = proc.communicate(timeout=300)  # returns only once every holder of the pipes has closed them
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert "joint +spawns none" in out
    assert _processes_marked(env["BADWAM_TEST_MARK"]) == []  # the plugin's `sleep 1000` is gone


@pytest.mark.parametrize(("args", "env", "message"), [
    (("--plugin-timeout", "1e10"), {}, "'--plugin-timeout'"),
    ((), {"BADWAM_PLUGIN_TIMEOUT": "1e10"}, "'--plugin-timeout' (env var: 'BADWAM_PLUGIN_TIMEOUT'): '1e10'"),
    ((), {"BADWAM_PLUGIN_TIMEOUT": "nan"}, "'nan' is not a finite number > 0 and <= 86400"),
    (("--workers", "99999999999999999999"), {}, "'--workers'"),
    ((), {"BADWAM_WORKERS": "inf"}, "'--workers'"),
    (("--batch-size", "99999999999999999999"), {}, "'--batch-size'"),
    (("--eps", "1e400"), {}, "--eps must be finite numbers"),
], ids=["timeout-flag", "timeout-env", "timeout-nan", "workers", "workers-env", "batch-size", "eps"])
def test_run_refuses_a_number_the_machine_cannot_honour(tmp_path: Path, args: tuple, env: dict, message: str) -> None:
    db = tmp_path / "r.sqlite"
    assert_one_line_error(run_cli("run", *QUICK, *args, "--db", str(db), env=env), message)
    assert not db.exists()


@pytest.mark.parametrize(("args", "message"), [
    (("collect", "--demos", "99999999999999999999"), "'--demos'"),
    (("train", "--variant", "joint", "--threads", "99999999999"), "'--threads'"),
    (("train", "--variant", "joint", "--train-eps", "nan"), "training eps must be in (0, 0.5]"),
    (("train", "--variant", "joint", "--beta", "inf"), "TRADES beta must be in (0, 100]"),
    (("train", "--variant", "joint", "--attack-steps", "99999999999999999999"), "attack steps K must be an integer"),
    (("train-purifier", "--epochs", "99999999999", "--out", "p.safetensors"), "'--epochs'"),
    (("train-purifier", "--fidelity", "1e400", "--out", "p.safetensors"), "'--fidelity'"),
])
def test_training_and_collection_refuse_a_number_the_machine_cannot_honour(tmp_path: Path, args: tuple,
                                                                           message: str) -> None:
    assert_one_line_error(run_cli(*args, "--cache", str(tmp_path / "cache"), cwd=tmp_path), message)
    assert sorted(os.listdir(tmp_path)) == []
