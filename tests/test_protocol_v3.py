"""Protocol v3: a plugin's distribution, version and identity() key its results, and `check` runs before any episode."""

import re
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import assert_one_line_error, run_cli

ROOT = Path(__file__).resolve().parents[1]
RUN = ("run", "--defense", "versioned", "--attack", "none", "--tasks", "reach-v3", "--episodes", "1", "--detectors", "none")


def _install(source: Path, site: Path) -> None:
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation", "--upgrade",
                    "--target", str(site), str(source)], check=True, capture_output=True)


def _counts(proc: subprocess.CompletedProcess) -> tuple[int, int]:
    """(episodes run, episodes already in the store) from a run's summary line."""
    assert proc.returncode == 0, proc.stderr
    found = re.search(r"(\d+) episodes run, (\d+) already in", proc.stderr)
    assert found, proc.stderr
    return int(found[1]), int(found[2])


@pytest.fixture(scope="module")
def versioned(tmp_path_factory):
    """The versioned defense installed into a private site folder: (its source copy, the site, the env)."""
    root = tmp_path_factory.mktemp("versioned")
    source = root / "src"
    shutil.copytree(ROOT / "tests" / "plugins" / "versioned", source)
    site = root / "site"
    _install(source, site)
    return source, site, {"PYTHONPATH": str(site)}


def test_a_new_version_or_identity_of_a_plugin_runs_its_episodes_again(tmp_path, versioned):
    source, site, env = versioned
    db = ("--db", str(tmp_path / "r.sqlite"))
    # the unchanged defense reuses its episodes (the defended clean run; the undefended one is badwam-bench's own)
    assert _counts(run_cli(*RUN, *db, env=env)) == (2, 0)
    assert _counts(run_cli(*RUN, *db, env=env)) == (0, 2)
    # an edited identity() (here: the weights file it hashes) is a new key, so the defended episode runs again
    (site / "badwam_versioned" / "weights.txt").write_text("weights-b\n")
    assert _counts(run_cli(*RUN, *db, env=env)) == (1, 1)
    # a new distribution version of the same code is a new key too
    pyproject = source / "pyproject.toml"
    pyproject.write_text(pyproject.read_text().replace('version = "0.1.0"', 'version = "0.2.0"'))
    (source / "badwam_versioned" / "weights.txt").write_text("weights-b\n")
    shutil.rmtree(site)  # an upgrade: pip --target would keep the old version's metadata beside the new
    _install(source, site)
    assert _counts(run_cli(*RUN, *db, env=env)) == (1, 1)
    keys = [row[0] for row in sqlite3.connect(tmp_path / "r.sqlite").execute(
        "SELECT json FROM configs WHERE json LIKE '%versioned%'")]
    assert sorted(re.search(r'"defense_plugin": "([^"]+)"', k)[1] for k in keys) == [
        "badwam-versioned==0.1.0@r0+weights-a", "badwam-versioned==0.1.0@r0+weights-b", "badwam-versioned==0.2.0@r0+weights-b"]


@pytest.fixture(scope="module")
def bad_plugins(tmp_path_factory):
    site = tmp_path_factory.mktemp("bad") / "site"
    source = site.parent / "src"
    shutil.copytree(ROOT / "tests" / "plugins" / "bad_plugins", source)
    _install(source, site)
    return {"PYTHONPATH": str(site)}


SUBMIT = ("submit", "--kind", "defense", "--run", "--smoke")
RUN_ONE = ("run", "--attack", "none", "--tasks", "reach-v3", "--episodes", "1")


@pytest.mark.parametrize(("command", "needles"), [
    ((*SUBMIT, "--name", "Bad_Name"), ("defense plugin 'Bad_Name' breaks the name rule", "lower-case words joined by '-'")),
    ((*SUBMIT, "--name", "tuple-params"), ("defense plugin 'tuple-params' breaks the params rule", "(3, 5)", "[3, 5]")),
    ((*RUN_ONE, "--defense", "tuple-params"), ("defense plugin 'tuple-params' breaks the params rule",)),
    ((*RUN_ONE, "--defense", "bad-backward"), ("defense plugin 'bad-backward' breaks the backward rule",
                                              "expected a float array of the frames' shape [2, 3, 64, 64]")),
], ids=["name", "tuple-submit", "tuple-run", "backward"])
def test_a_plugin_that_breaks_a_rule_is_refused_before_any_episode(tmp_path, bad_plugins, command, needles):
    db, out = tmp_path / "r.sqlite", tmp_path / "s.json"
    extra = ("--out", str(out)) if command[0] == "submit" else ()
    assert_one_line_error(run_cli(*command, *extra, "--db", str(db), env=bad_plugins), *needles)
    assert not db.exists() and not out.exists()  # nothing ran, nothing was written


def test_check_names_the_rule_and_passes_a_good_plugin(bad_plugins):
    assert_one_line_error(run_cli("check", "bad-backward", env=bad_plugins), "breaks the backward rule")
    good = run_cli("check", "blur", env=bad_plugins)
    assert good.returncode == 0 and "defense 'blur' passes: name, params, identity, transform, backward" in good.stdout


def test_check_passes_every_built_in_plugin():
    from badwam_bench import registry
    from badwam_bench.running.plugin_check import check

    for kind in ("defense", "detector", "model", "attack"):
        for name in registry.available(kind):
            if registry.is_builtin(kind, name) and name != "universal":  # universal needs a fitted delta file
                assert check(name, kind)[0] == "name"


@pytest.mark.parametrize("command", ["run", "submit", "replay", "collect", "check"])
def test_every_command_that_runs_plugins_takes_the_same_plugin_timeout(command):
    proc = run_cli(command, "--help")
    assert proc.returncode == 0 and "--plugin-timeout" in proc.stdout and "BADWAM_PLUGIN_TIMEOUT" in proc.stdout


def test_a_plugin_timeout_past_a_day_is_one_line_not_an_overflow(tmp_path):
    proc = run_cli("submit", "--name", "blur", "--smoke", "--run", "--db", str(tmp_path / "r.sqlite"),
                   "--plugin-timeout", "1e10")
    assert_one_line_error(proc, "--plugin-timeout", "1e10", "86400")
    proc = run_cli("check", "blur", env={"BADWAM_PLUGIN_TIMEOUT": "1e10"})
    assert_one_line_error(proc, "BADWAM_PLUGIN_TIMEOUT", "86400")
    assert not (tmp_path / "r.sqlite").exists()
