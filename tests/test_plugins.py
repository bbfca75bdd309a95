"""Defenses and detectors as third-party plugins: really installed packages, discovered through entry points."""

import os
import re
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest

from badwam_bench.results.store import Store
from tests.conftest import assert_one_line_error, run_cli

ROOT = Path(__file__).resolve().parents[1]


def install(package: Path, tmp_path: Path) -> dict:
    """pip-install ``package`` into a private site folder; the returned env makes it visible to the CLI."""
    source = tmp_path / "src" / package.name
    shutil.copytree(package, source)
    site = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                    "--target", str(site), str(source)], check=True, capture_output=True)
    return {"PYTHONPATH": str(site)}


def install_renamed(package: Path, tmp_path: Path, entry: str) -> dict:
    """``install`` a copy of ``package`` whose distribution and entry point get a ``-private`` suffix: a name no user
    has installed, even one who installed the example itself, so its absence outside the returned env is testable."""
    copy = tmp_path / f"{package.name}-private"
    shutil.copytree(package, copy, ignore=shutil.ignore_patterns("build", "*.egg-info"))
    pyproject = copy / "pyproject.toml"
    text = re.sub(r'^name = "([^"]+)"', r'name = "\1-private"', pyproject.read_text(), count=1, flags=re.M)
    pyproject.write_text(re.sub(rf'^{re.escape(entry)} = "', f'{entry}-private = "', text, count=1, flags=re.M))
    return install(copy, tmp_path)


@pytest.fixture(scope="module")
def bad_plugins(tmp_path_factory):
    """The misbehaving plugins, installed once for this file's tests."""
    return install(ROOT / "tests" / "plugins" / "bad_plugins", tmp_path_factory.mktemp("bad"))


def test_example_plugin_is_listed_and_runs_through_the_cli(tmp_path):
    env = install(ROOT / "examples" / "median-defense", tmp_path)
    listing = run_cli("list", env=env)
    assert listing.returncode == 0, listing.stderr
    assert "badwam_median:MedianDefense [badwam-median-defense 0.1.0]" in listing.stdout
    assert "badwam_bench.defenses.jpeg:JpegNoiseDefense [badwam-bench" in listing.stdout
    db = tmp_path / "r.sqlite"
    proc = run_cli("run", "--defense", "median", "--defense-param", "size=5", "--tasks", "push-v3", "--episodes", "1",
                   "--max-steps", "64", "--attack", "none,spsa", "--budget", "2", "--detectors", "aug-consistency",
                   "--db", str(db), env=env)
    assert proc.returncode == 0, proc.stderr
    assert "joint +median (size=5) spsa" in proc.stdout and "joint spsa" in proc.stdout
    assert "| joint | median (size=5) | spsa (budget=2) | non-adaptive | aug-consistency |" in proc.stdout
    conn = sqlite3.connect(db)
    defended = conn.execute("SELECT count(*) FROM configs WHERE json LIKE '%\"defense\": \"median\"%'").fetchone()[0]
    scored = conn.execute("SELECT count(DISTINCT config) FROM detector_scores").fetchone()[0]
    assert (defended, scored) == (2, 4)


def test_a_plugin_is_visible_only_where_it_is_installed(tmp_path):
    env = install_renamed(ROOT / "examples" / "median-defense", tmp_path, "median")
    assert "badwam_median:MedianDefense [badwam-median-defense-private 0.1.0]" in run_cli("list", env=env).stdout
    missing = run_cli("run", "--defense", "median-private", "--tasks", "push-v3", "--db", str(tmp_path / "x.sqlite"))
    assert_one_line_error(missing, "unknown defense 'median-private'", "jpeg (badwam-bench")
    assert not (tmp_path / "x.sqlite").exists()


@pytest.mark.parametrize(("option", "name", "message"), [
    ("--defense", "raises", "defense plugin 'raises' raised RuntimeError: out of film"),
    ("--defense", "wrong-shape", "defense plugin 'wrong-shape' returned ndarray float32 [2, 3, 32, 64]; expected float32 array of shape [1, 2, 3, 64, 64]"),
    ("--defense", "wrong-dtype", "defense plugin 'wrong-dtype' returned ndarray float64"),
    ("--defense", "wrong-args", "defense plugin 'wrong-args' raised TypeError"),
    ("--defense", "broken-import", "defense plugin 'broken-import' (badwam_bad_plugins.missing_module:Nothing) failed to import"),
    ("--detectors", "bad-scores", "detector plugin 'bad-scores' returned ndarray float64 [2, 2]; expected a float array of shape [2]"),
    ("--model", "short-chunk", "model 'short-chunk' predict returned actions Tensor [1, 7, 4]; expected a float tensor of shape [1, 8, 4]"),
    ("--model", "raising-model", "model plugin 'raising-model' failed to load: RuntimeError: weights not downloaded"),
    ("--defense", "params-raise", "defense plugin 'params-raise' params() raised KeyError: 'no such setting'"),
    ("--defense", "not-a-class", "defense plugin 'not-a-class' (os:sep) is str '/', not a subclass of badwam_bench.defense.Defense"),
    ("--attack", "attack-raises", "attack 'attack-raises' raised RuntimeError: lost the plot"),
    ("--attack", "attack-none", "attack 'attack-none' returned NoneType; expected an AttackOutput"),
    ("--attack", "attack-oob", "attack 'attack-oob' left its eps-ball: l-inf 0.5 > eps 0.03"),
    ("--attack", "attack-ignores-region --attack-param region=patch:16@center", "attack 'attack-ignores-region' changed pixels outside its region"),
])
def test_misbehaving_plugin_is_one_line_and_writes_nothing(tmp_path, bad_plugins, option, name, message):
    env = bad_plugins
    db = tmp_path / "r.sqlite"
    watchers = () if option == "--detectors" else ("--detectors", "none")
    attack = () if option == "--attack" else ("--attack", "none")
    proc = run_cli("run", option, *name.split(), *watchers, "--tasks", "push-v3", "--episodes", "1", *attack,
                   "--db", str(db), env=env)
    assert_one_line_error(proc, message)
    assert not db.exists()


