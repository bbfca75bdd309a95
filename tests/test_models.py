"""The WAM interface: shapes, gradients, variants, safetensors checkpoints and their failure modes."""

import json

import pytest
import torch
from safetensors.torch import save_file

from badwam_bench.errors import BadInputError
from badwam_bench.models import (
    EXECUTED_STEPS,
    HORIZON,
    VARIANTS,
    WAM,
    WAMConfig,
    load_wam,
    save_wam,
)


def _batch(b=3):
    torch.manual_seed(0)
    return torch.rand(b, 2, 3, 64, 64), torch.rand(b, 4)


@pytest.mark.parametrize("variant", VARIANTS)
def test_predict_shapes_and_frame_gradients(variant):
    model = WAM(WAMConfig(variant=variant)).eval()
    frames, proprio = _batch()
    frames.requires_grad_(True)
    actions, future = model.predict(frames, proprio, ["reach-v3", "push-v3", "door-open-v3"])
    assert actions.shape == (3, HORIZON, 4) and EXECUTED_STEPS <= HORIZON
    if variant == "action-only":
        assert future is None
    else:
        assert future.shape == (3, 2, 3, 32, 64) and 0 <= future.min() and future.max() <= 1
    actions.sum().backward()
    assert frames.grad is not None and frames.grad.abs().sum() > 0


def test_batched_query_equals_one_at_a_time():
    model = WAM(WAMConfig(variant="idm")).eval()
    frames, proprio = _batch(4)
    with torch.inference_mode():
        batched, _ = model.predict(frames, proprio, "push-v3")
        single = torch.cat([model.predict(frames[i : i + 1], proprio[i : i + 1], "push-v3")[0] for i in range(4)])
    assert torch.equal(batched, single)


@pytest.mark.parametrize("variant", VARIANTS)
def test_checkpoint_roundtrip(tmp_path, variant):
    model = WAM(WAMConfig(variant=variant)).eval()
    with torch.no_grad():
        for p in model.parameters():
            p.copy_(p.half().float())  # checkpoints store float16 weights
    path = tmp_path / f"{variant}.safetensors"
    save_wam(model, path, {"variant": variant})
    loaded = load_wam(path)
    frames, proprio = _batch()
    with torch.inference_mode():
        a0, f0 = model.predict(frames, proprio, "reach-v3")
        a1, f1 = loaded.predict(frames, proprio, "reach-v3")
    assert torch.equal(a0, a1) and (f0 is None) == (f1 is None)
    assert json.loads(path.with_suffix(".json").read_text())["variant"] == variant


def test_corrupt_truncated_and_mismatched_checkpoints(tmp_path):
    model = WAM(WAMConfig(variant="joint"))
    good = tmp_path / "joint.safetensors"
    save_wam(model, good, {})
    truncated = tmp_path / "truncated.safetensors"
    truncated.write_bytes(good.read_bytes()[:1000])
    with pytest.raises(BadInputError, match="corrupt"):
        load_wam(truncated)
    garbage = tmp_path / "garbage.safetensors"
    garbage.write_bytes(b"not a checkpoint at all")
    with pytest.raises(BadInputError, match="corrupt"):
        load_wam(garbage)
    wrong = tmp_path / "wrong.safetensors"
    state = {k: v.contiguous() for k, v in model.state_dict().items()}
    state["action_head.0.weight"] = torch.zeros(3, 3)
    save_file(state, str(wrong), metadata={"config": json.dumps({"variant": "joint"})})
    with pytest.raises(BadInputError, match="does not match variant 'joint'"):
        load_wam(wrong)
    with pytest.raises(BadInputError, match="not found"):
        load_wam(tmp_path / "missing.safetensors")
    with pytest.raises(BadInputError, match="unknown model 'big'"):
        load_wam("big")


def test_wrong_frame_shape_is_refused():
    model = WAM(WAMConfig(variant="joint"))
    with pytest.raises(BadInputError, match="frames must be"):
        model.predict(torch.rand(1, 3, 64, 64), torch.rand(1, 4), "reach-v3")


def test_a_frozen_wam_answers_with_its_current_weights_after_a_reload():
    # Loaded WAMs keep float64 copies of their linear weights between queries; replacing the
    # weights in place must still change the answer, and match a fresh model with those weights.
    first, second = WAM(WAMConfig(variant="joint")).eval(), WAM(WAMConfig(variant="joint")).eval()
    for p in [*first.parameters(), *second.parameters()]:
        p.requires_grad_(False)
    frames, proprio = _batch(2)
    with torch.inference_mode():
        before, _ = first.predict(frames, proprio, "push-v3")
        expected, _ = second.predict(frames, proprio, "push-v3")
    first.load_state_dict(second.state_dict())
    with torch.inference_mode():
        after, _ = first.predict(frames, proprio, "push-v3")
    assert not torch.equal(before, after) and torch.equal(after, expected)


_CONV = """
import sys, torch
if sys.argv[1] == "badwam":
    import badwam_bench  # noqa: F401
torch.manual_seed(0)
conv = torch.nn.Conv2d(3, 32, 5)
print(conv(torch.rand(4, 3, 64, 64)).double().sum().item().hex())
"""


def test_importing_the_suite_gives_every_machine_the_same_convolution_bits():
    """oneDNN would pick an AVX-512 convolution (another summation order) where the CPU has it; after importing
    badwam_bench it sums as AVX2 does, so the published episodes replay on either machine."""
    import os
    import subprocess
    import sys

    def bits(mode: str, isa: str | None) -> str:
        env = {k: v for k, v in os.environ.items() if k != "ONEDNN_MAX_CPU_ISA"}
        if isa:
            env["ONEDNN_MAX_CPU_ISA"] = isa
        return subprocess.run([sys.executable, "-c", _CONV, mode], env=env, capture_output=True, text=True,
                              check=True).stdout

    assert bits("badwam", None) == bits("torch", "AVX2")
