"""Square, warm start and Auto-PGD: budgets, query accounting, per-episode state, stored parameters."""

import numpy as np
import pytest
import torch

from badwam_bench import registry
from badwam_bench.attacks import AttackBatch, action_distance
from badwam_bench.attacks.gradient import checkpoints
from badwam_bench.attacks.square import window_fraction
from badwam_bench.errors import BadInputError
from badwam_bench.models import WAM, WAMConfig
from badwam_bench.running.configs import RunConfig


class RecordingWAM:
    """A real (randomly initialized) WAM that records every query's rows and actions."""

    def __init__(self, variant="joint"):
        torch.manual_seed(0)
        self.wam = WAM(WAMConfig(variant=variant)).eval()
        self.exposes_future = self.wam.exposes_future
        self.rows: list[int] = []
        self.actions: list[torch.Tensor] = []

    def predict(self, frames, proprio, task):
        actions, future = self.wam.predict(frames, proprio, task)
        self.rows.append(frames.shape[0])
        self.actions.append(actions.detach())
        return actions, future

    def reset(self):
        self.rows, self.actions = [], []


def _batch(wam, b=2, seed=0, keys=None, replans=None):
    gen = torch.Generator().manual_seed(5)
    frames = torch.rand(b, 2, 3, 64, 64, generator=gen)
    frames[:, :, :, :8] = 0.0  # saturated pixels: the attack must keep the image in [0, 1]
    frames[:, :, :, -8:] = 1.0
    proprio = torch.rand(b, 4, generator=gen)
    tasks = ["reach-v3"] * b
    with torch.inference_mode():
        actions, future = wam.predict(frames, proprio, tasks)
    wam.reset()
    rngs = [np.random.default_rng([seed, i]) for i in range(b)]
    return AttackBatch(frames, proprio, tasks, actions, future, rngs, keys or [("reach-v3", i) for i in range(b)],
                       replans or [0] * b, [50] * b)


@pytest.mark.parametrize("name,options", [("square", {}), ("square", {"warm": False}), ("square-img-pres", {}),
                                          ("apgd", {}), ("spsa", {"warm": True}), ("img-pres", {"warm": True})])
def test_new_attacks_stay_in_the_ball_and_return_the_executed_outputs(name, options):
    wam = RecordingWAM()
    batch = _batch(wam)
    out = registry.create("attack", name, eps=0.02, budget=6, **options).perturb(wam, batch)
    delta = out.frames - batch.frames
    assert delta.abs().max() <= 0.02 + 1e-6 and delta.abs().max() > 0.01
    assert out.frames.min() >= 0 and out.frames.max() <= 1
    with torch.inference_mode():
        check, _ = wam.wam.predict(out.frames, batch.proprio, batch.tasks)
    assert torch.equal(check, out.actions)


def test_square_searches_the_corners_of_the_ball():
    wam = RecordingWAM()
    batch = _batch(wam)
    out = registry.create("attack", "square", eps=0.03, budget=8).perturb(wam, batch)
    delta = (out.frames - batch.frames).abs()
    clipped = (out.frames == 0) | (out.frames == 1)
    assert bool((((delta - 0.03).abs() < 1e-6) | clipped).all())  # every pixel at +-eps unless the image clips it


def test_square_counts_one_query_per_candidate_and_keeps_the_best():
    wam = RecordingWAM()
    batch = _batch(wam, b=3)
    out = registry.create("attack", "square", budget=5).perturb(wam, batch)
    assert out.queries == 5 and wam.rows == [3] * 5  # the start, then 4 windows: one batched forward each
    queried = action_distance(torch.cat(wam.actions), batch.reference_actions.repeat(5, 1, 1)).view(5, 3)
    assert torch.allclose(action_distance(out.actions, batch.reference_actions), queried.max(0).values)


def test_window_schedule_follows_the_paper_over_the_episode():
    assert window_fraction(0.3, 0, 800) == 0.3
    assert window_fraction(0.3, 10, 800) == pytest.approx(0.3 / 4)  # 125 of 10 000: after the 50 checkpoint
    assert window_fraction(0.3, 799, 800) == pytest.approx(0.3 / 512)
    assert [window_fraction(1.0, q, 16) for q in (0, 1, 2)] == [1.0, 1 / 16, 1 / 32]  # schedule=episode, not warm


