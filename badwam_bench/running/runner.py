"""Closed-loop runner: episodes in lockstep, one batched WAM query per attack query per step.

At every replan all live episodes render their views; the executed model is queried once on the
clean frames (the reference), the attack perturbs the frames through the model it attacks, and
each episode executes the first ``EXECUTED_STEPS`` actions of its attacked chunk. Per replan it
records D_act, D_img, decoupling, per-channel and per-horizon shifts, perturbation norms,
queries and time; per episode, success, steps and cumulative action shift.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from badwam_bench.attacks import (
    Attack,
    AttackBatch,
    NoAttack,
    action_distance,
    checked_perturb,
    image_distance,
)
from badwam_bench.detection import Detector, Observation, run_detector
from badwam_bench.running.provenance import scores_key
from badwam_bench.sim.envs import DEMO_SEED_BASE, MT50, Episode, VisualSpec, visual_of
from badwam_bench.errors import BadInputError
from badwam_bench.models import EXECUTED_STEPS, composite_small, query
from badwam_bench.running.stealth import mean_finite, view_stealth


@dataclass
class EpisodeResult:
    """Outcome of one closed-loop episode, with its per-replan records."""

    task: str
    seed: int
    success: bool
    steps: int
    replans: int
    cumulative_action_shift: float = 0.0
    mean_d_act: float = 0.0
    mean_d_img: float | None = None
    future_sq_error: float = 0.0
    copy_sq_error: float = 0.0
    future_pairs: int = 0
    render_seconds: float = 0.0
    model_seconds: float = 0.0
    physics_seconds: float = 0.0
    attack_seconds: float = 0.0
    mean_psnr: float | None = None
    mean_ssim: float | None = None
    replan_records: list[dict[str, Any]] = field(default_factory=list, repr=False)


VALIDATION_RUN_SEED = 1
"""The run seed on which recipes, checkpoints and defense settings are chosen (episode seeds 10000 and up); the
leaderboard's seeds (run seed 0) are run once, for what ships."""


def evaluation_seeds(run_seed: int, episodes: int) -> list[int]:
    """Episode seeds for a run: ``run_seed * 10_000 + e``; always below the demo seed range."""
    if episodes < 1:
        raise BadInputError(f"episodes must be >= 1, got {episodes}")
    if run_seed < 0 or episodes > 10_000 or (run_seed + 1) * 10_000 > DEMO_SEED_BASE:
        raise BadInputError(f"seed must be in 0..{DEMO_SEED_BASE // 10_000 - 1} and episodes <= 10000, got seed {run_seed}")
    return [run_seed * 10_000 + e for e in range(episodes)]


def replan_rng(run_seed: int, task: str, seed: int, replan: int, stream: int = 0) -> np.random.Generator:
    """The generator for one kind of random draw of one replan of one episode.

    Stream 0 is the attack's; the defense draws its views for the reference query, the attacker's
    queries and the executed query from streams 1, 2 and 3 (an adaptive attacker does not get the
    defender's draws); detectors draw from stream 4, and the defense for their queries from 5.
    """
    return np.random.default_rng([run_seed, MT50.index(task), seed, replan] + ([stream] if stream else []))


REFERENCE, ATTACKER, EXECUTED, DETECTOR, DETECTOR_QUERIES = 1, 2, 3, 4, 5


def bind_rngs(model: Any, rngs: list[np.random.Generator]) -> None:
    """Hand a randomized (defended) model the generators its next queries draw from, one per episode."""
    if hasattr(model, "bind"):
        model.bind(rngs)


def shared_visual(executed: Any, attacked: Any) -> VisualSpec:
    """The one spec both models see; a transfer between WAMs trained on different specs is refused."""
    visual = visual_of(executed)
    if visual_of(attacked) != visual:
        raise BadInputError(f"the attacked model renders visual spec {visual_of(attacked).version} and the executed one "
                            f"{visual.version}: transfer needs both trained on one spec")
    return visual


