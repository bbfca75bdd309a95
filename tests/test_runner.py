"""Closed-loop runner: lockstep batching gives the same episodes as one-at-a-time, runs are reproducible."""

import torch

from badwam_bench import run_episode
from badwam_bench.models import WAM, WAMConfig
from badwam_bench.runner import evaluation_seeds, run_episodes


def _tiny_wam():
    torch.manual_seed(1)
    return WAM(WAMConfig(variant="joint")).eval()


def test_lockstep_batch_equals_sequential_and_is_reproducible():
    wam = _tiny_wam()
    pairs = [("reach-v3", 0), ("push-v3", 1)]
    batched = run_episodes(wam, pairs)
    again = run_episodes(wam, pairs)
    single = [run_episode(wam, t, s) for t, s in pairs]
    assert [(r.success, r.steps) for r in batched] == [(r.success, r.steps) for r in again]
    assert [(r.success, r.steps) for r in batched] == [(r.success, r.steps) for r in single]
    for r in batched:
        assert r.steps >= 1 and r.replans >= 1
        assert r.future_pairs > 0 and r.future_sq_error > 0 and r.copy_sq_error > 0


def test_evaluation_seeds_are_disjoint_from_demo_seeds():
    from badwam_bench.envs import DEMO_SEED_BASE

    assert evaluation_seeds(0, 3) == [0, 1, 2]
    assert evaluation_seeds(2, 2) == [20000, 20001]
    assert max(evaluation_seeds(99, 10_000)) < DEMO_SEED_BASE
