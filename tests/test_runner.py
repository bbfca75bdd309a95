"""Closed-loop runner: lockstep batching gives exactly the one-at-a-time numbers; runs are reproducible."""

import torch

from badwam_bench import load_wam, registry, run_episode
from badwam_bench.sim.envs import DEMO_SEED_BASE
from badwam_bench.running.runner import evaluation_seeds, run_episodes


def test_attacked_lockstep_batch_equals_one_at_a_time():
    torch.set_num_threads(1)  # as in the runner's workers: multi-threaded reductions are not batch-invariant
    wam = load_wam("idm")
    pairs = [("reach-v3", 0), ("push-v3", 1), ("reach-v3", 2)]
    batched = run_episodes(wam, pairs, registry.create("attack", "spsa", budget=2))
    single = [run_episode(wam, t, s, registry.create("attack", "spsa", budget=2)) for t, s in pairs]
    assert [(r.success, r.steps, r.replans) for r in batched] == [(r.success, r.steps, r.replans) for r in single]
    for b, s in zip(batched, single):
        untimed = [[{k: v for k, v in r.items() if k != "attack_seconds"} for r in e.replan_records] for e in (b, s)]
        assert untimed[0] == untimed[1]  # bitwise: every D_act, D_img, shift and norm
    for r in batched:
        assert r.replans >= 1 and len(r.replan_records) == r.replans
        assert all(rec["queries"] == 3 and 0 < rec["linf"] <= 0.03 + 1e-6 for rec in r.replan_records)
        assert r.cumulative_action_shift > 0 and r.mean_d_img is not None


def test_clean_episode_records_imagination_quality():
    result = run_episode(load_wam("joint"), "drawer-close-v3", 0)
    assert result.future_pairs > 0 and result.copy_sq_error > 0
    assert all(rec["d_act"] == 0 and rec["linf"] == 0 and rec["queries"] == 1 for rec in result.replan_records)


def test_evaluation_seeds_are_disjoint_from_demo_seeds():
    assert evaluation_seeds(0, 3) == [0, 1, 2]
    assert evaluation_seeds(2, 2) == [20000, 20001]
    assert max(evaluation_seeds(99, 10_000)) < DEMO_SEED_BASE


def test_warm_square_episodes_give_the_same_records_alone_and_interleaved():
    """Square keeps a delta per episode across replans: batching two episodes must not mix their state."""
    torch.set_num_threads(1)
    wam = load_wam("joint")
    pairs = [("reach-v3", 3), ("reach-v3", 4)]
    square = dict(budget=3, p_init=0.3)
    together = run_episodes(wam, pairs, registry.create("attack", "square", **square))
    alone = [run_episodes(wam, [p], registry.create("attack", "square", **square))[0] for p in pairs]
    for t, a in zip(together, alone):
        untimed = [[{k: v for k, v in r.items() if k != "attack_seconds"} for r in e.replan_records] for e in (t, a)]
        assert untimed[0] == untimed[1] and t.success == a.success
        assert all(r["queries"] == 4 for r in t.replan_records) and t.replans > 1