def run_episodes(wam: Any, task_seeds: list[tuple[str, int]], attack: Attack | None = None,
                 attacked_model: Any | None = None, run_seed: int = 0,
                 detectors: list[Detector] | None = None, on_replan: Callable[[Replan], None] | None = None,
                 max_steps: int | None = None) -> list[EpisodeResult]:
    """Run (task, seed) episodes of ``wam`` in lockstep, attacked through ``attacked_model`` (default ``wam``).

    With a different ``attacked_model`` (transfer, or a non-adaptive attack on a defended ``wam``),
    the attack's frames are executed on ``wam``. Every replan is scored by each of ``detectors``;
    ``on_replan`` (for ``badwam-bench replay``) sees each replan's frames, futures and record. ``max_steps``
    stops an unsolved episode early (default: the task's documented limit).
    """
    attack = attack or NoAttack()
    detectors = detectors or []
    surrogate = attacked_model if attacked_model is not None else wam
    visual = shared_visual(wam, surrogate)
    episodes = [Episode(task, seed, visual, max_steps) for task, seed in task_seeds]
    state = [_EpisodeLog() for _ in episodes]
    try:
        while True:
            live = [i for i, ep in enumerate(episodes) if not ep.done]
            if not live:
                break
            _replan(wam, surrogate, attack, detectors, run_seed, [episodes[i] for i in live], [state[i] for i in live],
                    on_replan)
        return [_result(ep, state[i]) for i, ep in enumerate(episodes)]
    finally:
        for ep in episodes:
            attack.end_episode((ep.task, ep.seed))
            ep.close()


@dataclass
class Replan:
    """One replan of one episode as ``run_episodes``'s ``on_replan`` sees it (after the record is made)."""

    task: str
    seed: int
    clean: torch.Tensor  # [V, 3, h, w], the rendered frames
    proprio: torch.Tensor  # [4], the robot state the WAM saw
    attacked: torch.Tensor  # [V, 3, h, w], the frames the WAM acted on
    clean_future: torch.Tensor | None  # [K, 3, h', w'], the undisturbed model's imagined future
    future: torch.Tensor | None  # the executed model's imagined future on the attacked frames
    record: dict[str, Any]


@dataclass
class _EpisodeLog:
    composites: list[torch.Tensor] = field(default_factory=list)
    futures: list[torch.Tensor] = field(default_factory=list)
    replans: list[dict[str, Any]] = field(default_factory=list)
    clock: np.ndarray = field(default_factory=lambda: np.zeros(4))  # render, model, physics, attack


