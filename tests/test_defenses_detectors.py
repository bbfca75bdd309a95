"""Built-in defenses and detectors through the public API: determinism, shapes, gradients, ROC metrics."""

import numpy as np
import pytest
import torch

from badwam_bench import registry
from badwam_bench.defense import DefendedWAM, defend
from badwam_bench.running.execution import build_pipeline
from badwam_bench.results.metrics import detection
from badwam_bench.models import load_wam
from badwam_bench.running.configs import RunConfig
from badwam_bench.running.runner import run_episodes


def frames(seed: int = 0, batch: int = 2) -> torch.Tensor:
    return torch.from_numpy(np.random.default_rng(seed).uniform(0, 1, (batch, 2, 3, 64, 64)).astype(np.float32))


@pytest.mark.parametrize("name", ["blur", "jpeg", "resize-crop"])
def test_defended_wam_is_a_wam_and_its_views_are_seeded(name):
    wam = load_wam("joint")
    defended = defend(wam, registry.create("defense", name))
    x, p = frames(), torch.zeros(2, 4)
    outs = []
    for seed in (1, 1, 2):
        defended.bind([np.random.default_rng([seed, i]) for i in range(2)])
        with torch.inference_mode():
            outs.append(defended.predict(x, p, ["reach-v3", "push-v3"]))
    (a1, f1), (a2, f2), (a3, _) = outs
    assert a1.shape == (2, 8, 4) and f1.shape == (2, 2, 3, 32, 64)
    assert torch.equal(a1, a2) and torch.equal(f1, f2)
    with torch.inference_mode():
        plain, _ = wam.predict(x, p, ["reach-v3", "push-v3"])
    assert not torch.allclose(a1, plain)
    assert torch.equal(a1, a3) == (name == "blur")  # only blur has no randomness


def test_none_defense_is_the_model_itself():
    wam = load_wam("joint")
    assert defend(wam, registry.create("defense", "none")) is wam


def test_blur_gradient_flows_for_adaptive_white_box_attacks():
    wam = load_wam("joint")
    defended = DefendedWAM(wam, registry.create("defense", "blur"))
    x = frames(batch=1).requires_grad_(True)
    actions, _ = defended.predict(x, torch.zeros(1, 4), ["push-v3"])
    (grad,) = torch.autograd.grad(actions.sum(), x)
    assert grad.abs().sum() > 0 and grad.shape == x.shape


@pytest.mark.parametrize("scale", [0.9, 0.5, 1.0])
def test_resize_crop_backward_is_the_exact_adjoint_of_its_random_crops(scale):
    """<T f, g> = <f, T* g> with T* replaying T's draws: the white-box gradient is the true one, not BPDA's identity."""
    defense = registry.build("defense", "resize-crop", {"scale": scale})
    f = frames(seed=3, batch=1)[0].numpy()
    g = np.random.default_rng(4).normal(size=(defense.views, *f.shape)).astype(np.float32)
    views = defense.transform(f, np.random.default_rng(7))
    adjoint = defense.backward(g, f, np.random.default_rng(7))
    assert adjoint.shape == f.shape
    assert np.isclose(np.vdot(views, g), np.vdot(f, adjoint), rtol=1e-5)
    assert not np.isclose(np.vdot(views, g), np.vdot(f, g.sum(0)), rtol=1e-3) or scale == 1.0  # the identity is not


class LinearProbe:
    """A WAM whose every action is <frames, w>: the exact gradient of its actions w.r.t. a view is known."""

    exposes_future = False

    def __init__(self, w: torch.Tensor):
        self.w = w

    def predict(self, frames, proprio, task):
        return (frames * self.w).flatten(1).sum(1)[:, None, None].expand(-1, 8, 4), None


