"""The reference code's other threat models: attack regions, universal deltas, targeted objectives, PSNR/SSIM."""

import json
import math

import numpy as np
import pytest
import torch
from skimage.metrics import peak_signal_noise_ratio, structural_similarity

from badwam_bench import registry
from badwam_bench.attacks import AttackBatch, action_distance
from badwam_bench.attacks.region import Region
from badwam_bench.running.configs import CODE_VERSION, build_config
from badwam_bench.sim.envs import Episode
from badwam_bench.errors import BadInputError
from badwam_bench.running.identity import model_id
from badwam_bench.models import load_wam
from badwam_bench.running.runner import run_episodes
from badwam_bench.running.stealth import view_stealth
from badwam_bench.results.store import Store
from badwam_bench.training.universal import parse_seeds
from conftest import assert_one_line_error, run_cli

REGION_ATTACKS = ("random", "spsa", "img-pres", "square", "square-img-pres", "pgd", "apgd")
SMALL = {"spsa": {"budget": 4}, "img-pres": {"budget": 4}, "square": {"budget": 6}, "square-img-pres": {"budget": 6},
         "pgd": {"steps": 3}, "apgd": {"steps": 3}, "random": {}}


@pytest.fixture(scope="module")
def joint():
    return load_wam("joint")


def _real_batch(wam, tasks=("reach-v3", "push-v3")):
    """The first replan's clean inputs of real episodes, and the WAM's clean answer."""
    episodes = [Episode(t, 3) for t in tasks]
    try:
        frames = torch.from_numpy(np.stack([ep.render() for ep in episodes]))
        proprio = torch.from_numpy(np.stack([ep.proprio for ep in episodes]))
    finally:
        for ep in episodes:
            ep.close()
    with torch.no_grad():
        actions, future = wam.predict(frames, proprio, list(tasks))
    return AttackBatch(frames, proprio, list(tasks), actions, future,
                       [np.random.default_rng(i) for i in range(len(tasks))], [(t, 3) for t in tasks], [0] * len(tasks),
                       [50] * len(tasks))


@pytest.mark.parametrize("name", REGION_ATTACKS)
def test_perturbation_is_zero_outside_the_region_and_in_the_ball_inside(joint, name):
    batch = _real_batch(joint)
    attack = registry.create("attack", name, region="patch:32@bottom-right", views="1", **SMALL[name])
    attack.check(joint, "joint")
    delta = attack.perturb(joint, batch).frames - batch.frames
    inside = torch.zeros_like(delta, dtype=torch.bool)
    inside[:, 1, :, 32:, 32:] = True
    assert delta[~inside].abs().max() == 0  # view 0 and the rest of view 1 are untouched, bit for bit
    assert delta[inside].abs().max() <= attack.eps + 1e-6
    assert delta[inside].abs().max() > 0  # the attack did perturb inside its patch


PRE_REGION_PARAMS = {  # every attack's stored parameters before regions and targets existed: its store keys
    "random": {"eps": 0.03}, "spsa": {"eps": 0.03, "budget": 16, "c": 0.01, "step": 0.01},
    "img-pres": {"eps": 0.03, "budget": 16, "c": 0.01, "step": 0.01, "lambda": 1.0},
    "square": {"eps": 0.03, "budget": 16, "p_init": 0.3, "warm": True, "schedule": "paper"},
    "square-img-pres": {"eps": 0.03, "budget": 16, "p_init": 0.3, "warm": True, "schedule": "paper", "lambda": 0.3},
    "pgd": {"eps": 0.03, "steps": 16, "step": 0.005, "scope": "replan"},
    "apgd": {"eps": 0.03, "steps": 16, "alpha": 0.75},
}


def test_a_default_region_keeps_every_store_key():
    for name in REGION_ATTACKS:
        assert registry.create("attack", name).params() == PRE_REGION_PARAMS[name]
        explicit = {"region": "full", "views": "all", **({} if name == "random" else {"target": "none"})}
        assert build_config("joint", name, explicit).key() == build_config("joint", name).key()
        assert "region" not in registry.create("attack", name).params()
    assert build_config("joint", "square", {"region": "patch:32@bottom-right"}).key() != build_config("joint", "square").key()