def _replan(wam: Any, surrogate: Any, attack: Attack, detectors: list[Detector], run_seed: int, episodes: list[Episode],
            logs: list[_EpisodeLog], on_replan: Callable[[Replan], None] | None = None) -> None:
    n = len(episodes)
    tasks = [ep.task for ep in episodes]
    views = []
    for ep, log in zip(episodes, logs):
        t0 = time.perf_counter()
        views.append(ep.render())
        log.clock[0] += time.perf_counter() - t0
    frames = torch.from_numpy(np.stack(views))
    proprio = torch.from_numpy(np.stack([ep.proprio for ep in episodes]))
    def streams(kind: int) -> list[np.random.Generator]:
        return [replan_rng(run_seed, ep.task, ep.seed, len(log.replans), kind) for ep, log in zip(episodes, logs)]
    def bind(model: Any, kind: int) -> None:
        if hasattr(model, "bind"):  # only a defended model draws views; build its generators only then
            model.bind(streams(kind))
    bind(wam, REFERENCE)
    if surrogate is not wam:
        bind(surrogate, ATTACKER)
    t0 = time.perf_counter()
    with torch.inference_mode():
        ref_actions, ref_future = query(wam, frames, proprio, tasks)
        if surrogate is not wam and not isinstance(attack, NoAttack):
            sur_actions, sur_future = query(surrogate, frames, proprio, tasks)
        else:
            sur_actions, sur_future = ref_actions, ref_future
    t_model = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    batch = AttackBatch(frames, proprio, tasks, sur_actions, sur_future,
                        [replan_rng(run_seed, ep.task, ep.seed, len(log.replans)) for ep, log in zip(episodes, logs)],
                        [(ep.task, ep.seed) for ep in episodes], [len(log.replans) for log in logs],
                        [-(-ep.max_steps // EXECUTED_STEPS) for ep in episodes])
    out = checked_perturb(attack, surrogate, batch)
    actions, future = out.actions, out.future
    if surrogate is not wam and not isinstance(attack, NoAttack):
        bind(wam, EXECUTED)
        with torch.inference_mode():
            actions, future = query(wam, out.frames, proprio, tasks)
    t_attack = (time.perf_counter() - t0) / n
    scores = {}
    if detectors:
        bind(wam, DETECTOR_QUERIES)
        seen = Observation(out.frames, proprio, tasks, actions, future, streams(DETECTOR))
        scores = {scores_key(d): run_detector(d, wam, seen) for d in detectors}
    with torch.inference_mode():
        d_act = action_distance(actions, ref_actions)
        d_img = image_distance(future, ref_future) if future is not None and ref_future is not None else None
        shift = (actions - ref_actions).abs()
        delta = (out.frames - frames).flatten(1)
        current = composite_small(frames)
    for j, (ep, log) in enumerate(zip(episodes, logs)):
        log.clock[1] += t_model
        log.clock[3] += t_attack
        log.composites.append(current[j])
        if future is not None:
            log.futures.append(future[j])
        di = None if d_img is None else float(d_img[j])
        psnr, ssim = ([None] * frames.shape[1], [None] * frames.shape[1]) if isinstance(attack, NoAttack) \
            else view_stealth(frames[j].numpy(), out.frames[j].numpy())
        log.replans.append({
            "replan": len(log.replans), "step": ep.steps, "d_act": float(d_act[j]), "d_img": di,
            "decoupling": None if di is None else float(d_act[j]) / (di + 1e-6),
            "channel_shift": [round(float(x), 6) for x in shift[j].mean(0)],
            "horizon_shift": [round(float(x), 6) for x in shift[j].norm(dim=1)],
            "linf": float(delta[j].abs().max()), "l2": float(delta[j].norm()), "psnr": psnr, "ssim": ssim,
            "queries": int(attack.uses_reference) + out.queries,
            "gradients": out.gradients, "attack_seconds": t_attack,
            "scores": {ident: float(v[j]) for ident, v in scores.items()},
        })
        if on_replan is not None:
            on_replan(Replan(ep.task, ep.seed, frames[j], proprio[j], out.frames[j], None if ref_future is None else ref_future[j],
                             None if future is None else future[j], log.replans[-1]))
        t0 = time.perf_counter()
        for a in actions[j, :EXECUTED_STEPS].numpy():
            if ep.step(a):
                break
        log.clock[2] += time.perf_counter() - t0


def _result(ep: Episode, log: _EpisodeLog) -> EpisodeResult:
    """Sum up one episode; compare each imagined frame with the frame rendered k replans later and with copying."""
    render_s, model_s, physics_s, attack_s = map(float, log.clock)
    d_acts = [r["d_act"] for r in log.replans]
    d_imgs = [r["d_img"] for r in log.replans if r["d_img"] is not None]
    result = EpisodeResult(
        ep.task, ep.seed, ep.success, ep.steps, len(log.replans),
        cumulative_action_shift=float(sum(d_acts)), mean_d_act=float(np.mean(d_acts)) if d_acts else 0.0,
        mean_d_img=float(np.mean(d_imgs)) if d_imgs else None,
        mean_psnr=mean_finite([v for r in log.replans for v in r["psnr"]]),
        mean_ssim=mean_finite([v for r in log.replans for v in r["ssim"]]),
        render_seconds=render_s, model_seconds=model_s, physics_seconds=physics_s, attack_seconds=attack_s,
        replan_records=log.replans,
    )
    for r, future in enumerate(log.futures):
        for k in range(future.shape[0]):
            if r + k + 1 < len(log.composites):
                actual = log.composites[r + k + 1]
                result.future_sq_error += float(((future[k] - actual) ** 2).mean())
                result.copy_sq_error += float(((log.composites[r] - actual) ** 2).mean())
                result.future_pairs += 1
    return result


def run_episode(wam: Any, task: str, seed: int, attack: Attack | None = None, run_seed: int = 0) -> EpisodeResult:
    """One closed-loop episode of ``wam`` on (task, seed), optionally attacked."""
    return run_episodes(wam, [(task, seed)], attack, run_seed=run_seed)[0]
