"""Episodes: reproducible per-seed placement, frame format, validation."""

import subprocess
import sys

import numpy as np
import pytest

from badwam_bench.sim.envs import MT10, MT50, STEP_LIMIT, Episode, resolve_tasks
from badwam_bench.errors import BadInputError


def test_same_seed_same_scene_and_frames():
    with Episode("push-v3", 3) as a, Episode("push-v3", 3) as b:
        assert np.array_equal(a.privileged, b.privileged)
        assert np.array_equal(a.render(), b.render())


def test_first_frames_of_fresh_instances_are_identical():
    # Meta-World leaves goal-site positions stale after reset; without the forward pass in Episode
    # this differed between instances in about one episode of five.
    for seed in range(10):
        with Episode("push-v3", seed) as a:
            first = a.render_uint8()
        with Episode("push-v3", seed) as b:
            assert np.array_equal(first, b.render_uint8())


def test_placement_varies_with_seed():
    layouts = set()
    for seed in range(4):
        with Episode("reach-v3", seed) as ep:
            layouts.add(tuple(np.round(ep.privileged, 4)))
    assert len(layouts) == 4


def test_frames_are_float_views_in_unit_range():
    with Episode("drawer-open-v3", 0) as ep:
        frames = ep.render()
    assert frames.shape == (2, 3, 64, 64) and frames.dtype == np.float32
    assert 0.0 <= frames.min() and frames.max() <= 1.0 and frames.std() > 0.05


def test_episode_ends_at_step_limit():
    with Episode("reach-v3", 0, max_steps=5) as ep:
        for _ in range(10):
            ep.step(np.zeros(4))
        assert ep.done and ep.steps == 5 and not ep.success


def test_suites_and_validation():
    assert resolve_tasks("mt10") == MT10 and len(MT10) == 10 and len(resolve_tasks("mt50")) == 50
    assert resolve_tasks("reach-v3,push-v3") == ("reach-v3", "push-v3")
    assert set(MT10) <= set(MT50) and STEP_LIMIT["mt10"] == 200
    with pytest.raises(BadInputError, match="unknown task 'reach-v2'"):
        resolve_tasks("reach-v2")
    with pytest.raises(BadInputError, match="unknown task"):
        Episode("nope", 0)


def _trace(ep: Episode, steps: int = 12) -> list[np.ndarray]:
    actions = np.random.default_rng(0).uniform(-1, 1, size=(steps, 4))
    out = [ep.render_uint8(), ep.obs.copy()]
    for a in actions:
        ep.step(a)
        out.append(ep.obs.copy())
    return out + [ep.render_uint8()]


def test_a_reused_simulator_replays_a_fresh_episode_exactly():
    # Episodes hand their simulator and renderer to the next episode of the task; a scene must not
    # depend on what the simulator ran before. basketball-v3 is used by no other test in this process.
    with Episode("basketball-v3", 1) as first:
        fresh = _trace(first)
        env = first._env
    with Episode("basketball-v3", 2) as other:
        assert other._env is env
        _trace(other, steps=30)
    with Episode("basketball-v3", 1) as again:
        assert again._env is env
        replay = _trace(again)
    assert all(np.array_equal(x, y) for x, y in zip(fresh, replay))


PEAK_CHILD = """
import sys
from badwam_bench.sim import envs
envs.IDLE_SLACK = int(sys.argv[2])
for task in envs.MT10[: int(sys.argv[1])]:
    episodes = [envs.Episode(task, seed) for seed in range(2)]
    for ep in episodes:
        ep.render_uint8()
    for ep in episodes:
        ep.close()
print(next(int(line.split()[1]) for line in open("/proc/self/status") if line.startswith("VmHWM:")))
"""
"""The child's own peak resident memory in KiB: VmHWM belongs to the memory the child's program mapped, while
``ru_maxrss`` also holds the RSS the child was forked with (a test process that grew made every child as big)."""


def _peak_kib(tasks: int, slack: int) -> int:
    proc = subprocess.run([sys.executable, "-c", PEAK_CHILD, str(tasks), str(slack)], capture_output=True, text=True,
                          check=True)
    return int(proc.stdout.split()[-1])


def test_memory_does_not_grow_with_the_number_of_tasks():
    # A 2-wide lockstep over 3 tasks in turn: keeping every task's simulators (an unbounded slack, the
    # old policy) grows by 4 simulators of ~150 MB; the shipped policy keeps at most 2 at a time.
    one, three = _peak_kib(1, 0), _peak_kib(3, 0)
    kept = _peak_kib(3, 10**9)
    assert three - one < 0.25 * (kept - one), (one, three, kept)
