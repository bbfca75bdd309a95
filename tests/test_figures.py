"""``figures`` and ``replay`` from a tiny real store: valid files with the expected panels, records equal to the store's."""

from __future__ import annotations

import re
import struct
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2
import pytest

from badwam_bench.running.replay import replay
from badwam_bench.running.configs import RunConfig
from badwam_bench.results.store import Store
from tests.conftest import assert_one_line_error, run_cli

ONE = ("--tasks", "reach-v3", "--episodes", "1", "--max-steps", "64")
"""Short episodes (``run --max-steps``): every figure needs only some attacked replans, not a full failed episode."""


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """joint and action-only: clean, square at two eps and two budgets, img-pres at lambda 0 and 1 (its default); every
    detector scores them (roc: 4 on joint, aug-consistency and robust-reference on action-only)."""
    db = tmp_path_factory.mktemp("figures") / "r.sqlite"
    for args in (("--model", "joint,action-only", "--attack", "none,square", "--eps", "0.03,0.06"),
                 ("--model", "joint", "--attack", "square", "--budget", "4"),
                 ("--model", "joint", "--attack", "img-pres", "--lambda", "0,1")):
        proc = run_cli("run", *args, *ONE, "--db", str(db))
        assert proc.returncode == 0, proc.stderr
    return db


def _panels(svg: Path) -> int:
    """Axes drawn in a matplotlib SVG (each is a group with id axes_N); colorbars count too."""
    root = ET.parse(svg).getroot()
    return sum(1 for g in root.iter("{http://www.w3.org/2000/svg}g") if re.fullmatch(r"axes_\d+", g.get("id", "")))


def _png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", data[16:24])