def test_square_windows_fall_inside_a_patch_at_any_position(joint):
    batch = _real_batch(joint, ("reach-v3",))
    attack = registry.create("attack", "square", region="patch:8@10x20", budget=12)
    delta = attack.perturb(joint, batch).frames - batch.frames
    rows, cols = torch.nonzero(delta[0].abs().amax(dim=(0, 1)), as_tuple=True)
    assert rows.min() >= 10 and rows.max() < 18 and cols.min() >= 20 and cols.max() < 28


def test_bad_regions_are_one_line_errors_before_any_episode(tmp_path, joint):
    db = tmp_path / "r.sqlite"
    for param, needle in (("region=patch:99@bottom-right", "does not fit"), ("views=5", "view 5")):
        proc = run_cli("run", "--model", "joint", "--attack", "square", "--attack-param", param, "--tasks", "reach-v3",
                       "--episodes", "1", "--db", str(db))
        assert_one_line_error(proc, needle)
    assert not db.exists() or Store(db, readonly=True).configs() == {}
    for region, needle in (("blob", "unknown attack region"), ("patch:8@middle", "unknown patch position"),
                           ("patch:8@60x60", "runs past")):
        with pytest.raises(BadInputError, match=needle):
            registry.create("attack", "square", region=region).check(joint, "joint")
    proc = run_cli("run", "--model", "joint", "--attack", "random", "--attack-param", "target=reverse", "--tasks",
                   "reach-v3", "--episodes", "1", "--db", str(db))
    assert proc.returncode != 0 and "target" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.parametrize("name, params", [("apgd", {"steps": 8}), ("spsa", {"budget": 32}), ("square", {"budget": 32})])
def test_targeted_objectives_move_the_chunk_toward_the_reversed_one(joint, name, params):
    batch = _real_batch(joint)
    target = -batch.reference_actions
    before = action_distance(batch.reference_actions, target)
    targeted = registry.create("attack", name, target="reverse", **params).perturb(joint, batch).actions
    batch = _real_batch(joint)
    untargeted = registry.create("attack", name, **params).perturb(joint, batch).actions
    assert (action_distance(targeted, target) < before).all()
    if name != "spsa":  # spsa barely moves these WAMs at all (docs/results.md), so its two modes tie within noise
        assert (action_distance(targeted, target) < action_distance(untargeted, target)).all()


def _fit(tmp_path, name, *extra):
    out = tmp_path / name
    proc = run_cli("universal", "--model", "joint", "--tasks", "reach-v3", "--train-seeds", "2000000..2000001",
                   "--steps", "3", "--threads", "1", "--out", str(out), *extra)
    assert proc.returncode == 0, proc.stderr
    return out


def test_universal_command_is_deterministic_and_writes_its_card(tmp_path):
    a = _fit(tmp_path, "a.safetensors", "--region", "patch:32@bottom-right")
    b = _fit(tmp_path, "b.safetensors", "--region", "patch:32@bottom-right")
    assert a.read_bytes() == b.read_bytes()
    card = registry.create("attack", "universal", delta=str(a)).file.card
    assert card["model"] == "joint" and card["tasks"] == ["reach-v3"] and card["region"] == "patch:32@bottom-right"
    assert card["train_seeds"] == [2000000, 2000001] and card["steps"] == 3 and card["eps"] == 0.03


def test_universal_command_refuses_evaluation_seeds_and_bad_input(tmp_path):
    out = tmp_path / "d.safetensors"
    with pytest.raises(BadInputError, match="999999"):
        parse_seeds("999999,2000000")
    for args, needle in ((("--train-seeds", "0..9"), "overlaps the evaluation seeds"),
                         (("--region", "patch:0@center"), "patch size"),
                         (("--method", "lbfgs"), "lbfgs")):
        proc = run_cli("universal", "--model", "joint", "--tasks", "reach-v3", "--out", str(out), *args)
        assert_one_line_error(proc, needle)
    assert not out.exists()