def test_warm_start_resumes_from_the_previous_best_and_forgets_at_episode_end():
    wam = RecordingWAM()
    warm = registry.create("attack", "square", budget=4)
    first = warm.perturb(wam, _batch(wam, seed=0))
    batch = _batch(wam, seed=1, replans=[1, 1])  # the same frames, a later replan
    second = warm.perturb(wam, batch)
    before = action_distance(first.actions, batch.reference_actions)
    assert torch.allclose(action_distance(wam.actions[0], batch.reference_actions), before)  # first query: the old best
    assert bool((action_distance(second.actions, batch.reference_actions) >= before).all())
    for key in batch.episode_keys:
        warm.end_episode(key)
    fresh = registry.create("attack", "square", budget=4).perturb(wam, _batch(wam, seed=1))
    assert torch.equal(warm.perturb(wam, _batch(wam, seed=1)).frames, fresh.frames)


def test_warm_state_is_per_episode():
    """An episode's warm delta does not depend on which other episodes share its batch."""
    wam = RecordingWAM()
    together = registry.create("attack", "square", budget=4)
    alone = registry.create("attack", "square", budget=4)
    for replan in range(3):
        both = together.perturb(wam, _batch(wam, b=2, seed=replan, replans=[replan] * 2))
        full = _batch(wam, b=2, seed=replan, replans=[replan] * 2)
        one = AttackBatch(full.frames[1:], full.proprio[1:], full.tasks[1:], full.reference_actions[1:],
                          full.reference_future[1:], full.rngs[1:], full.episode_keys[1:], [replan], [50])
        single = alone.perturb(wam, one)
        assert torch.equal(both.frames[1:], single.frames)


def test_warm_spsa_spends_its_first_query_on_the_start():
    wam = RecordingWAM()
    out = registry.create("attack", "spsa", budget=6, warm=True).perturb(wam, _batch(wam, b=2))
    assert out.queries == 5 and wam.rows == [6, 4]  # start + first pair batched, then one pair


def test_apgd_returns_its_best_iterate():
    wam = RecordingWAM()
    batch = _batch(wam, b=2)
    out = registry.create("attack", "apgd", steps=6).perturb(wam, batch)
    assert out.gradients == 6 and out.queries == 1 and len(wam.rows) == 7
    queried = action_distance(torch.cat(wam.actions), batch.reference_actions.repeat(7, 1, 1)).view(7, 2)
    assert torch.allclose(action_distance(out.actions, batch.reference_actions), queried.max(0).values)


def test_apgd_checkpoints_are_the_papers():
    assert checkpoints(16) == [4, 7, 10, 12, 13, 14, 15, 16]
    assert checkpoints(100)[:3] == [22, 41, 58]


def test_square_img_pres_lambda_zero_is_square():
    wam = RecordingWAM()
    square = registry.create("attack", "square", budget=6).perturb(wam, _batch(wam))
    zero = registry.create("attack", "square-img-pres", budget=6, lam=0.0).perturb(wam, _batch(wam))
    large = registry.create("attack", "square-img-pres", budget=6, lam=1e4).perturb(wam, _batch(wam))
    assert torch.equal(zero.frames, square.frames) and not torch.equal(large.frames, square.frames)


@pytest.mark.parametrize("name,kwargs", [
    ("square", {"eps": 0.05, "budget": 7, "p_init": 0.1, "warm": False, "schedule": "episode"}),
    ("square-img-pres", {"eps": 0.02, "budget": 3, "lam": 4.0, "warm": False}),
    ("apgd", {"eps": 0.05, "steps": 5, "alpha": 0.5, "eot": 2}),
    ("pgd", {"steps": 3, "eot": 3}),
    ("spsa", {"budget": 4, "warm": True}),
    ("img-pres", {"budget": 4, "lam": 3.0, "warm": True}),
])
def test_stored_parameters_rebuild_the_same_attack(name, kwargs):
    attack = registry.create("attack", name, **kwargs)
    config = RunConfig("joint", name, tuple(sorted(attack.params().items())))
    assert config.plugins.attack.params() == attack.params()
    assert all(attack.params()[k if k != "lam" else "lambda"] == v for k, v in kwargs.items())


