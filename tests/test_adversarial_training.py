"""Adversarial fine-tuning through the public API and the CLI, on tiny real configs (ten reach demos)."""

import json
import signal
import subprocess
import sys

import pytest
import torch
from safetensors.torch import load_file

from badwam_bench.training.adversarial import RECIPES, Recipe, output_loss, perturb
from badwam_bench.sim.demos import demo_path, load_demos
from badwam_bench.models import CHECKPOINT_DIR, load_wam
from badwam_bench.training.state import load_state, state_path
from tests.conftest import assert_one_line_error, reach_demo_cache, run_cli, run_cli_killed_after

TINY = ("train", "--tasks", "reach-v3", "--threads", "1", "--batch-size", "64", "--lr", "3e-4")


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    return reach_demo_cache(tmp_path_factory)


@pytest.mark.parametrize("name", [r for r in RECIPES if r != "plain"])
def test_every_training_perturbation_stays_in_the_ball(name):
    wam = load_wam("joint")
    gen = torch.Generator().manual_seed(0)
    frames = torch.rand(6, 2, 3, 64, 64, generator=gen)
    frames[:2] = frames[:2].round()  # pixels at 0 and 1, where the [0, 1] clip binds
    proprio, tasks = torch.zeros(6, 4), wam.task_ids("reach-v3", 6)
    outputs = lambda x: wam.forward_all(x, proprio, tasks)  # noqa: E731
    clean = outputs(frames)
    actions, future = clean["actions"].detach() + 0.1, clean["future"].detach()
    recipe = Recipe(name, eps=0.02, steps=3)
    adv = perturb(recipe, outputs, frames, actions, future, gen)
    delta = adv - frames
    assert delta.abs().max() <= 0.02 + 1e-6 and adv.min() >= 0 and adv.max() <= 1
    assert delta.abs().max() > 0.019
    if name in ("fgsm-rs", "pgd"):
        assert output_loss(outputs(adv), actions, future) > output_loss(clean, actions, future)