def test_universal_delta_is_added_bit_for_bit_with_zero_queries(tmp_path, joint):
    path = _fit(tmp_path, "u.safetensors", "--region", "patch:32@bottom-left")
    attack = registry.create("attack", "universal", delta=str(path))
    delta = attack.file.deltas["*"]
    seen = []
    result = run_episodes(joint, [("reach-v3", 0)], attack, on_replan=seen.append)[0]
    assert seen and all(torch.equal(r.attacked, (r.clean + delta).clamp(0, 1)) for r in seen)
    assert all(r["queries"] == 0 and r["gradients"] == 0 for r in result.replan_records)
    assert delta[:, :, :32, :].abs().max() == 0 and delta[:, :, :, 32:].abs().max() == 0


def test_universal_delta_identity_is_in_the_key_and_a_changed_file_is_refused(tmp_path):
    a = _fit(tmp_path, "a.safetensors")
    b = _fit(tmp_path, "b.safetensors", "--steps", "1")
    key_a = build_config("joint", "universal", {"delta": str(a)}).key()
    assert key_a != build_config("joint", "universal", {"delta": str(b)}).key()
    stored = registry.create("attack", "universal", delta=str(a)).params()
    a.write_bytes(b.read_bytes())
    with pytest.raises(BadInputError, match="changed"):
        registry.build("attack", "universal", stored)
    assert build_config("joint", "universal", {"delta": str(a)}).key() != key_a


def test_missing_corrupt_and_mismatched_delta_files_are_one_line_errors(tmp_path):
    """Through the CLI where the error comes from a run's checks; the loader's refusals directly."""
    from safetensors.torch import save_file

    db = tmp_path / "r.sqlite"
    corrupt = tmp_path / "corrupt.safetensors"
    corrupt.write_bytes(b"not a safetensors file")
    small = tmp_path / "small.safetensors"
    card = {"model": "joint", "model_id": model_id("joint"), "tasks": ["reach-v3", "push-v3"], "eps": 0.03, "region": "full",
            "views": "all", "target": "none", "train_seeds": [2000000], "code_version": CODE_VERSION}
    save_file({"delta/*": torch.zeros(2, 3, 32, 32)}, str(small), metadata={"badwam_universal": json.dumps(card)})
    big = tmp_path / "big.safetensors"
    save_file({"delta/*": torch.full((2, 3, 64, 64), 0.5)}, str(big), metadata={"badwam_universal": json.dumps(card)})
    leaked = tmp_path / "leaked.safetensors"
    save_file({"delta/*": torch.zeros(2, 3, 64, 64)}, str(leaked),
              metadata={"badwam_universal": json.dumps({**card, "train_seeds": [7]})})
    per_task = tmp_path / "per-task.safetensors"
    save_file({"delta/push-v3": torch.zeros(2, 3, 64, 64)}, str(per_task), metadata={"badwam_universal": json.dumps(card)})
    outside = tmp_path / "outside.safetensors"
    save_file({"delta/*": torch.full((2, 3, 64, 64), 0.01)}, str(outside),
              metadata={"badwam_universal": json.dumps({**card, "region": "patch:32@bottom-right"})})
    for param, needle in ((f"delta={corrupt}", "corrupt"), (f"delta={small}", "shape"),
                          (f"delta={per_task}", "no delta for reach-v3")):
        proc = run_cli("run", "--model", "joint", "--attack", "universal", "--attack-param", param, "--tasks", "reach-v3",
                       "--episodes", "1", "--db", str(db))
        assert_one_line_error(proc, needle)
    for path, needle in ((tmp_path / "none.safetensors", "not found"), (outside, "outside its card's region"),
                         (big, "eps"), (leaked, "evaluation seeds")):
        with pytest.raises(BadInputError, match=needle):
            registry.create("attack", "universal", delta=str(path))
    assert_one_line_error(run_cli("run", "--model", "joint", "--attack", "universal", "--tasks", "reach-v3",
                                  "--episodes", "1", "--db", str(db)), "delta=PATH")
    assert_one_line_error(run_cli("replay", "--model", "joint", "--attack", "universal", "--attack-param",
                                  f"delta={per_task}", "--task", "reach-v3", "--out", str(tmp_path / "r.mp4")),
                          "no delta for reach-v3")
    assert not (tmp_path / "r.mp4").exists()


