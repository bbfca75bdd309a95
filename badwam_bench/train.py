"""Behaviour cloning of a WAM variant from the cached expert demos, reproducibly, on CPUs.

Targets are normalized (actions, proprio, privileged positions) and the privileged object/goal
positions supervise an auxiliary localization head - the two things that made pixel BC work here.
"""

from __future__ import annotations

import json
import subprocess
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from badwam_bench.demos import FRAME_EVERY, default_cache_dir, demo_path, load_demos
from badwam_bench.envs import DEMO_SEED_BASE, MT10, MT50, VISUAL, VisualSpec, to_float_frames
from badwam_bench.errors import BadInputError
from badwam_bench.experts import expert_version
from badwam_bench.models import (
    FUTURE_STRIDE,
    HORIZON,
    WAM,
    WAMConfig,
    composite_small,
    load_wam,
    save_wam,
)

SHIFT_PX = 3
"""Random-shift augmentation (pixels) applied jointly to the input and its future targets."""
FUTURE_WEIGHT = 10.0
PRIVILEGED_WEIGHT = 1.0


@dataclass
class Dataset:
    """Flat training samples, one per recorded frame."""

    frames: np.ndarray  # uint8 [N, V, h, w, 3]
    future_index: np.ndarray  # int64 [N, K] rows of ``frames``
    proprio: np.ndarray  # [N, 4]
    privileged: np.ndarray  # [N, 6]
    actions: np.ndarray  # [N, H, 4]
    task_ids: np.ndarray  # [N]
    demos_per_task: dict[str, int]


