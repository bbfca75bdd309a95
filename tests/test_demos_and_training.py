"""Demo collection and training through the CLI, on a tiny config (two demos, one epoch)."""

import json

import numpy as np
import torch

from badwam_bench.sim.demos import demo_path, load_demos
from badwam_bench.models import load_wam
from tests.conftest import assert_one_line_error, run_cli


def test_collect_is_deterministic_then_train_loads(cache, tmp_path):
    proc = run_cli("collect", "--tasks", "reach-v3", "--demos", "2", "--workers", "1", "--cache", str(cache))
    assert proc.returncode == 0, proc.stderr
    assert "reach-v3" in proc.stdout
    first = load_demos(demo_path(cache, "reach-v3"))
    assert len(first) == 2 and first[0].frames.shape[1:] == (2, 64, 64, 3)
    assert first[0].actions.shape[1] == 4 and len(first[0].actions) == len(first[0].proprio)
    demo_path(cache, "reach-v3").unlink()
    assert run_cli("collect", "--tasks", "reach-v3", "--demos", "2", "--workers", "2", "--cache", str(cache)).returncode == 0
    second = load_demos(demo_path(cache, "reach-v3"))
    assert len(first) == len(second) and all(np.array_equal(a.frames, b.frames) and np.array_equal(a.actions, b.actions) for a, b in zip(first, second))

    out = tmp_path / "tiny.safetensors"
    proc = run_cli("train", "--variant", "idm", "--tasks", "reach-v3", "--epochs", "1", "--threads", "1",
                   "--cache", str(cache), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    model = load_wam(out)
    assert model.variant == "idm" and model.exposes_future
    card = json.loads(out.with_suffix(".json").read_text())
    assert card["oversample"] == {} and card["samples_per_epoch"] == card["samples"]
    assert card["demo_experts"] == {"reach-v3": "ReachToolCentrePolicy-1"}

    proc = run_cli("train", "--variant", "action-only", "--tasks", "reach-v3", "--epochs", "1", "--threads", "1",
                   "--oversample", "reach-v3=3", "--hidden", "96", "--latent", "48", "--cache", str(cache), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    card = json.loads(out.with_suffix(".json").read_text())
    assert card["oversample"] == {"reach-v3": 3} and card["samples_per_epoch"] == 3 * card["samples"]
    assert (card["config"]["hidden"], card["config"]["latent"]) == (96, 48) and "trunk 96x2" in card["architecture"]
    narrow = load_wam(out)
    assert (narrow.config.hidden, narrow.config.latent) == (96, 48)
    actions, future = narrow.predict(torch.rand(1, 2, 3, 64, 64), torch.rand(1, 4), ["reach-v3"])
    assert actions.shape == (1, 8, 4) and future is None

    tuned = tmp_path / "tuned.safetensors"
    proc = run_cli("train", "--variant", "action-only", "--tasks", "reach-v3", "--epochs", "1", "--threads", "1",
                   "--init", str(out), "--cache", str(cache), "--out", str(tuned))
    assert proc.returncode == 0, proc.stderr
    tuned_card = json.loads(tuned.with_suffix(".json").read_text())
    assert tuned_card["initialized_from"]["path"] == str(out) and tuned_card["total_epochs"] == 2
    assert tuned_card["initialized_from"]["oversample"] == {"reach-v3": 3}
    assert (tuned_card["config"]["hidden"], tuned_card["config"]["latent"]) == (96, 48)  # a fine-tune keeps --init's widths
    wider = run_cli("train", "--variant", "action-only", "--tasks", "reach-v3", "--init", str(out), "--hidden", "128",
                    "--cache", str(cache), "--out", str(tmp_path / "wider.safetensors"))
    assert_one_line_error(wider, f"--init {out} has hidden 96 and latent 48; fine-tuning keeps its widths, got hidden 128")
    assert not (tmp_path / "wider.safetensors").exists()

    diverged = tmp_path / "diverged.safetensors"
    proc = run_cli("train", "--variant", "action-only", "--tasks", "reach-v3", "--epochs", "3", "--threads", "1",
                   "--lr", "1e30", "--cache", str(cache), "--out", str(diverged))
    last = proc.stderr.strip().splitlines()[-1]  # after the epochs' progress bars
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and last.startswith("error:") and "training diverged" in last
    if diverged.exists():  # an earlier epoch's checkpoint stays, and it is finite: the diverged epoch wrote nothing
        assert torch.isfinite(next(load_wam(diverged).parameters())).all()


def test_a_checkpoint_with_non_finite_weights_is_refused_at_load(tmp_path):
    import pytest
    from safetensors import safe_open
    from safetensors.torch import save_file

    from badwam_bench.errors import BadInputError
    from badwam_bench.models import CHECKPOINT_DIR

    with safe_open(str(CHECKPOINT_DIR / "action-only.safetensors"), framework="pt") as f:
        meta, state = f.metadata(), {k: f.get_tensor(k) for k in f.keys()}
    name = sorted(state)[0]
    state[name] = state[name].clone()
    state[name].view(-1)[0] = float("inf")
    save_file(state, str(tmp_path / "inf.safetensors"), metadata=meta)
    with pytest.raises(BadInputError, match="holds non-finite weights"):
        load_wam(tmp_path / "inf.safetensors")
    assert_one_line_error(run_cli("run", "--model", str(tmp_path / "inf.safetensors"), "--tasks", "reach-v3",
                                  "--episodes", "1", "--db", str(tmp_path / "r.sqlite")), "holds non-finite weights")
    assert not (tmp_path / "r.sqlite").exists()