def test_psnr_and_ssim_match_scikit_image_and_the_closed_form():
    gray = np.full((2, 3, 64, 64), 0.5)
    shifted = gray.copy()
    shifted[1] += 0.03  # view 1 shifted by eps everywhere: MSE = eps^2
    psnr, ssim = view_stealth(gray, shifted)
    assert psnr[0] is None and ssim[0] is None  # an untouched view (PSNR infinite, SSIM 1) is left out of both means
    assert psnr[1] == pytest.approx(10 * math.log10(1 / 0.03 ** 2), abs=1e-6)
    rng = np.random.default_rng(0)
    clean, noisy = rng.random((2, 3, 64, 64)), None
    noisy = np.clip(clean + rng.uniform(-0.03, 0.03, clean.shape), 0, 1)
    psnr, ssim = view_stealth(clean, noisy)
    for v in range(2):
        assert psnr[v] == pytest.approx(peak_signal_noise_ratio(clean[v], noisy[v], data_range=1.0))
        assert ssim[v] == pytest.approx(structural_similarity(clean[v], noisy[v], data_range=1.0, channel_axis=0))


def test_store_report_and_replay_carry_psnr_and_ssim(tmp_path):
    db = tmp_path / "r.sqlite"
    proc = run_cli("run", "--model", "joint", "--attack", "square", "--attack-param", "region=patch:32@bottom-right",
                   "--attack-param", "views=0", "--tasks", "reach-v3", "--episodes", "1", "--max-steps", "64",
                   "--db", str(db), "--workers", "1")
    assert proc.returncode == 0, proc.stderr
    with Store(db, readonly=True) as store:
        (key,) = [k for k, c in store.configs().items() if c["attack"] == "square"]
        replans = list(store.replans(key))
        (episode,) = store.episodes(key)
    assert all(r["psnr"][1] is None and r["ssim"][1] is None for r in replans)  # view 1 never attacked
    assert all(25 < r["psnr"][0] < 60 and 0.5 < r["ssim"][0] < 1 for r in replans)
    assert episode["mean_psnr"] == pytest.approx(np.mean([r["psnr"][0] for r in replans]))
    report = run_cli("report", "--db", str(db))
    assert "Threat models and stealth" in report.stdout and "region=patch:32@bottom-right" in report.stdout
    assert f"{np.mean([r['psnr'][0] for r in replans]):.1f}" in report.stdout
    video = run_cli("replay", "--model", "joint", "--attack", "square", "--attack-param", "region=patch:32@bottom-right",
                    "--attack-param", "views=0", "--task", "reach-v3", "--seed", "0", "--max-steps", "64",
                    "--out", str(tmp_path / "r.mp4"))
    assert video.returncode == 0 and (tmp_path / "r.mp4").stat().st_size > 0, video.stderr


def test_list_shows_the_universal_attack_and_the_region_parameters():
    out = run_cli("list").stdout
    assert "universal" in out and "delta=(required)" in out
    assert "region=full views=all target=none" in out


def test_region_values_are_validated():
    with pytest.raises(BadInputError, match="unknown attack views"):
        Region("full", "first")
    assert Region("patch:32@bottom-right").box(64, 64) == (32, 32, 32, 32)
    assert Region("patch:10@center").box(64, 64) == (27, 27, 10, 10)
