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

from badwam_bench.training.adversarial import CHECK_STEPS, FUTURE_WEIGHT, Recipe, output_loss, perturb, robust_action_mse
from badwam_bench.sim.demos import FRAME_EVERY, default_cache_dir, demo_path, load_demos
from badwam_bench.sim.envs import DEMO_SEED_BASE, MT10, MT50, VISUAL, VisualSpec, to_float_frames
from badwam_bench.errors import BadInputError
from badwam_bench.sim.experts import expert_version
from badwam_bench.models import (
    FUTURE_STRIDE,
    HORIZON,
    WAM,
    WAMConfig,
    composite_small,
    load_wam,
    save_wam,
)
from badwam_bench.training.state import resume_or_start, save_state, state_path

SHIFT_PX = 3
"""Random-shift augmentation (pixels) applied jointly to the input and its future targets."""
PRIVILEGED_WEIGHT = 1.0
HOLDOUT_EVERY = 10
"""An adversarial recipe holds out demo 9, 19, ... of each task for its per-epoch robustness check."""
CHECK_SAMPLES = 512


@dataclass
class Dataset:
    """Flat training samples, one per recorded frame."""

    frames: np.ndarray  # uint8 [N, V, h, w, 3]
    future_index: np.ndarray  # int64 [N, K] rows of ``frames``
    proprio: np.ndarray  # [N, 4]
    privileged: np.ndarray  # [N, 6]
    actions: np.ndarray  # [N, H, 4]
    task_ids: np.ndarray  # [N]
    demo_index: np.ndarray  # [N] the demo's index within its task
    demos_per_task: dict[str, int]


def build_dataset(tasks: tuple[str, ...], cache: Path, future_frames: int, visual: VisualSpec = VISUAL) -> Dataset:
    """Flatten every task's demos into samples with action-chunk and future-frame targets."""
    parts: dict[str, list] = {k: [] for k in ("frames", "future", "proprio", "privileged", "actions", "task", "demo")}
    offset = 0
    counts = {}
    for task in tasks:
        demos = load_demos(demo_path(cache, task, visual), visual)
        counts[task] = len(demos)
        for number, demo in enumerate(demos):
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
            parts["demo"].append(np.full(n, number))
            offset += n
    return Dataset(
        np.concatenate(parts["frames"]), np.concatenate(parts["future"]), np.concatenate(parts["proprio"]),
        np.concatenate(parts["privileged"]), np.concatenate(parts["actions"]), np.concatenate(parts["task"]),
        np.concatenate(parts["demo"]), counts,
    )


