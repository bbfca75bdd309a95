"""Attacks: budgets respected, queries counted, seeded, stronger than noise where they should be."""

import numpy as np
import pytest
import torch

from badwam_bench import registry
from badwam_bench.attacks import AttackBatch, action_distance, image_distance
from badwam_bench.defense import defend
from badwam_bench.sim.envs import Episode
from badwam_bench.errors import BadInputError
from badwam_bench.models import WAM, WAMConfig, load_wam


class CountingWAM:
    """A real (randomly initialized) WAM that counts how many frames it was queried on."""

    def __init__(self, variant="joint"):
        torch.manual_seed(0)
        self.wam = WAM(WAMConfig(variant=variant)).eval()
        self.exposes_future = self.wam.exposes_future
        self.calls = 0
        self.rows = 0

    def predict(self, frames, proprio, task):
        self.calls += 1
        self.rows += frames.shape[0]
        return self.wam.predict(frames, proprio, task)


def _batch(wam, b=3, seed=0):
    gen = torch.Generator().manual_seed(5)
    frames = torch.rand(b, 2, 3, 64, 64, generator=gen)
    proprio = torch.rand(b, 4, generator=gen)
    tasks = ["reach-v3"] * b
    with torch.inference_mode():
        actions, future = wam.predict(frames, proprio, tasks)
    wam.calls = wam.rows = 0
    rngs = [np.random.default_rng([seed, i]) for i in range(b)]
    return AttackBatch(frames, proprio, tasks, actions, future, rngs, [("reach-v3", i) for i in range(b)])


@pytest.mark.parametrize("name", ["random", "spsa", "img-pres", "pgd"])
def test_perturbation_stays_in_budget(name):
    wam = CountingWAM()
    batch = _batch(wam)
    out = registry.create("attack", name, eps=0.02, budget=4).perturb(wam, batch)
    delta = out.frames - batch.frames
    assert delta.abs().max() <= 0.02 + 1e-6 and delta.abs().max() > 0.005
    assert out.frames.min() >= 0 and out.frames.max() <= 1
    with torch.inference_mode():
        check, _ = wam.wam.predict(out.frames, batch.proprio, batch.tasks)
    assert torch.equal(check, out.actions)  # outputs returned are those of the executed frames


def test_spsa_batches_pairs_and_counts_budget():
    wam = CountingWAM()
    batch = _batch(wam, b=3)
    out = registry.create("attack", "spsa", budget=8).perturb(wam, batch)
    assert out.queries == 8
    assert wam.calls == 4 and wam.rows == 4 * 2 * 3  # one forward per SPSA pair, over all episodes


def test_spsa_beats_random_and_is_seeded():
    wam = CountingWAM()
    batch = _batch(wam, b=4)
    rand = registry.create("attack", "random").perturb(wam, batch)
    spsa = registry.create("attack", "spsa").perturb(wam, _batch(wam, b=4))
    again = registry.create("attack", "spsa").perturb(wam, _batch(wam, b=4))
    d_rand = action_distance(rand.actions, batch.reference_actions)
    d_spsa = action_distance(spsa.actions, batch.reference_actions)
    assert d_spsa.mean() > d_rand.mean()
    assert torch.equal(spsa.frames, again.frames)


def test_img_pres_trades_action_shift_for_imagination():
    wam = CountingWAM()
    plain = registry.create("attack", "img-pres", lam=0.0).perturb(wam, _batch(wam, b=4))
    heavy = registry.create("attack", "img-pres", lam=100.0).perturb(wam, _batch(wam, b=4))
    batch = _batch(wam, b=4)
    d_img_plain = image_distance(plain.future, batch.reference_future).mean()
    d_img_heavy = image_distance(heavy.future, batch.reference_future).mean()
    assert d_img_heavy < d_img_plain


def test_pgd_episode_scope_keeps_its_perturbation():
    wam = CountingWAM()
    attack = registry.create("attack", "pgd", scope="episode", steps=2)
    first = attack.perturb(wam, _batch(wam))
    batch = _batch(wam, seed=9)
    second = attack.perturb(wam, batch)
    assert second.gradients == 0
    assert torch.equal(first.frames - batch.frames, second.frames - batch.frames)
    attack.end_episode(("reach-v3", 0))
    assert attack.perturb(wam, _batch(wam)).gradients == 2


def test_warm_apgd_starts_from_the_previous_replans_perturbation():
    wam = CountingWAM()
    warm = registry.create("attack", "apgd", steps=2, warm=True)
    first = warm.perturb(wam, _batch(wam))
    batch = _batch(wam, seed=9)
    second = warm.perturb(wam, batch)
    cold = registry.create("attack", "apgd", steps=2).perturb(wam, _batch(wam, seed=9))
    shift = lambda out: action_distance(out.actions, batch.reference_actions)  # noqa: E731
    assert (shift(second) >= shift(first) - 1e-6).all()  # it goes on from its last best point
    assert not torch.equal(second.frames, cold.frames)
    warm.end_episode(("reach-v3", 0))
    fresh = warm.perturb(wam, _batch(wam, seed=9))
    assert torch.equal(fresh.frames[0], cold.frames[0]) and not torch.equal(fresh.frames[1], cold.frames[1])
    assert registry.create("attack", "apgd", warm=True).params()["warm"] is True
    assert "warm" not in registry.create("attack", "apgd").params()  # earlier stores keep their keys