def test_figures_from_a_store(store: Path, tmp_path: Path) -> None:
    out = tmp_path / "figs"
    proc = run_cli("figures", "--db", str(store), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    expected = {"success_vs_eps": 2, "success_vs_budget": 1, "action_shift": 4, "failure_profile": 2, "roc": 6,
                "task_heat_map": 2, "lambda_tradeoff": 1}
    assert f"wrote {len(expected)} figures" in proc.stdout
    assert "skipped robustness_tradeoff" in proc.stdout + proc.stderr  # no adversarially trained model in this store
    assert "skipped success_vs_steps" in proc.stdout + proc.stderr  # no white-box attack at two step counts
    for name, panels in expected.items():
        width, height = _png_size(out / f"{name}.png")
        assert width > 200 and height > 150
        assert _panels(out / f"{name}.svg") == panels, name
    again = tmp_path / "again"
    assert run_cli("figures", "--db", str(store), "--out", str(again)).returncode == 0
    assert (again / "roc.svg").read_bytes() == (out / "roc.svg").read_bytes()  # deterministic


def test_a_figure_without_data_is_skipped_with_the_run_that_makes_it(tmp_path: Path) -> None:
    db = tmp_path / "clean.sqlite"
    assert run_cli("run", "--model", "joint", "--attack", "none", *ONE, "--detectors", "none", "--db", str(db)).returncode == 0
    proc = run_cli("figures", "--db", str(db), "--out", str(tmp_path / "figs"))
    assert proc.returncode == 0, proc.stderr
    notes = proc.stderr.splitlines()
    assert "skipped lambda_tradeoff: the store has no data for it; `badwam-bench run --attack img-pres --lambda 0,0.3,1,3` " \
           "would produce it" in notes
    assert any(n.startswith("skipped roc:") for n in notes) and "wrote 0 figures" in proc.stdout


def test_replay_writes_one_frame_per_replan_and_the_stores_records(store: Path, tmp_path: Path) -> None:
    video = tmp_path / "episode.mp4"
    proc = run_cli("replay", "--model", "joint", "--attack", "square", "--budget", "4", "--task", "reach-v3", "--seed", "0",
                   "--max-steps", "64", "--out", str(video), "--db", str(store))
    assert proc.returncode == 0, proc.stderr
    with Store(store, readonly=True) as s:
        key, config = next((k, c) for k, c in s.configs().items()
                           if c["model"] == "joint" and c["attack"] == "square" and c["attack_params"]["budget"] == 4)
        stored = list(s.replans(key))
        (episode,) = s.episodes(key)
    capture = cv2.VideoCapture(str(video))
    assert int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == len(stored) == episode["replans"]
    assert f"wrote {video}: {len(stored)} frames" in proc.stdout and f"matches the episode stored in {store}" in proc.stderr
    run_config = RunConfig("joint", "square", tuple(sorted(config["attack_params"].items())),
                           detectors=("aug-consistency", "imagination-monitor", "sync"), max_steps=64)
    assert run_config.key() == key
    again = replay(run_config, "reach-v3", 0, tmp_path / "episode.gif", gif=True)
    assert again.result.success == bool(episode["success"]) and again.result.steps == episode["steps"]
    for mine, theirs in zip(again.result.replan_records, stored):
        for field in ("d_act", "d_img", "linf", "queries", "step"):
            assert mine[field] == pytest.approx(theirs[field], rel=1e-9, abs=1e-12), field
        assert mine["channel_shift"] == theirs["channel_shift"] and mine["horizon_shift"] == theirs["horizon_shift"]
    ok, animation = cv2.imreadanimation(str(again.path))
    assert ok and len(animation.frames) == len(stored)


@pytest.mark.parametrize("args,message", [
    (["--task", "no-such-task-v3", "--out", "x.mp4"], "no-such-task-v3"),
    (["--task", "reach-v3", "--out", "x.gif"], "--out must end in .mp4"),
    (["--task", "reach-v3", "--attack", "nope", "--out", "x.mp4"], "unknown attack 'nope'"),
])
def test_replay_refuses_bad_input_in_one_line(tmp_path: Path, args: list[str], message: str) -> None:
    proc = run_cli("replay", *args, cwd=tmp_path)
    assert_one_line_error(proc, message)
    assert not list(tmp_path.iterdir())


def test_robustness_tradeoff_reads_the_training_eps_from_the_model_cards(tmp_path: Path) -> None:
    import json
    import shutil

    from badwam_bench.models import CHECKPOINT_DIR, model_card

    models = []
    for eps in (0.01, 0.05):
        path = tmp_path / f"at-{eps}.safetensors"
        shutil.copy(CHECKPOINT_DIR / "idm-at.safetensors", path)
        card = {**model_card("idm-at"), "recipe": {"name": "fgsm-rs", "eps": eps}}
        path.with_suffix(".json").write_text(json.dumps(card))
        models.append(str(path))
    db, out = tmp_path / "r.sqlite", tmp_path / "figs"
    proc = run_cli("run", "--model", ",".join(models), "--attack", "none,apgd", "--tasks", "window-close-v3",
                   "--episodes", "1", "--detectors", "none", "--max-steps", "32", "--db", str(db))
    assert proc.returncode == 0, proc.stderr
    proc = run_cli("figures", "--db", str(db), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert _panels(out / "robustness_tradeoff.svg") == 1
    assert "idm, fgsm-rs fine-tunes" in (out / "robustness_tradeoff.svg").read_text()


def test_success_vs_steps_draws_cold_and_warm_white_box_curves_per_model(tmp_path: Path) -> None:
    db, out = tmp_path / "r.sqlite", tmp_path / "figs"
    proc = run_cli("run", "--model", "joint", "--attack", "none,apgd", "--attack-param", "steps=1,2",
                   "--attack-param", "warm=false,true", "--tasks", "window-close-v3", "--episodes", "1",
                   "--detectors", "none", "--max-steps", "32", "--db", str(db))
    assert proc.returncode == 0, proc.stderr
    proc = run_cli("figures", "--db", str(db), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    svg = (out / "success_vs_steps.svg").read_text()
    assert _panels(out / "success_vs_steps.svg") == 1
    assert all(label in svg for label in ("apgd (cold)", "apgd (warm)", "clean", "gradient steps per replan"))