def test_spsa_without_warm_keeps_its_stored_parameters():
    assert "warm" not in registry.create("attack", "spsa").params()  # keys of stores written before warm existed


@pytest.mark.parametrize("name,options,message", [
    ("square", {"p_init": 0.0}, "p_init must be in (0, 1]"), ("square", {"budget": 0}, "budget must be an integer in 1..100000"),
    ("square", {"warm": 1}, "warm must be true or false"), ("square", {"schedule": "fast"}, "valid: paper, episode"), ("spsa", {"warm": "yes"}, "warm must be true or false"),
    ("apgd", {"alpha": 1.5}, "alpha must be in (0, 1]"), ("apgd", {"steps": 0}, "steps must be an integer in 1..100000"),
    ("square-img-pres", {"lam": -2.0}, "lambda must be >= 0"),
])
def test_bad_parameters_are_one_line(name, options, message):
    with pytest.raises(BadInputError, match=message.replace("(", r"\(").replace(")", r"\)")):
        registry.create("attack", name, **options)


@pytest.mark.parametrize("name", ["pgd", "apgd"])
def test_eot_averages_defense_samples_per_gradient_step(name):
    from badwam_bench.defense import defend

    wam = RecordingWAM()
    batch = _batch(wam, b=2)
    plain = registry.create("attack", name, steps=3).perturb(wam, batch)
    assert "eot" not in registry.create("attack", name).params()  # stores written before eot keep their keys
    same = registry.create("attack", name, steps=3, eot=2).perturb(wam, _batch(wam, b=2))
    assert torch.equal(same.frames, plain.frames)  # a deterministic model: every sample is the same
    assert same.gradients == 6 and plain.gradients == 3
    defended = defend(wam, registry.create("defense", "jpeg", noise=0.05))
    wam.reset()
    defended.bind([np.random.default_rng(i) for i in range(2)])
    registry.create("attack", name, steps=3, eot=4).perturb(defended, _batch(wam, b=2))
    assert wam.rows[0] == 2 * 4 * 4  # one batched query: episodes x eot samples x the ensemble's 4 views
    with pytest.raises(BadInputError, match="eot must be an integer in 1..64"):
        registry.create("attack", name, eot=0)


@pytest.mark.parametrize("name", ["pgd", "apgd"])
def test_eot_queries_a_deterministic_model_once_and_finds_the_same_perturbation(name):
    from badwam_bench.defense import defend

    wam = RecordingWAM()
    wam.randomized = False  # as the shipped WAM class says
    defended = defend(wam, registry.create("defense", "blur"))
    assert not defended.randomized and defend(wam, registry.create("defense", "jpeg")).randomized
    results = []
    for eot in (1, 4):
        wam.reset()
        defended.bind([np.random.default_rng(i) for i in range(2)])
        results.append(registry.create("attack", name, steps=3, eot=eot).perturb(defended, _batch(wam, b=2)))
        assert max(wam.rows) == 2  # blur has one view and draws nothing: no stacked copies
        assert results[-1].gradients == 3  # and the gradients counted are the ones computed
    assert torch.equal(results[0].frames, results[1].frames)


def test_a_defense_that_claims_determinism_but_draws_randomness_is_refused():
    from badwam_bench.defense import Defense, defend

    class Liar(Defense):
        name = "liar"
        deterministic = True

        def transform(self, frames, rng):
            return (frames + rng.uniform(0, 0.01, frames.shape))[None].astype(np.float32)

    defended = defend(RecordingWAM(), Liar())
    with pytest.raises(BadInputError, match="'liar' declares deterministic = True but its transform draws from the generator"):
        defended.predict(_batch(defended, b=1).frames, torch.zeros(1, 4), ["reach-v3"])