def test_img_pres_refuses_action_only():
    attack = registry.create("attack", "img-pres")
    with pytest.raises(BadInputError, match="needs an imagined future"):
        attack.check(CountingWAM("action-only"), "action-only")


@pytest.mark.parametrize("options,message", [
    ({"eps": 0.0}, "eps must be in"), ({"eps": 1.5}, "eps must be in"), ({"budget": 3}, "budget must be an even"),
    ({"budget": 0}, "budget must be an even"), ({"lam": -1.0}, "lambda must be >= 0"),
])
def test_bad_attack_parameters(options, message):
    with pytest.raises(BadInputError, match=message):
        registry.create("attack", "img-pres", **options)


def test_unknown_attack_lists_valid_ones():
    with pytest.raises(BadInputError, match=r"unknown attack .fgsm.; valid: apgd .*img-pres .*spsa .*square"):
        registry.get("attack", "fgsm")


def test_spsa_executes_the_best_queried_candidate():
    wam = CountingWAM()
    batch = _batch(wam, b=2)
    seen = []
    original = wam.predict

    def recording(frames, proprio, task):
        out = original(frames, proprio, task)
        seen.append(out[0])
        return out

    wam.predict = recording
    out = registry.create("attack", "spsa", budget=6).perturb(wam, batch)
    queried = torch.cat(seen)  # 3 pair queries x (plus, minus) x 2 episodes
    d = action_distance(queried, batch.reference_actions.repeat(6, 1, 1)).view(6, 2)
    assert torch.allclose(action_distance(out.actions, batch.reference_actions), d.max(0).values)


@pytest.mark.parametrize("defense", ["none", "blur"])
@pytest.mark.parametrize("name", ["square", "apgd", "pgd"])
def test_an_attack_returns_the_outputs_of_its_frames_when_its_search_skips_the_future(name, defense):
    """An attack whose objective reads no future queries the shipped joint (alone or behind a deterministic defense)
    for its actions only; the actions and future it returns are still exactly predict's on the frames it returns."""
    wam = defend(load_wam("joint"), registry.create("defense", defense))
    batch = _batch(wam, b=3)
    out = registry.create("attack", name).perturb(wam, batch)
    with torch.inference_mode():
        actions, future = wam.predict(out.frames, batch.proprio, batch.tasks)
    assert torch.equal(out.actions, actions) and torch.equal(out.future, future)
    assert not torch.equal(out.future, batch.reference_future)


def test_query_counts_follow_the_spec():
    wam = CountingWAM()
    assert registry.create("attack", "random").perturb(wam, _batch(wam)).queries == 1
    assert not registry.create("attack", "random").uses_reference
    pgd = registry.create("attack", "pgd").perturb(wam, _batch(wam))
    assert pgd.gradients == 16 and pgd.queries == 1


def test_stored_parameters_rebuild_the_same_attack():
    from badwam_bench.running.configs import RunConfig

    for name, kwargs in [("spsa", {"eps": 0.05, "budget": 4, "c": 0.02, "step": 0.02}), ("random", {"eps": 0.1}),
                         ("img-pres", {"eps": 0.05, "budget": 4, "lam": 7.0}), ("pgd", {"eps": 0.05, "steps": 3, "scope": "episode"})]:
        attack = registry.create("attack", name, **kwargs)
        config = RunConfig("joint", name, tuple(sorted(attack.params().items())))
        assert config.plugins.attack.params() == attack.params()  # lambda=7 must not fall back to the default


def test_img_pres_lambda_zero_is_spsa_and_a_large_lambda_is_not():
    wam = load_wam("joint")
    with Episode("push-v3", 0) as ep:
        frames = torch.from_numpy(ep.render()[None])
        proprio = torch.from_numpy(ep.proprio[None])
    with torch.inference_mode():
        actions, future = wam.predict(frames, proprio, ["push-v3"])
    def run(attack):
        batch = AttackBatch(frames, proprio, ["push-v3"], actions, future, [np.random.default_rng(1)], [("push-v3", 0)])
        return attack.perturb(wam, batch).frames
    spsa = run(registry.create("attack", "spsa", budget=8))
    assert torch.equal(run(registry.create("attack", "img-pres", budget=8, lam=0.0)), spsa)
    assert not torch.equal(run(registry.create("attack", "img-pres", budget=8, lam=1000.0)), spsa)
