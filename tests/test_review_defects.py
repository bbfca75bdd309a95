"""The defects an outside review found, each through the public API or the CLI."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from badwam_bench import registry
from badwam_bench.defense import defend
from badwam_bench.errors import BadInputError
from badwam_bench.leaderboard.validation import first_problem
from badwam_bench.models import CHECKPOINT_DIR, load_wam
from tests import synthetic as syn
from tests.conftest import assert_one_line_error, run_cli
from tests.test_plugins import install

ROOT = Path(__file__).resolve().parents[1]


def test_the_readme_python_example_runs_as_printed(tmp_path: Path) -> None:
    readme = (ROOT / "README.md").read_text()
    (snippet,) = re.findall(r"```python\n(import badwam_bench as bb\n.*?)```", readme, re.S)
    proc = subprocess.run([sys.executable, "-c", snippet], capture_output=True, text=True, cwd=tmp_path, timeout=600)
    assert proc.returncode == 0, proc.stderr


def test_a_corrupt_model_card_is_an_error_not_a_missing_card(tmp_path: Path) -> None:
    shutil.copy(CHECKPOINT_DIR / "joint.safetensors", tmp_path / "joint.safetensors")
    (tmp_path / "joint.json").write_text('{"tasks": ["reach-v3"')
    proc = run_cli("run", "--model", str(tmp_path / "joint.safetensors"), "--tasks", "push-v3", "--episodes", "1",
                   "--attack", "none", "--detectors", "none", "--db", str(tmp_path / "r.sqlite"))
    assert_one_line_error(proc, f"model card {tmp_path / 'joint.json'} is unreadable", "JSONDecodeError")
    assert not (tmp_path / "r.sqlite").exists()


def test_a_randomized_defense_through_the_api_asks_for_its_generator() -> None:
    defended = defend(load_wam("joint"), registry.create("defense", "jpeg"))
    frames, proprio = torch.full((1, 2, 3, 64, 64), 0.5), torch.zeros(1, 4)
    with pytest.raises(BadInputError, match="draws random views: bind one generator per episode"):
        defended.predict(frames, proprio, ["reach-v3"])
    defended.bind([np.random.default_rng(7)])
    first, _ = defended.predict(frames, proprio, ["reach-v3"])
    defended.bind([np.random.default_rng(7)])
    again, _ = defended.predict(frames, proprio, ["reach-v3"])
    assert torch.equal(first, again)
    blur = defend(load_wam("joint"), registry.create("defense", "blur"))  # deterministic: nothing to bind
    assert blur.predict(frames, proprio, ["reach-v3"])[0].shape == (1, 8, 4)


def test_new_defense_creates_a_missing_out_folder(tmp_path: Path) -> None:
    out = tmp_path / "not" / "yet"
    proc = run_cli("new-defense", "sharpen", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert (out / "badwam-sharpen" / "pyproject.toml").is_file()


def test_badwam_debug_keeps_a_plugins_traceback(tmp_path: Path) -> None:
    env = install(ROOT / "tests" / "plugins" / "bad_plugins", tmp_path)
    args = ("run", "--defense", "raises", "--detectors", "none", "--tasks", "push-v3", "--episodes", "1", "--attack",
            "none", "--db", str(tmp_path / "r.sqlite"))
    plain = run_cli(*args, env=env)
    assert_one_line_error(plain, "defense plugin 'raises' raised RuntimeError: out of film")
    debug = run_cli(*args, env={**env, "BADWAM_DEBUG": "1"})
    assert debug.returncode == 2
    assert "Traceback" in debug.stderr and "RuntimeError: out of film" in debug.stderr
    assert "badwam_bad_plugins" in debug.stderr  # the plugin's own frame
    assert debug.stderr.rstrip().splitlines()[-1].startswith("error: defense plugin 'raises' breaks the transform rule")


def test_an_in_process_run_leaves_the_callers_warnings_and_threads() -> None:
    import badwam_bench as bb

    torch.set_num_threads(2)
    filters = list(warnings.filters)
    (result,) = bb.evaluate("joint", "reach-v3", episodes=1, workers=1, progress=False)
    assert result.task == "reach-v3"
    assert torch.get_num_threads() == 2 and warnings.filters == filters


def test_the_command_line_called_from_python_leaves_the_callers_processes(capsys, monkeypatch) -> None:
    """``main()`` ends the processes its plugins started, never ones its caller had already started."""
    from tests.conftest import run_main

    mine = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(120)"])
    try:
        code, _ = run_main(["list"], capsys, monkeypatch)
        assert code == 0
        with pytest.raises(subprocess.TimeoutExpired):  # a SIGKILL would end it within the second
            mine.wait(timeout=1)
    finally:
        mine.kill()
        mine.wait()


def test_a_detector_entry_without_replan_level_records_is_refused_not_crashed() -> None:
    sub = syn.detector("episode-only", lambda m, c: 0.5)
    data = sub.data
    data["results"] = [r for r in data["results"] if not (r["metric"] == "detection" and r["evade"]
                                                           and r["level"] == "replan")]
    assert "replan-level detection" in first_problem(data)


def test_the_wheel_has_no_generic_top_level_packages(tmp_path: Path) -> None:
    source = tmp_path / "src"
    source.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, source / name)
    for name in ("badwam_bench", "defenses", "detectors"):
        shutil.copytree(ROOT / name, source / name, ignore=shutil.ignore_patterns("__pycache__"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation", "-w",
                    str(tmp_path / "dist"), str(source)], check=True, capture_output=True, timeout=600)
    import zipfile

    (wheel,) = (tmp_path / "dist").glob("badwam_bench-*.whl")
    tops = {name.split("/")[0] for name in zipfile.ZipFile(wheel).namelist()}
    assert not tops & {"defenses", "detectors"}
    names = zipfile.ZipFile(wheel).namelist()
    assert "badwam_bench/defenses/jpeg.py" in names and "badwam_bench/detectors/sync.py" in names


def _import_graph() -> dict[str, set[str]]:
    """Module -> the package modules it imports anywhere (top level or inside a function)."""
    import ast

    modules = {}
    for path in [*(ROOT / "badwam_bench").rglob("*.py"), *(ROOT / "defenses").glob("*.py"), *(ROOT / "detectors").glob("*.py")]:
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        parts = ["badwam_bench", *parts] if parts[0] in ("defenses", "detectors") else parts
        modules[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for module, path in modules.items():
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([node.module, *(f"{node.module}.{a.name}" for a in node.names)]
                     if isinstance(node, ast.ImportFrom) and node.module else
                     [a.name for a in node.names] if isinstance(node, ast.Import) else [])
            graph[module] |= {n for n in names if n in modules and n != module and not module.startswith(n + ".")}
    return graph


def test_there_is_no_import_circle() -> None:
    graph = _import_graph()
    assert "badwam_bench.leaderboard.records" in graph["badwam_bench.leaderboard.validation"]

    def reaches(start: str, goal: str) -> bool:
        seen, todo = set(), [start]
        while todo:
            node = todo.pop()
            if node == goal:
                return True
            if node not in seen:
                seen.add(node)
                todo += graph[node]
        return False

    circles = sorted((a, b) for a in graph for b in graph[a] if reaches(b, a))
    assert not circles, circles


def test_the_shipped_attacks_use_only_the_public_attack_api() -> None:
    import ast

    import badwam_bench.attacks as public

    for name in ("spsa", "square", "gradient", "evasion"):
        tree = ast.parse((ROOT / "badwam_bench" / "attacks" / f"{name}.py").read_text())
        used = {a.name for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)
                and node.module == "badwam_bench.attacks.base" for a in node.names}
        assert used <= set(public.__all__), f"attacks/{name}.py uses {sorted(used - set(public.__all__))} from base"