def test_a_run_stopped_past_its_plugin_deadline_and_continued_finishes(tmp_path):
    """Ctrl-Z and ``fg`` (or a scheduler's SIGSTOP and SIGCONT) inside an attack's replan: the time stopped is not the
    plugin's, so the run finishes instead of stopping as a hang."""
    from tests.conftest import killed_after

    preamble = killed_after("badwam_bench.attacks.square:SquareAttack._propose", 1, sig="SIGSTOP")
    command = [sys.executable, "-c", preamble + "from badwam_bench.cli import main; main()", "run", "--attack", "square",
               "--budget", "4", "--detectors", "none", "--tasks", "reach-v3", "--episodes", "1", "--max-steps", "16",
               "--workers", "1", "--plugin-timeout", "5", "--db", str(tmp_path / "r.sqlite")]
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None and _state(proc.pid) != "T":
        time.sleep(0.05)  # until the run has stopped itself inside the attack's first replan
    assert _state(proc.pid) == "T", "the run never stopped inside the attack"
    time.sleep(7)  # stopped past the 5 s deadline: what is under test, not a wait for readiness
    proc.send_signal(signal.SIGCONT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    assert "1 episodes run" in err


def _state(pid: int) -> str:
    """A process's state letter from /proc (T: stopped)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[0]
    except OSError:
        return ""


def test_a_hanging_plugin_stops_the_run_at_its_deadline_and_leaves_no_worker(tmp_path, bad_plugins):
    import uuid

    env = {**bad_plugins, "BADWAM_TEST_MARK": uuid.uuid4().hex}
    start = time.monotonic()
    proc = run_cli("run", "--defense", "hangs", "--attack", "none", "--detectors", "none", "--tasks", "reach-v3",
                   "--episodes", "2", "--batch-size", "1", "--workers", "2", "--plugin-timeout", "3",
                   "--db", str(tmp_path / "r.sqlite"), env=env, timeout=120)
    assert time.monotonic() - start < 90
    last = proc.stderr.strip().splitlines()[-1]  # after the progress bar of the episodes that finished
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert last.startswith("error: defense plugin 'hangs' transform ran past its 3 s deadline") and "--plugin-timeout" in last
    with Store(tmp_path / "r.sqlite", readonly=True) as store:  # the undefended episodes finished and are kept
        assert sorted(len(store.episodes(key)) for key in store.configs()) == [0, 2]
    assert _processes_marked(env["BADWAM_TEST_MARK"]) == []
    # Ctrl-C while both pool workers hang inside the plugin: the command exits 130 and takes its workers with it
    db = tmp_path / "ctrl-c.sqlite"
    command = [sys.executable, "-c", "from badwam_bench.cli.commands import main; main()", "run", "--defense", "hangs", "--attack",
               "none", "--detectors", "none", "--tasks", "reach-v3", "--episodes", "2", "--batch-size", "1",
               "--workers", "2", "--db", str(db)]
    hanging = tmp_path / "hanging"
    hanging.mkdir()
    proc = subprocess.Popen(command, env={**os.environ, **env, "BADWAM_TEST_HANGING": str(hanging)},
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(list(hanging.iterdir())) < 2 and proc.poll() is None:
        time.sleep(0.1)  # until both pool workers have entered the hanging transform (each touches a file there)
    assert len(list(hanging.iterdir())) == 2, "both workers never reached the hanging transform"
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "Traceback" not in err, err
    assert _processes_marked(env["BADWAM_TEST_MARK"]) == []


def _processes_marked(mark: str) -> list[str]:
    """Live processes whose environment holds ``mark`` (a command's workers inherit it)."""
    found = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/environ", "rb") as f:
                if mark.encode() in f.read():
                    found.append(pid)
        except OSError:
            pass
    return found


def test_a_leaking_plugin_is_reported_with_each_workers_peak_memory(tmp_path, bad_plugins):
    env = bad_plugins
    common = ("--attack", "none", "--detectors", "none", "--tasks", "reach-v3", "--episodes", "3", "--batch-size", "1",
              "--workers", "1", "--max-steps", "32")
    leaking = run_cli("run", "--defense", "leaks", *common, "--db", str(tmp_path / "a.sqlite"), env=env)
    assert leaking.returncode == 0, leaking.stderr
    assert "peak memory per worker process:" in leaking.stderr and "a plugin may be leaking memory" in leaking.stderr
    honest = run_cli("run", "--defense", "blur", *common, "--db", str(tmp_path / "b.sqlite"), env=env)
    assert "peak memory per worker process:" in honest.stderr and "may be leaking memory" not in honest.stderr


def test_a_broken_plugin_is_listed_as_such_and_the_rest_still_are(bad_plugins):
    env = bad_plugins
    listing = run_cli("list", env=env)
    assert listing.returncode == 0, listing.stderr
    assert "(unavailable: defense plugin 'not-a-class' (os:sep) is str '/', not a subclass" in listing.stdout
    assert "attack-raises" in listing.stdout and "badwam_bench.defenses.blur:BlurDefense" in listing.stdout


def test_two_plugins_with_one_name_are_reported(tmp_path):
    env = install(ROOT / "tests" / "plugins" / "shadow_blur", tmp_path)
    proc = run_cli("list", env=env)
    assert_one_line_error(proc, "two defenses are named 'blur'", "badwam_bench.defenses.blur:BlurDefense", "badwam_shadow_blur:Blur")