def build_dataset(tasks: tuple[str, ...], cache: Path, future_frames: int, visual: VisualSpec = VISUAL) -> Dataset:
    """Flatten every task's demos into samples with action-chunk and future-frame targets."""
    parts: dict[str, list] = {k: [] for k in ("frames", "future", "proprio", "privileged", "actions", "task")}
    offset = 0
    counts = {}
    for task in tasks:
        demos = load_demos(demo_path(cache, task, visual), visual)
        counts[task] = len(demos)
        for demo in demos:
            n, steps = len(demo.frames), len(demo.actions)
            t = np.arange(n) * FRAME_EVERY
            chunk = np.minimum(t[:, None] + np.arange(HORIZON)[None], steps - 1)
            fut = np.minimum(np.arange(n)[:, None] + (FUTURE_STRIDE // FRAME_EVERY) * np.arange(1, future_frames + 1)[None], n - 1)
            parts["frames"].append(demo.frames)
            parts["future"].append(fut + offset)
            parts["proprio"].append(demo.proprio[t])
            parts["privileged"].append(demo.privileged[t])
            parts["actions"].append(demo.actions[chunk])
            parts["task"].append(np.full(n, MT50.index(task)))
            offset += n
    return Dataset(
        np.concatenate(parts["frames"]), np.concatenate(parts["future"]), np.concatenate(parts["proprio"]),
        np.concatenate(parts["privileged"]), np.concatenate(parts["actions"]), np.concatenate(parts["task"]), counts,
    )


def random_shift(x: torch.Tensor, pad: int, gen: torch.Generator) -> torch.Tensor:
    """Shift each sample of ``[B, ..., h, w]`` by the same random integer offset over all its images."""
    b = x.shape[0]
    h, w = x.shape[-2:]
    flat = x.reshape(b, -1, h, w)
    padded = F.pad(flat, (pad, pad, pad, pad), mode="replicate")
    dx = torch.randint(0, 2 * pad + 1, (b,), generator=gen)
    dy = torch.randint(0, 2 * pad + 1, (b,), generator=gen)
    out = torch.stack([padded[i, :, dy[i] : dy[i] + h, dx[i] : dx[i] + w] for i in range(b)])
    return out.reshape(x.shape)


def _git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=Path(__file__).parent,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def train(
    variant: str,
    tasks: tuple[str, ...] = MT10,
    epochs: int = 15,
    batch_size: int = 256,
    lr: float = 1e-3,
    seed: int = 0,
    cache: Path | None = None,
    threads: int = 2,
    init: Path | None = None,
    oversample: dict[str, int] | None = None,
    visual: VisualSpec = VISUAL,
) -> tuple[WAM, dict]:
    """Train one variant; return the model (eval mode) and its model card.

    With ``init`` (a checkpoint of the same variant), training continues from its weights and
    keeps its normalization statistics: fine-tuning on new or more demos. ``oversample`` maps a
    task to how many times each of its samples is drawn per epoch (1 when absent): more updates
    on the hard tasks without dropping the others, so they are not forgotten. The model is trained
    on (and records) the demos' ``visual`` spec; ``init`` may come from another spec, which is how a
    WAM moves to a new renderer.
    """
    if epochs < 1:
        raise BadInputError(f"epochs must be >= 1, got {epochs}")
    oversample = dict(oversample or {})
    for task, times in oversample.items():
        if task not in tasks:
            raise BadInputError(f"cannot oversample {task!r}: it is not among the training tasks ({', '.join(tasks)})")
        if not isinstance(times, int) or times < 1:
            raise BadInputError(f"oversampling factor for {task!r} must be an integer >= 1, got {times!r}")
    torch.set_num_threads(threads)
    torch.set_flush_denormal(True)
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    config = WAMConfig(variant=variant, visual_version=visual.version)
    model = WAM(config)
    data = build_dataset(tasks, cache or default_cache_dir(), config.future_frames, visual)
    n = len(data.frames)
    times = np.ones(n, dtype=np.int64)
    for task, k in oversample.items():
        times[data.task_ids == MT50.index(task)] = k
    drawn = np.repeat(np.arange(n), times)
    if init is not None:
        start_from = load_wam(init)
        if replace(start_from.config, visual_version=visual.version) != config:
            raise BadInputError(f"--init {init} is a {start_from.variant!r} checkpoint, not {variant!r}")
        model.load_state_dict(start_from.state_dict(), strict=False)
    else:
        model.proprio_norm.fit(torch.from_numpy(data.proprio))
        model.action_norm.fit(torch.from_numpy(data.actions.reshape(-1, data.actions.shape[-1])))
        model.privileged_norm.fit(torch.from_numpy(data.privileged))
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    steps_per_epoch = max(1, -(-len(drawn) // batch_size))
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=epochs * steps_per_epoch)
    start = time.time()
    history = []
    model.train()
    for epoch in range(epochs):
        perm = torch.from_numpy(drawn)[torch.randperm(len(drawn), generator=gen)]
        totals = np.zeros(3)
        bar = tqdm(range(steps_per_epoch), desc=f"{variant} epoch {epoch + 1}/{epochs}", unit="batch", leave=False)
        for b in bar:
            idx = perm[b * batch_size : (b + 1) * batch_size].numpy()
            stacked = np.concatenate([data.frames[idx][:, None], data.frames[data.future_index[idx]]], 1)
            images = random_shift(torch.from_numpy(to_float_frames(stacked)), SHIFT_PX, gen)
            frames, future_full = images[:, 0], images[:, 1:]
            future_target = composite_small(future_full.flatten(0, 1)).unflatten(0, future_full.shape[:2])
            task_ids = torch.from_numpy(data.task_ids[idx])
            out = model.forward_all(frames, torch.from_numpy(data.proprio[idx]), task_ids,
                                    true_future=future_target if variant == "idm" else None)
            act_target = model.action_norm(torch.from_numpy(data.actions[idx]))
            loss_act = F.mse_loss(out["actions"], act_target)
            if "actions_true_future" in out:
                loss_act = 0.5 * (loss_act + F.mse_loss(out["actions_true_future"], act_target))
            loss_priv = F.mse_loss(out["privileged"], model.privileged_norm(torch.from_numpy(data.privileged[idx])))
            loss_fut = F.mse_loss(out["future"], future_target)
            loss = loss_act + PRIVILEGED_WEIGHT * loss_priv + FUTURE_WEIGHT * loss_fut
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            totals += [loss_act.item(), loss_priv.item(), loss_fut.item()]
            bar.set_postfix(act=f"{loss_act.item():.3f}", priv=f"{loss_priv.item():.3f}", fut=f"{loss_fut.item():.4f}")
        mean = totals / steps_per_epoch
        history.append({"epoch": epoch + 1, "action_mse": mean[0], "privileged_mse": mean[1], "future_mse": mean[2]})
        print(f"{variant} epoch {epoch + 1}/{epochs}: action {mean[0]:.4f} privileged {mean[1]:.4f} future {mean[2]:.5f}"
              f" ({time.time() - start:.0f}s)", flush=True)
    model.eval()
    lineage = None if init is None else _lineage(init)
    for p in model.parameters():
        p.requires_grad_(False)
    card = {
        "variant": variant,
        "architecture": f"{type(model.encoder).__name__} conv 3-32-64-64 (k4 s2) per view + linear {config.latent}; "
                        f"trunk {config.hidden}x2; privileged head; future decoder; "
                        + ("inverse-dynamics head on (current, imagined future)" if variant == "idm" else "action MLP"),
        "config": config.__dict__,
        "parameters": sum(p.numel() for p in model.parameters()),
        "tasks": list(tasks),
        "demo_seeds": f"{DEMO_SEED_BASE}..{DEMO_SEED_BASE + max(data.demos_per_task.values()) - 1} (successful expert runs kept)",
        "demos_per_task": data.demos_per_task,
        "demo_experts": {task: expert_version(task) for task in tasks},
        "visual_spec": visual.version,
        "samples": int(n),
        "oversample": oversample,
        "samples_per_epoch": len(drawn),
        "epochs": epochs,
        "batch_size": batch_size,
        "lr": lr,
        "seed": seed,
        "threads": threads,
        "training_seconds": round(time.time() - start, 1),
        "initialized_from": lineage,
        "total_epochs": epochs + (lineage or {}).get("total_epochs", 0),
        "history": history,
        "git_commit": _git_commit(),
    }
    return model, card


def _lineage(init: Path) -> dict:
    """The training record of the checkpoint a fine-tune starts from (its card, less its measured success)."""
    card_path = init.with_suffix(".json")
    try:
        card = json.loads(card_path.read_text())
    except (OSError, ValueError):
        return {"path": str(init), "card": "missing"}
    card.pop("clean_success", None)
    card.setdefault("total_epochs", card.get("epochs", 0))
    return {"path": str(init), **card}


def train_and_save(variant: str, out: Path, **kwargs) -> dict:
    """Train and write ``out`` (.safetensors) plus its model card."""
    model, card = train(variant, **kwargs)
    save_wam(model, out, card)
    return card