def test_adversarial_fine_tune_changes_weights_and_records_its_recipe(demos, tmp_path):
    out = tmp_path / "robust.safetensors"
    init = CHECKPOINT_DIR / "action-only.safetensors"
    proc = run_cli(*TINY, "--variant", "action-only", "--epochs", "1", "--init", str(init), "--recipe", "pgd",
                   "--attack-steps", "2", "--train-eps", "0.02", "--cache", str(demos), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    card = json.loads(out.with_suffix(".json").read_text())
    assert card["recipe"] == {"name": "pgd", "eps": 0.02, "steps": 2}
    assert card["kept_epoch"] == 1 and card["epochs_completed"] == 1
    epoch = card["history"][0]
    assert epoch["heldout_pgd_action_mse"] > epoch["heldout_clean_action_mse"]
    assert card["samples_per_epoch"] < card["samples"]  # the held-out demos are not trained on
    before, after = load_file(str(init)), load_file(str(out))
    changed = [k for k in before if not torch.equal(before[k], after[k])]
    assert "encoder.conv.0.weight" in changed and "action_head.0.weight" in changed


def test_resume_after_a_stop_gives_the_weights_of_an_unstopped_run(demos, tmp_path):
    args = (*TINY, "--variant", "action-only", "--epochs", "2", "--init", str(CHECKPOINT_DIR / "action-only.safetensors"),
            "--recipe", "fgsm-rs", "--cache", str(demos))
    whole = tmp_path / "whole.safetensors"
    assert run_cli(*args, "--out", str(whole)).returncode == 0

    stopped = tmp_path / "stopped.safetensors"
    killed = run_cli_killed_after("badwam_bench.training.train:save_state", 1, *args, "--out", str(stopped))
    assert killed.returncode == -signal.SIGKILL  # right after the first epoch's state was saved
    assert load_state(state_path(stopped))["meta"]["epochs_done"] == 1

    proc = run_cli(*args, "--out", str(stopped), "--resume")
    assert proc.returncode == 0, proc.stderr
    assert "resuming" in proc.stdout
    a, b = load_file(str(whole)), load_file(str(stopped))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert load_file(str(state_path(whole)))["model/encoder.conv.0.weight"].dtype == torch.float32

    other = run_cli(*args[:-2], "--train-eps", "0.05", "--cache", str(demos), "--out", str(stopped), "--resume")
    assert_one_line_error(other, "cannot resume", "recipe")


@pytest.mark.parametrize("option, message", [
    (("--recipe", "madry"), "unknown training recipe 'madry'; valid: plain, noise, fgsm-rs, pgd, trades"),
    (("--recipe", "pgd", "--train-eps", "0.7"), "training eps must be in (0, 0.5]"),
    (("--recipe", "noise", "--train-eps", "nan"), "training eps must be in (0, 0.5]"),
    (("--recipe", "pgd", "--attack-steps", "0"), "attack steps K must be an integer in 1..100, got 0"),
    (("--recipe", "trades", "--beta", "-1"), "TRADES beta must be in (0, 100], got -1.0"),
    (("--threads", "2147483648"), "'--threads': 2147483648 is not in the range 1<=x<=1024"),
    (("--lr", "inf"), "'--lr': 'inf' is not a finite number > 0"),
])
def test_bad_training_options_are_refused_in_one_line(tmp_path, option, message):
    out = tmp_path / "never.safetensors"
    proc = run_cli("train", "--variant", "joint", "--tasks", "reach-v3", *option, "--cache", str(tmp_path), "--out", str(out))
    assert_one_line_error(proc, message)
    assert not out.exists()


def test_attacked_rollouts_labelled_by_the_expert_join_the_training_set(demos, tmp_path):
    extra = tmp_path / "dagger"
    proc = run_cli("collect", "--attacked-model", "joint", "--attack", "random", "--tasks", "reach-v3", "--demos", "2",
                   "--cache", str(extra))
    assert proc.returncode == 0, proc.stderr
    assert "2 attacked rollouts" in proc.stdout
    rollouts = load_demos(demo_path(extra, "reach-v3"))
    assert len(rollouts) == 2 and all(len(r.actions) == len(r.proprio) and len(r.frames) == -(-len(r.actions) // 2)
                                      for r in rollouts)
    out = tmp_path / "tuned.safetensors"
    args = (*TINY, "--variant", "action-only", "--epochs", "1", "--init", str(CHECKPOINT_DIR / "action-only.safetensors"),
            "--cache", str(demos), "--out", str(out))
    assert run_cli(*args).returncode == 0
    alone = json.loads(out.with_suffix(".json").read_text())["samples"]
    proc = run_cli(*args, "--extra-demos", str(extra))
    assert proc.returncode == 0, proc.stderr
    card = json.loads(out.with_suffix(".json").read_text())
    assert card["samples"] == alone + sum(len(r.frames) for r in rollouts)
    assert card["extra_demos"] == str(extra)
    bad = run_cli("collect", "--attacked-model", "joint", "--attack", "fgsm", "--cache", str(extra))
    assert_one_line_error(bad, "unknown attack 'fgsm'")


def test_training_cost_benchmark_prints_every_recipe_as_a_ratio_to_plain(demos):
    import os
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    proc = subprocess.run([sys.executable, str(root / "benchmarks" / "training_cost.py"), "--variant", "action-only",
                           "--tasks", "reach-v3", "--batches", "1", "--batch-size", "8", "--threads", "1"],
                          capture_output=True, text=True, env={**os.environ, "BADWAM_CACHE": str(demos)}, timeout=600)
    assert proc.returncode == 0, proc.stderr
    lines = {line.split()[0]: line for line in proc.stdout.splitlines()[1:]}
    assert set(lines) == set(RECIPES) and "1.00x plain" in lines["plain"]
