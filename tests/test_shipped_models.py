"""The shipped WAMs: small safetensors files with model cards, runnable through the CLI."""

import re

from badwam_bench import load_wam, run_episode
from badwam_bench import registry
from badwam_bench.models import CHECKPOINT_DIR, ROBUST, VARIANTS, model_card
from tests.conftest import assert_one_line_error, run_cli


def test_every_variant_ships_small_with_a_card():
    for variant in VARIANTS:
        path = CHECKPOINT_DIR / f"{variant}.safetensors"
        assert path.stat().st_size <= 10 * 2**20
        card = model_card(variant)
        assert card["variant"] == variant and card["epochs"] >= 1 and card["git_commit"]
        assert set(card["clean_success"]["per_task"]) == set(card["tasks"])
        wam = load_wam(variant)
        assert wam.variant == variant and wam.exposes_future == (variant != "action-only")


def test_robust_wams_load_by_name_through_the_entry_points_with_their_recipe():
    for name in ROBUST:
        assert registry.available("model")[name].startswith("badwam_bench.models:")
        assert (CHECKPOINT_DIR / f"{name}.safetensors").stat().st_size <= 10 * 2**20
        card = model_card(name)
        wam = load_wam(name)
        assert wam.variant == card["variant"] and name.startswith(f"{wam.variant}-")
        assert card["recipe"]["name"] == ("noise" if name.endswith("-noise") else "fgsm-rs")
        eps = re.search(r"-eps([0-9.]*[0-9])", name)
        trained = float(eps.group(1)) if eps else 0.03  # the name says a non-default training eps
        assert card["recipe"]["eps"] == trained
        init = card["initialized_from"]  # None: trained from random weights, which the name says with -scratch
        assert (init is None) == name.endswith("-scratch") and (init is None or init["variant"] == wam.variant)
        assert set(card["clean_success"]["per_task"]) == set(card["tasks"])


def test_shipped_joint_solves_a_push_episode():
    result = run_episode(load_wam("joint"), "push-v3", seed=0)
    assert result.success and result.steps < 200


def test_run_prints_success_table(tmp_path):
    proc = run_cli("run", "--model", "idm,action-only", "--attack", "none", "--tasks", "reach-v3,button-press-topdown-v3",
                   "--episodes", "2", "--workers", "2", "--db", str(tmp_path / "r.sqlite"))
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert "| task | idm none | action-only none |" in lines
    mean = next(line for line in lines if line.startswith("| mean |"))
    assert len(re.findall(r"\d+\.\d% \[\d+\.\d, \d+\.\d\]", mean)) == 2


def test_run_rejects_bad_input(tmp_path):
    db = ("--db", str(tmp_path / "r.sqlite"))
    assert_one_line_error(run_cli("run", "--model", "gpt", *db), "unknown model 'gpt'", "joint")
    assert_one_line_error(run_cli("run", "--tasks", "reach", *db), "unknown task 'reach'", "mt10")
    assert_one_line_error(run_cli("run", "--episodes", "0", *db), "'--episodes': 0 is not in the range 1<=")
    assert_one_line_error(run_cli("run", "--workers", "0", *db), "--workers", "0 is not in the range 1<=")
    assert not (tmp_path / "r.sqlite").exists()