def test_resize_crop_gradient_through_the_pipeline_replays_each_rows_crops():
    """Autograd through the defended WAM, three EOT rows drawing from one episode's generator, is the exact adjoint."""
    w = torch.from_numpy(np.random.default_rng(6).normal(size=(2, 3, 64, 64)).astype(np.float32))
    defense = registry.create("defense", "resize-crop")
    defended = DefendedWAM(LinearProbe(w), defense)
    x = frames(seed=5, batch=1).repeat(3, 1, 1, 1, 1).requires_grad_(True)
    defended.bind([np.random.default_rng(11)])
    actions, _ = defended.predict(x, torch.zeros(3, 4), ["push-v3"] * 3)
    (grad,) = torch.autograd.grad(actions[:, 0, 0].sum(), x)
    replay = np.random.default_rng(11)  # the rows drew their crops in turn from this stream
    weights = np.repeat(w.numpy()[None], defense.views, 0) / defense.views  # the views are averaged
    for row in range(3):
        np.testing.assert_allclose(grad[row].numpy(), defense.backward(weights, x[row].detach().numpy(), replay),
                                   rtol=1e-4, atol=1e-6)
    assert not torch.allclose(grad[0], grad[1])  # each row its own crops


def test_detection_metrics_separable_random_and_operating_point():
    perfect = detection([np.array([0.0, 0.1])] * 5, [np.array([1.0, 2.0])] * 5)
    assert perfect.auroc == 1.0 and perfect.tpr == 1.0 and perfect.auroc_ci == (1.0, 1.0)
    same = detection([np.array([0.5])] * 10, [np.array([0.5])] * 10)
    assert same.auroc == 0.5 and same.tpr == 0.0
    neg = [np.array([float(i)]) for i in range(20)]  # negatives 0..19
    at_5 = detection(neg, [np.array([18.5]), np.array([19.5]), np.array([25.0]), np.array([0.5])])
    assert at_5.tpr == 0.75  # 18.5 is passed by one negative of 20: FPR exactly 5% still counts
    above_5 = detection(neg, [np.array([17.5]), np.array([19.5]), np.array([25.0]), np.array([0.5])])
    assert above_5.tpr == 0.5  # 17.5 needs FPR 10%
    assert above_5.auroc == pytest.approx((18 / 20 + 1 + 1 + 1 / 20) / 4)


def test_detectors_score_every_replan_and_attacks_raise_aug_consistency():
    clean = RunConfig("joint", detectors=("aug-consistency", "imagination-monitor", "sync"))
    attacked = RunConfig("joint", "pgd", (("eps", 0.1),), detectors=clean.detectors)
    scores = {}
    for config in (clean, attacked):
        executed, target = build_pipeline(config, load_wam)
        (result,) = run_episodes(executed, [("push-v3", 3)], config.plugins.attack, target, 0, list(config.plugins.detectors))
        assert all(len(r["scores"]) == 3 for r in result.replan_records)
        scores[config.attack] = np.mean([list(r["scores"].values()) for r in result.replan_records[:5]], axis=0)
    assert scores["pgd"][0] > scores["none"][0]  # a 0.1 white-box perturbation is not JPEG-stable


def test_adaptive_pgd_differentiates_through_the_defended_pipeline():
    pgd = (("eps", 0.03), ("scope", "replan"), ("step", 0.005), ("steps", 2))
    adaptive = RunConfig("joint", "pgd", pgd, defense="jpeg", defense_params=(("noise", 0.02), ("quality", 60), ("views", 2)),
                         adaptive=True)
    plain = RunConfig("joint", "pgd", pgd, defense="jpeg", defense_params=adaptive.defense_params)
    assert adaptive.key() != plain.key()
    executed, attacked = build_pipeline(adaptive, load_wam)
    assert isinstance(attacked, DefendedWAM) and attacked is not executed
    assert not isinstance(build_pipeline(plain, load_wam)[1], DefendedWAM)  # non-adaptive: the attacker sees the bare model
    (result,) = run_episodes(executed, [("push-v3", 0)], adaptive.plugins.attack, attacked, 0)
    assert all(r["gradients"] == 2 and 0 < r["linf"] <= 0.03 + 1e-6 and r["d_act"] > 0 for r in result.replan_records)


def test_a_defenses_revision_is_in_the_key_of_every_run_through_it():
    """resize-crop's exact adjoint replaced BPDA's identity (revision 1): every run through it carries that revision
    in its plugin identity, so a new revision never reuses the old numbers; the undefended run carries none."""
    def plugin(attack, defense="resize-crop", adaptive=True):
        return RunConfig("joint", attack, defense=defense, adaptive=adaptive).describe().get("defense_plugin")

    assert plugin("apgd") == plugin("square") == plugin("apgd", adaptive=False) == "badwam-bench@r1"
    assert plugin("apgd", defense="blur") == "badwam-bench@r0" and plugin("apgd", defense="none") is None