def concat(parts: list[Dataset]) -> Dataset:
    """Datasets one after another (future rows shifted to their new place); demo counts added."""
    offsets = np.cumsum([0] + [len(d.frames) for d in parts[:-1]])
    counts: dict[str, int] = {}
    for d in parts:
        for task, k in d.demos_per_task.items():
            counts[task] = counts.get(task, 0) + k
    cat = lambda name: np.concatenate([getattr(d, name) for d in parts])  # noqa: E731
    return Dataset(cat("frames"), np.concatenate([d.future_index + o for d, o in zip(parts, offsets)]), cat("proprio"),
                   cat("privileged"), cat("actions"), cat("task_ids"), cat("demo_index"), counts)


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
    recipe: Recipe = Recipe(),
    out: Path | None = None,
    resume: bool = False,
    extra_demos: Path | None = None,
    hidden: int | None = None,
    latent: int | None = None,
) -> tuple[WAM, dict]:
    """Train one variant; return the model (eval mode) and its model card.

    With ``init`` (a checkpoint of the same variant), training continues from its weights and
    keeps its normalization statistics: fine-tuning on new or more demos. ``oversample`` maps a
    task to how many times each of its samples is drawn per epoch (1 when absent): more updates
    on the hard tasks without dropping the others, so they are not forgotten. The model is trained
    on (and records) the demos' ``visual`` spec; ``init`` may come from another spec, which is how a
    WAM moves to a new renderer.

    ``recipe`` perturbs every training input (adversarial fine-tuning). An adversarial recipe holds
    out every ``HOLDOUT_EVERY``-th demo of each task, runs a PGD check on it after every epoch and
    keeps the epoch whose held-out attacked action loss is lowest. With ``out``, every epoch writes
    the kept model there and the resumable state beside it; ``resume`` continues from that state.
    ``extra_demos`` is a second cache (``collect --attacked-model``: DAgger with an attacker) whose
    episodes join the training set. ``hidden`` (trunk width) and ``latent`` (frame-encoding size) make a wider or
    narrower network; by default they are ``init``'s, else the shipped WAMs'.
    """
    if epochs < 1:
        raise BadInputError(f"epochs must be >= 1, got {epochs}")
    oversample = dict(oversample or {})
    for task, times in oversample.items():
        if task not in tasks:
            raise BadInputError(f"cannot oversample {task!r}: it is not among the training tasks ({', '.join(tasks)})")
        if not isinstance(times, int) or times < 1:
            raise BadInputError(f"oversampling factor for {task!r} must be an integer >= 1, got {times!r}")
    if resume and out is None:
        raise BadInputError("resume needs the output path whose training state to continue")
    torch.set_num_threads(threads)
    torch.set_flush_denormal(True)
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    start_from = load_wam(init) if init is not None else None
    if start_from is not None and start_from.variant != variant:
        raise BadInputError(f"--init {init} is a {start_from.variant!r} checkpoint, not {variant!r}")
    base = start_from.config if start_from is not None else WAMConfig(variant=variant)
    config = WAMConfig(variant=variant, visual_version=visual.version, hidden=hidden or base.hidden,
                       latent=latent or base.latent)
    if start_from is not None and (config.hidden, config.latent) != (base.hidden, base.latent):
        raise BadInputError(f"--init {init} has hidden {base.hidden} and latent {base.latent}; fine-tuning keeps its "
                            f"widths, got hidden {config.hidden} and latent {config.latent}")
    if start_from is not None and replace(base, visual_version=visual.version) != config:
        raise BadInputError(f"--init {init} has another architecture than a {variant!r} WAM of this code "
                            f"({base} vs {config})")
    model = WAM(config)
    data = build_dataset(tasks, cache or default_cache_dir(), config.future_frames, visual)
    if extra_demos is not None:
        data = concat([data, build_dataset(tasks, extra_demos, config.future_frames, visual)])
    n = len(data.frames)
    train_rows = np.arange(n)
    check_rows = np.zeros(0, dtype=np.int64)
    if recipe.adversarial:
        held = data.demo_index % HOLDOUT_EVERY == HOLDOUT_EVERY - 1
        if held.all() or not held.any():
            raise BadInputError(f"an adversarial recipe holds out every {HOLDOUT_EVERY}th demo of each task for its "
                                f"per-epoch check; collect at least {HOLDOUT_EVERY} demos per task")
        train_rows = np.flatnonzero(~held)
        check_rows = np.random.default_rng([seed, 1]).permutation(np.flatnonzero(held))[:CHECK_SAMPLES]
    times = np.ones(n, dtype=np.int64)
    for task, k in oversample.items():
        times[data.task_ids == MT50.index(task)] = k
    drawn = np.repeat(train_rows, times[train_rows])
    if start_from is not None:
        model.load_state_dict(start_from.state_dict(), strict=False)
    else:
        model.proprio_norm.fit(torch.from_numpy(data.proprio))
        model.action_norm.fit(torch.from_numpy(data.actions.reshape(-1, data.actions.shape[-1])))
        model.privileged_norm.fit(torch.from_numpy(data.privileged))
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    steps_per_epoch = max(1, -(-len(drawn) // batch_size))
    options = {"variant": variant, "tasks": list(tasks), "epochs": epochs, "batch_size": batch_size, "lr": lr,
               "seed": seed, "threads": threads, "init": None if init is None else str(init), "oversample": oversample,
               "visual": visual.version, "recipe": recipe.card(), "samples": int(n),
               "extra_demos": None if extra_demos is None else str(extra_demos), "hidden": hidden, "latent": latent}
    state_file = None if out is None else state_path(out)
    best, history, first_epoch, spent, best_epoch, best_loss = resume_or_start(state_file, resume, options, model,
                                                                             opt, gen)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=epochs * steps_per_epoch)
    for _ in range(first_epoch * steps_per_epoch):
        sched.step()
    start = time.time() - spent
    model.train()
    for epoch in range(first_epoch, epochs):
        perm = torch.from_numpy(drawn)[torch.randperm(len(drawn), generator=gen)]
        totals = np.zeros(3)
        bar = tqdm(range(steps_per_epoch), desc=f"{variant} epoch {epoch + 1}/{epochs}", unit="batch", leave=False)
        for b in bar:
            idx = perm[b * batch_size : (b + 1) * batch_size].numpy()
            loss_act, loss_priv, loss_fut = training_step(model, opt, data, idx, recipe, gen)
            if not np.isfinite([loss_act, loss_priv, loss_fut]).all():
                raise BadInputError(f"training diverged in epoch {epoch + 1}, batch {b + 1} (a non-finite loss); "
                                    f"lower --lr (got {lr}); no checkpoint was written for this epoch")
            sched.step()
            totals += [loss_act, loss_priv, loss_fut]
            bar.set_postfix(act=f"{loss_act:.3f}", priv=f"{loss_priv:.3f}", fut=f"{loss_fut:.4f}")
        mean = totals / steps_per_epoch
        record = {"epoch": epoch + 1, "action_mse": mean[0], "privileged_mse": mean[1], "future_mse": mean[2]}
        if not all(torch.isfinite(v).all() for v in model.state_dict().values() if v.is_floating_point()):
            raise BadInputError(f"training diverged in epoch {epoch + 1} (non-finite weights); lower --lr (got {lr}); "
                                f"no checkpoint was written for this epoch")
        line = ""
        if recipe.adversarial:
            clean_mse, attacked_mse = _held_out_check(model, data, check_rows, recipe.eps, seed, epoch)
            record.update(heldout_clean_action_mse=clean_mse, heldout_pgd_action_mse=attacked_mse)
            line = f" held-out action clean {clean_mse:.4f} pgd{CHECK_STEPS} {attacked_mse:.4f}"
            if attacked_mse < best_loss:
                best_epoch, best_loss = epoch + 1, attacked_mse
                best = {k: v.detach().clone() for k, v in model.state_dict().items()}
        history.append(record)
        print(f"{variant} epoch {epoch + 1}/{epochs}: action {mean[0]:.4f} privileged {mean[1]:.4f} future {mean[2]:.5f}"
              f"{line} ({time.time() - start:.0f}s)", flush=True)
        if out is not None:
            meta = {"options": options, "history": history, "epochs_done": epoch + 1, "best_epoch": best_epoch,
                    "best_loss": None if best is None else best_loss, "training_seconds": round(time.time() - start, 3)}
            kept = _kept_copy(model, best)  # written first: a diverged epoch refuses it, and leaves no state to resume
            save_wam(kept, out, _card(kept, data, drawn, options, recipe, history, best_epoch, init, time.time() - start,
                                      epoch + 1))
            save_state(state_file, model, opt, gen, best, meta)
    if best is not None:
        model.load_state_dict(best)
    model.eval()
    for p in model.parameters():
        p.requires_grad_(False)
    return model, _card(model, data, drawn, options, recipe, history, best_epoch, init, time.time() - start, epochs)


def training_step(model: WAM, opt: torch.optim.Optimizer, data: Dataset, idx: np.ndarray, recipe: Recipe,
                  gen: torch.Generator) -> tuple[float, float, float]:
    """One update on samples ``idx`` (shifted, then perturbed by ``recipe``); the action, privileged and future losses."""
    variant = model.variant
    attacked_future = variant != "action-only"
    stacked = np.concatenate([data.frames[idx][:, None], data.frames[data.future_index[idx]]], 1)
    images = random_shift(torch.from_numpy(to_float_frames(stacked)), SHIFT_PX, gen)
    frames, future_full = images[:, 0], images[:, 1:]
    future_target = composite_small(future_full.flatten(0, 1)).unflatten(0, future_full.shape[:2])
    task_ids = torch.from_numpy(data.task_ids[idx])
    proprio = torch.from_numpy(data.proprio[idx])
    act_target = model.action_norm(torch.from_numpy(data.actions[idx]))
    outputs = lambda x: model.forward_all(x, proprio, task_ids)  # noqa: E731
    inputs = perturb(recipe, outputs, frames, act_target, future_target if attacked_future else None, gen)
    true_future = future_target if variant == "idm" else None
    clean_out = model.forward_all(frames, proprio, task_ids, true_future=true_future) if recipe.name == "trades" else None
    attacked = model.forward_all(inputs, proprio, task_ids, true_future=true_future)
    fitted = clean_out if clean_out is not None else attacked
    loss_act = F.mse_loss(fitted["actions"], act_target)
    if "actions_true_future" in fitted:
        loss_act = 0.5 * (loss_act + F.mse_loss(fitted["actions_true_future"], act_target))
    loss_priv = F.mse_loss(fitted["privileged"], model.privileged_norm(torch.from_numpy(data.privileged[idx])))
    loss_fut = F.mse_loss(fitted["future"], future_target)
    loss = loss_act + PRIVILEGED_WEIGHT * loss_priv + FUTURE_WEIGHT * loss_fut
    if clean_out is not None:
        loss = loss + recipe.beta * output_loss(attacked, clean_out["actions"],
                                                clean_out["future"] if attacked_future else None)
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()
    return loss_act.item(), loss_priv.item(), loss_fut.item()


def _held_out_check(model: WAM, data: Dataset, rows: np.ndarray, eps: float, seed: int, epoch: int) -> tuple[float, float]:
    """Clean and PGD-attacked action MSE on the held-out demo frames (no augmentation, its own generator)."""
    gen = torch.Generator().manual_seed(int(np.random.default_rng([seed, 2, epoch]).integers(2**62)))
    frames = torch.from_numpy(to_float_frames(data.frames[rows]))
    proprio, task_ids = torch.from_numpy(data.proprio[rows]), torch.from_numpy(data.task_ids[rows])
    actions = model.action_norm(torch.from_numpy(data.actions[rows]))
    return robust_action_mse(lambda x: model.forward_all(x, proprio, task_ids), frames, actions, eps, gen)


def _kept_copy(model: WAM, best: dict[str, torch.Tensor] | None) -> WAM:
    """The model as it would ship now: the best epoch's weights (or the current ones), in eval mode."""
    kept = WAM(model.config)
    kept.load_state_dict(best if best is not None else model.state_dict())
    return kept.eval()


def _card(model: WAM, data: Dataset, drawn: np.ndarray, options: dict, recipe: Recipe, history: list[dict],
          best_epoch: int, init: Path | None, seconds: float, epochs_done: int) -> dict:
    """The model card: architecture, data, options, recipe, per-epoch history and lineage."""
    config = model.config
    lineage = None if init is None else _lineage(init)
    epochs = options["epochs"]
    return {
        "variant": config.variant,
        "architecture": f"{type(model.encoder).__name__} conv 3-32-64-64 (k4 s2) per view + linear {config.latent}; "
                        f"trunk {config.hidden}x2; privileged head; future decoder; "
                        + ("inverse-dynamics head on (current, imagined future)" if config.variant == "idm" else "action MLP"),
        "config": config.__dict__,
        "parameters": sum(p.numel() for p in model.parameters()),
        "tasks": options["tasks"],
        "demo_seeds": f"{DEMO_SEED_BASE}..{DEMO_SEED_BASE + max(data.demos_per_task.values()) - 1} (successful expert runs kept)",
        "demos_per_task": data.demos_per_task,
        "demo_experts": {task: expert_version(task) for task in options["tasks"]},
        "visual_spec": options["visual"],
        "samples": int(len(data.frames)),
        "oversample": options["oversample"],
        "extra_demos": options["extra_demos"],
        "samples_per_epoch": len(drawn),
        "epochs": epochs,
        "epochs_completed": epochs_done,
        "batch_size": options["batch_size"],
        "lr": options["lr"],
        "seed": options["seed"],
        "threads": options["threads"],
        "recipe": recipe.card(),
        **({"heldout_demos": f"every {HOLDOUT_EVERY}th demo of each task ({len(data.frames) - len(np.unique(drawn))} samples), "
                             f"{min(CHECK_SAMPLES, len(data.frames) - len(np.unique(drawn)))} of them checked by a {CHECK_STEPS}-step PGD "
                             f"at eps {recipe.eps} after every epoch",
            "kept_epoch": best_epoch} if recipe.adversarial else {}),
        "training_seconds": round(seconds, 1),
        "initialized_from": lineage,
        "total_epochs": epochs + (lineage or {}).get("total_epochs", 0),
        "history": history,
        "git_commit": _git_commit(),
    }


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
    """Train and write ``out`` (.safetensors) plus its model card, checkpointing every epoch beside it."""
    model, card = train(variant, out=out, **kwargs)
    save_wam(model, out, card)
    return card
