"""Detector evasion: the attacker's objective pays for suspicion, black-box through queries, apgd through gradients."""

import numpy as np
import pytest
import torch

from badwam_bench import registry
from badwam_bench.attacks import action_distance
from badwam_bench.attacks.evasion import DEFAULT_MU, DetectorPenalty
from badwam_bench.detection import Observation, differentiable, run_detector
from badwam_bench.errors import BadInputError, IncompatibleError
from badwam_bench.running.configs import RunConfig
from tests.conftest import assert_one_line_error, run_cli
from tests.test_threat_model import RecordingWAM, _batch


def _suspicion(detector, wam, batch, out) -> np.ndarray:
    obs = Observation(out.frames, batch.proprio, batch.tasks, out.actions, out.future, batch.rngs)
    return run_detector(detector, wam, obs)


def test_apgd_differentiates_sync_after_it_first_scored_in_inference_mode():
    """sync loads its estimator lazily, often inside inference mode; apgd must still get its gradient."""
    wam = RecordingWAM()
    sync = registry.create("detector", "sync")
    batch = _batch(wam, b=1)
    obs = Observation(batch.frames, batch.proprio, batch.tasks, batch.reference_actions, batch.reference_future, batch.rngs)
    run_detector(sync, wam, obs)  # the estimator is loaded here, under inference mode
    attack = registry.create("attack", "apgd", steps=2)
    attack.evade(DetectorPenalty([sync], mu=1.0))
    out = attack.perturb(wam, batch)
    assert out.gradients == 2 and (out.frames - batch.frames).abs().max() > 0


@pytest.mark.parametrize("attack", ["square", "apgd"])
def test_a_heavy_evasion_weight_lowers_the_detectors_score(attack):
    wam = RecordingWAM()
    detector = registry.create("detector", "imagination-monitor")
    plain = registry.create("attack", attack, eps=0.05, budget=8)
    evading = registry.create("attack", attack, eps=0.05, budget=8)
    evading.evade(DetectorPenalty([registry.create("detector", "imagination-monitor")], mu=100.0))
    batch = _batch(wam, b=3)
    out_plain, out_evading = plain.perturb(wam, batch), evading.perturb(wam, _batch(wam, b=3))
    seen_plain, seen_evading = _suspicion(detector, wam, batch, out_plain), _suspicion(detector, wam, batch, out_evading)
    assert (seen_evading < seen_plain).all(), (seen_evading, seen_plain)
    d_plain = action_distance(out_plain.actions, batch.reference_actions)
    d_evading = action_distance(out_evading.actions, batch.reference_actions)
    assert (d_evading <= d_plain + 1e-6).all()  # evading costs the attacker action shift


def test_mu_zero_is_the_plain_attack():
    wam = RecordingWAM()
    plain = registry.create("attack", "square", budget=5).perturb(wam, _batch(wam))
    attack = registry.create("attack", "square", budget=5)
    attack.evade(DetectorPenalty([registry.create("detector", "imagination-monitor")], mu=0.0))
    assert torch.equal(attack.perturb(wam, _batch(wam)).frames, plain.frames)


def test_builtin_detectors_are_differentiable_and_agree_with_their_scores():
    wam = RecordingWAM()
    batch = _batch(wam)
    frames = batch.frames.clone().requires_grad_(True)
    with torch.enable_grad():
        actions, future = wam.predict(frames, batch.proprio, batch.tasks)
        for name in ("aug-consistency", "imagination-monitor"):
            detector = registry.create("detector", name)
            assert differentiable(detector)
            obs = Observation(frames, batch.proprio, batch.tasks, actions, future, batch.rngs)
            tensor = detector.differentiable_score(wam, obs)
            (grad,) = torch.autograd.grad(tensor.sum(), frames, retain_graph=True)
            assert grad.abs().sum() > 0
            plain = Observation(frames.detach(), batch.proprio, batch.tasks, actions.detach(), future.detach(), batch.rngs)
            np.testing.assert_allclose(tensor.detach().numpy(), run_detector(detector, wam, plain), rtol=1e-5)


def test_evasion_is_stored_as_attack_parameters_and_refused_where_it_cannot_work():
    params = (*registry.create("attack", "square").params().items(), ("evade", "sync"), ("mu", DEFAULT_MU))
    config = RunConfig("joint", "square", tuple(sorted(params)))
    assert config.plugins.attack.penalty.detectors[0].name == "sync"
    assert config.key() != RunConfig("joint", "square", tuple(sorted(registry.create("attack", "square").params().items()))).key()
    with pytest.raises(IncompatibleError, match="cannot evade detectors"):
        RunConfig("joint", "random", (("eps", 0.03), ("evade", "sync"), ("mu", 0.3))).plugins
    with pytest.raises(BadInputError, match="must be a number >= 0"):
        DetectorPenalty([registry.create("detector", "sync")], mu=-1)


@pytest.mark.parametrize("args,message", [
    (["--evade", "no-such-detector"], "unknown detector 'no-such-detector'"),
    (["--mu", "0.5"], "--mu is the weight of --evade; give --evade DETECTOR too"),
    (["--evade", "sync", "--mu", "-2"], "'--mu': '-2' is not a finite number >= 0"),
    (["--evade", "sync", "--model", "action-only", "--attack", "square"], "detector 'sync' needs an imagined future"),
])
def test_bad_evasion_options_are_one_line(tmp_path, args, message):
    db = tmp_path / "r.sqlite"
    base = ["run", "--tasks", "reach-v3", "--episodes", "1", "--db", str(db), "--detectors", "none"]
    if "--attack" not in args:
        base += ["--attack", "square"]
    assert_one_line_error(run_cli(*base, *args), message)
    assert not db.exists()
