"""``new-defense`` / ``new-detector`` / ``new-attack``: the scaffolded package installs and passes its own test right away."""

import os
import subprocess
import sys

import pytest

from tests.conftest import assert_one_line_error, run_cli
from tests.test_plugins import install


@pytest.mark.parametrize("kind,name,cls,tests", [("defense", "edge-guard", "EdgeGuardDefense", 3),
                                                 ("detector", "chunk-size", "ChunkSizeDetector", 3),
                                                 ("attack", "corner-search", "CornerSearchAttack", 5)])
def test_scaffolded_plugin_passes_its_own_test(tmp_path, kind, name, cls, tests):
    made = run_cli(f"new-{kind}", name, "--out", str(tmp_path))
    assert made.returncode == 0, made.stderr
    package = tmp_path / f"badwam-{name}"
    module = "badwam_" + name.replace("-", "_")
    assert f'{name} = "{module}:{cls}"' in (package / "pyproject.toml").read_text()
    env = install(package, tmp_path)
    listing = run_cli("list", env=env)
    assert f"{module}:{cls} [badwam-{name} 0.1.0]" in listing.stdout
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(package / "tests")],
                          capture_output=True, text=True, cwd=tmp_path, env={**os.environ, **env}, timeout=900)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert f"{tests} passed" in proc.stdout


@pytest.mark.parametrize("args,message", [
    (["new-defense", "Bad_Name"], "plugin name 'Bad_Name' must be lower-case letters and digits"),
    (["new-defense", "blur"], "a defense named 'blur' is already registered"),
    (["new-detector", "sync"], "a detector named 'sync' is already registered"),
    (["new-attack", "square"], "an attack named 'square' is already registered"),
    (["new-defense", "sync"], "a detector named 'sync' is already registered"),  # names are unique across kinds
    (["new-defense", "joint"], "a model named 'joint' is already registered"),
    (["new-detector", "all"], "plugin name 'all' is a keyword of the options that pick plugins"),
    (["new-attack", "none"], "plugin name 'none' is a keyword"),
    (["new-defense", "fine", "--out", "/proc/forbidden"], "--out /proc/forbidden: cannot create it"),
])
def test_scaffold_refuses_bad_names_and_paths(args, message):
    assert_one_line_error(run_cli(*args), message)


def test_scaffold_never_overwrites_a_folder(tmp_path):
    (tmp_path / "badwam-taken").mkdir()
    assert_one_line_error(run_cli("new-defense", "taken", "--out", str(tmp_path)), "badwam-taken already exists")
    assert list((tmp_path / "badwam-taken").iterdir()) == []
