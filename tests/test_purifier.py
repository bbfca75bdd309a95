"""The purifier defense: trained through frozen WAMs on tiny real data, resumable, loaded safely, run in closed loop."""

import json
import signal

import pytest
import torch

from badwam_bench import registry
from badwam_bench.defense import defend
from badwam_bench.errors import BadInputError
from badwam_bench.models import load_wam
from badwam_bench.running.plugin_check import check_defense
from badwam_bench.running.runner import run_episodes
from badwam_bench.training.state import load_state, state_path
from badwam_bench.defenses.purifier import PurifierDefense
from tests.conftest import assert_one_line_error, reach_demo_cache, run_cli, run_cli_killed_after

TINY = ("train-purifier", "--tasks", "reach-v3", "--threads", "1", "--batch-size", "64", "--width", "8", "--depth", "2")


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    return reach_demo_cache(tmp_path_factory)


@pytest.fixture(scope="module")
def trained(demos, tmp_path_factory):
    out = tmp_path_factory.mktemp("purifier") / "p.safetensors"
    proc = run_cli(*TINY, "--epochs", "1", "--cache", str(demos), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    return out


def test_training_writes_weights_and_a_card_with_its_recipe(trained):
    card = json.loads(trained.with_suffix(".json").read_text())
    assert card["recipe"] == {"name": "fgsm-rs", "eps": 0.03} and card["models"] == ["joint", "idm"]
    assert card["kept_epoch"] == 1 and card["parameters"] == PurifierDefense(str(trained)).network.parameter_count()
    epoch = card["history"][0]
    assert epoch["heldout_pgd_action_mse"] > epoch["heldout_clean_action_mse"]
    assert card["command"].startswith("badwam-bench train-purifier --models joint,idm --tasks reach-v3 --epochs 1")


def test_the_purifier_runs_in_closed_loop_under_a_white_box_attack_through_it(trained):
    defense = PurifierDefense(str(trained))
    assert check_defense("purifier", defense) == ["transform", "backward"]
    defended = defend(load_wam("joint"), defense)
    apgd = registry.create("attack", "apgd", steps=2)
    (result,) = run_episodes(defended, [("reach-v3", 0)], apgd, defended)
    assert result.replans > 0 and all(r["gradients"] == 2 for r in result.replan_records)
    assert defense.identity() == defense.identity() and len(defense.identity()) == 12


def test_backward_is_the_networks_exact_gradient(trained):
    defense = PurifierDefense(str(trained))
    gen = torch.Generator().manual_seed(0)
    frames = torch.rand(2, 3, 64, 64, generator=gen)
    grad = torch.randn(1, 2, 3, 64, 64, generator=gen)
    x = frames[None].clone().requires_grad_(True)
    (defense.network(x) * grad).sum().backward()
    back = defense.backward(grad.numpy(), frames.numpy(), None)
    assert torch.allclose(torch.from_numpy(back), x.grad[0], atol=1e-6)


def test_resume_after_a_kill_gives_byte_identical_weights(demos, tmp_path):
    args = (*TINY, "--models", "joint", "--epochs", "2", "--cache", str(demos))  # one WAM: resuming is model-blind
    whole = tmp_path / "whole.safetensors"
    assert run_cli(*args, "--out", str(whole)).returncode == 0
    stopped = tmp_path / "stopped.safetensors"
    killed = run_cli_killed_after("badwam_bench.training.purifier:save_state", 1, *args, "--out", str(stopped))
    assert killed.returncode == -signal.SIGKILL  # right after the first epoch's state was saved
    assert load_state(state_path(stopped))["meta"]["epochs_done"] == 1
    resumed = run_cli(*args, "--out", str(stopped), "--resume")
    assert resumed.returncode == 0 and "resuming" in resumed.stdout, resumed.stderr
    assert stopped.read_bytes() == whole.read_bytes()


def test_a_missing_or_corrupt_weight_file_is_one_line_naming_it(tmp_path):
    missing = tmp_path / "nowhere.safetensors"
    with pytest.raises(BadInputError, match=f"purifier weights {missing} not found"):
        PurifierDefense(str(missing))
    corrupt = tmp_path / "corrupt.safetensors"
    corrupt.write_bytes(b"not a safetensors file")
    with pytest.raises(BadInputError, match=f"purifier weights {corrupt} are corrupt"):
        PurifierDefense(str(corrupt))
    bad = run_cli(*TINY, "--recipe", "trades", "--out", str(tmp_path / "x.safetensors"))
    assert_one_line_error(bad, "unknown purifier recipe 'trades'", "fgsm-rs, pgd")


def test_a_run_through_a_corrupt_or_missing_purifier_stops_before_any_episode(tmp_path):
    corrupt = tmp_path / "corrupt.safetensors"
    corrupt.write_bytes(b"\x08\x00\x00\x00\x00\x00\x00\x00{}")
    db = tmp_path / "results.sqlite"
    for weights, needle in ((corrupt, "are corrupt"), (tmp_path / "nowhere.safetensors", "not found")):
        proc = run_cli("run", "--model", "joint", "--tasks", "reach-v3", "--episodes", "1", "--attack", "none",
                       "--detectors", "none", "--defense", "purifier", "--defense-param", f"weights={weights}",
                       "--db", str(db))
        assert_one_line_error(proc, f"purifier weights {weights} {needle}")
    assert not db.exists()  # refused before the store was opened, so nothing half-written


def test_the_shipped_purifier_is_registered_and_its_card_names_its_recipe():
    defense = registry.create("defense", "purifier")
    card = json.loads(defense.path.with_suffix(".json").read_text())
    assert defense.network.parameter_count() == card["parameters"] <= 300_000
    assert card["models"] == ["joint", "idm"] and card["command"].startswith("badwam-bench train-purifier")
    assert card["validation"]["run_seed"] >= 1  # selected on validation seeds, never on the board's
