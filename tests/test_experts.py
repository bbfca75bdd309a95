"""The demo experts: Meta-World's policies, the peg-insert-side fix that keeps carrying consistent,
and the reach fix that aims the point success is measured on."""

import numpy as np
from metaworld.policies import ENV_POLICY_MAP

from badwam_bench.sim.demos import EXECUTION_NOISE
from badwam_bench.sim.envs import DEMO_SEED_BASE, Episode
from badwam_bench.sim.experts import (
    CARRY_GAP,
    HELD_GRIPPER,
    OFF_TABLE_Z,
    TCP_BELOW_HAND,
    expert_policy,
    expert_version,
)

PEG = "peg-insert-side-v3"
REACH = "reach-v3"


def _held(obs: np.ndarray) -> bool:
    """The peg is in the closed gripper and off the table (obs: gripper at 3, peg centre at 4:7)."""
    return obs[3] < HELD_GRIPPER and obs[6] > OFF_TABLE_Z


def _rollout(task: str, seed: int, stock: bool) -> tuple[bool, list[np.ndarray], list[np.ndarray]]:
    """Roll the expert out as demo collection does (noisy execution, clean labels), without rendering."""
    policy = ENV_POLICY_MAP[task]() if stock else expert_policy(task)
    rng = np.random.default_rng([seed, 7])
    observations, labels = [], []
    with Episode(task, seed) as ep:
        while not ep.done:
            label = np.clip(policy.get_action(ep.raw_obs), -1, 1)
            observations.append(ep.raw_obs.copy())
            labels.append(label)
            ep.step(label + rng.normal(0, EXECUTION_NOISE, size=label.shape))
        return ep.success, observations, labels


def test_peg_expert_carries_without_regrasping_and_matches_stock_elsewhere():
    stock = ENV_POLICY_MAP[PEG]()
    for seed in range(DEMO_SEED_BASE, DEMO_SEED_BASE + 6):
        success, observations, labels = _rollout(PEG, seed, stock=False)
        assert success, seed
        held = [o for o in observations if _held(o)]
        assert held, seed
        assert max(abs(o[2] - o[6]) for o in held) < CARRY_GAP  # the carry tolerance is never exceeded ...
        for o, label in zip(observations, labels):
            if not _held(o):  # ... and before the peg is held it is the stock expert
                assert np.allclose(label, np.clip(stock.get_action(o), -1, 1)), seed


def test_stock_peg_expert_labels_go_down_while_carrying():
    """The flaw the fix removes: the stock expert asks to return to a peg it is already holding."""
    regrasps = 0
    for seed in range(DEMO_SEED_BASE, DEMO_SEED_BASE + 6):
        _, observations, labels = _rollout(PEG, seed, stock=True)
        regrasps += sum(1 for o, a in zip(observations, labels)
                        if _held(o) and abs(o[2] - o[6]) > 0.025 and a[2] < 0)
    assert regrasps > 0


def test_reach_expert_brings_the_tool_centre_point_onto_the_goal():
    """Success is scored on the tool centre point, TCP_BELOW_HAND under the observed hand: aim that."""
    stock, fixed = ENV_POLICY_MAP[REACH](), expert_policy(REACH)
    for seed in range(DEMO_SEED_BASE, DEMO_SEED_BASE + 4):
        with Episode(REACH, seed) as ep:
            goal = ep.privileged[3:].astype(np.float64)
            assert np.allclose(ep.raw_obs[:3] - ep._env.tcp_center, [0, 0, TCP_BELOW_HAND], atol=1e-3)
            raised = ep.raw_obs.copy()
            raised[-3:] += [0.0, 0.0, TCP_BELOW_HAND]
            assert np.allclose(fixed.get_action(ep.raw_obs)[:3], stock.get_action(raised)[:3])
            while not ep.done:  # noise-free: the expert alone must finish the episode
                ep.step(np.clip(fixed.get_action(ep.raw_obs), -1, 1))
            assert ep.success, seed
            assert np.linalg.norm(ep._env.tcp_center - goal) <= 0.05


def test_every_other_task_uses_the_stock_expert():
    assert expert_version(PEG) == "PegInsertSideCarryPolicy-1"
    assert expert_version(REACH) == "ReachToolCentrePolicy-1"
    assert expert_version("push-v3") == "stock"
    assert type(expert_policy("push-v3")) is ENV_POLICY_MAP["push-v3"]
