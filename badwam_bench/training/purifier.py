"""Training the purifier adversarially through frozen WAMs, over the demo cache, checkpointed and resumable.

One set of weights is trained through every WAM it protects (``joint`` and ``idm`` by default): a defense
does not know which model it wraps, and one camera-side filter for every model is the deployment story.
Each step perturbs the frames with the recipe's inner attack on the summed action loss of
purifier-then-WAM (``adversarial.perturb``: FGSM-RS or PGD), then minimizes the mean of the clean and
the attacked action loss plus ``fidelity`` times the purified clean frames' distance from the frames.
The WAMs are frozen throughout. Every epoch writes the kept weights and a resumable state
(``training_state``), and the epoch kept is the one whose held-out PGD action loss is lowest.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from badwam_bench.training.adversarial import CHECK_STEPS, Recipe, output_loss, perturb, robust_action_mse
from badwam_bench.sim.demos import default_cache_dir
from badwam_bench.sim.envs import MT10, to_float_frames
from badwam_bench.errors import BadInputError
from badwam_bench.purifier import Purifier, PurifierConfig, save_purifier
from badwam_bench.training.state import resume_or_start, save_state, state_path

RECIPES = ("fgsm-rs", "pgd")
HOLDOUT_EVERY = 10
"""Every 10th demo of each task is held out for the per-epoch PGD check (as ``train`` does)."""
CHECK_SAMPLES = 256


def _frozen(names: tuple[str, ...]) -> list[Any]:
    from badwam_bench.models import load_wam

    models = [load_wam(n) for n in names]
    for m in models:
        m.eval()
        for p in m.parameters():
            p.requires_grad_(False)
    if len({m.visual.version for m in models}) != 1:
        raise BadInputError(f"the WAMs {', '.join(names)} were trained on different visual specs; train one purifier per spec")
    return models


def _outputs(purifier: Purifier, models: list[Any], proprio: torch.Tensor, task_ids: torch.Tensor):
    """frames -> every frozen WAM's normalized action chunk on the purified frames, side by side."""
    def outputs(frames: torch.Tensor) -> dict[str, torch.Tensor]:
        seen = purifier(frames)
        return {"actions": torch.cat([m.forward_all(seen, proprio, task_ids, with_future=False)["actions"]
                                      for m in models], -1)}
    return outputs


def _targets(models: list[Any], actions: torch.Tensor) -> torch.Tensor:
    return torch.cat([m.action_norm(actions) for m in models], -1)


def train_purifier(out: Path, models: tuple[str, ...] = ("joint", "idm"), tasks: tuple[str, ...] = MT10,
                   epochs: int = 5, batch_size: int = 128, lr: float = 1e-3, recipe: Recipe = Recipe("fgsm-rs"),
                   fidelity: float = 1.0, config: PurifierConfig = PurifierConfig(), seed: int = 0,
                   cache: Path | None = None, threads: int = 2, resume: bool = False) -> dict[str, Any]:
    """Train a purifier into ``out`` (with ``resume``, continue its stopped run); returns its card."""
    from badwam_bench.training.train import SHIFT_PX, build_dataset, random_shift

    if recipe.name not in RECIPES:
        raise BadInputError(f"a purifier trains with an adversarial recipe; valid: {', '.join(RECIPES)}, got {recipe.name!r}")
    if isinstance(fidelity, bool) or not isinstance(fidelity, (int, float)) or not math.isfinite(fidelity) or fidelity < 0:
        raise BadInputError(f"--fidelity must be a finite number >= 0, got {fidelity!r}")
    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    frozen = _frozen(models)
    data = build_dataset(tasks, cache or default_cache_dir(), frozen[0].config.future_frames, frozen[0].visual)
    held = data.demo_index % HOLDOUT_EVERY == HOLDOUT_EVERY - 1
    if held.all() or not held.any():
        raise BadInputError(f"the purifier holds out every {HOLDOUT_EVERY}th demo of each task for its per-epoch check; "
                            f"collect at least {HOLDOUT_EVERY} demos per task")
    train_rows = np.flatnonzero(~held)
    check_rows = np.random.default_rng([seed, 1]).permutation(np.flatnonzero(held))[:CHECK_SAMPLES]
    purifier = Purifier(config)
    opt = torch.optim.AdamW(purifier.parameters(), lr=lr, weight_decay=1e-4)
    steps_per_epoch = max(1, -(-len(train_rows) // batch_size))
    options = {"models": list(models), "tasks": list(tasks), "epochs": epochs, "batch_size": batch_size, "lr": lr,
               "recipe": recipe.card(), "fidelity": fidelity, "config": {"width": config.width, "depth": config.depth},
               "seed": seed, "threads": threads, "samples": int(len(data.frames))}
    state_file = state_path(out)
    best, history, first_epoch, spent, best_epoch, best_loss = resume_or_start(state_file, resume, options, purifier,
                                                                             opt, gen)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=epochs * steps_per_epoch)
    for _ in range(first_epoch * steps_per_epoch):
        sched.step()
    start = time.time() - spent
    for epoch in range(first_epoch, epochs):
        purifier.train()
        perm = torch.from_numpy(train_rows)[torch.randperm(len(train_rows), generator=gen)]
        totals = np.zeros(3)
        for b in tqdm(range(steps_per_epoch), desc=f"purifier epoch {epoch + 1}/{epochs}", unit="batch", leave=False):
            idx = perm[b * batch_size:(b + 1) * batch_size].numpy()
            frames = random_shift(torch.from_numpy(to_float_frames(data.frames[idx])), SHIFT_PX, gen)
            outputs = _outputs(purifier, frozen, torch.from_numpy(data.proprio[idx]), torch.from_numpy(data.task_ids[idx]))
            target = _targets(frozen, torch.from_numpy(data.actions[idx]))
            attacked = perturb(recipe, outputs, frames, target, None, gen)
            clean_loss = output_loss(outputs(frames), target, None)
            attacked_loss = output_loss(outputs(attacked), target, None)
            fidelity_loss = F.mse_loss(purifier(frames), frames)
            loss = 0.5 * (clean_loss + attacked_loss) + fidelity * fidelity_loss
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            parts = [clean_loss.item(), attacked_loss.item(), fidelity_loss.item()]
            if not np.isfinite(parts).all():
                raise BadInputError(f"purifier training diverged in epoch {epoch + 1}, batch {b + 1} (a non-finite loss); "
                                    f"lower --lr (got {lr}); no checkpoint was written for this epoch")
            totals += parts
        clean_mse, attacked_mse = _held_out_check(purifier, frozen, data, check_rows, recipe.eps, seed, epoch)
        mean = totals / steps_per_epoch
        history.append({"epoch": epoch + 1, "clean_action_mse": mean[0], "attacked_action_mse": mean[1],
                        "fidelity_mse": mean[2], "heldout_clean_action_mse": clean_mse,
                        "heldout_pgd_action_mse": attacked_mse})
        if attacked_mse < best_loss:
            best_epoch, best_loss = epoch + 1, attacked_mse
            best = {k: v.detach().clone() for k, v in purifier.state_dict().items()}
        print(f"purifier epoch {epoch + 1}/{epochs}: action clean {mean[0]:.4f} attacked {mean[1]:.4f} fidelity "
              f"{mean[2]:.6f}; held-out clean {clean_mse:.4f} pgd{CHECK_STEPS} {attacked_mse:.4f} "
              f"({time.time() - start:.0f}s)", flush=True)
        meta = {"options": options, "history": history, "epochs_done": epoch + 1, "best_epoch": best_epoch,
                "best_loss": None if best is None else best_loss, "training_seconds": round(time.time() - start, 3)}
        kept = _kept(purifier, best)
        save_purifier(kept, out, _card(kept, options, history, best_epoch, time.time() - start, epoch + 1))
        save_state(state_file, purifier, opt, gen, best, meta)
    return _card(_kept(purifier, best), options, history, best_epoch, time.time() - start, epochs)


def _held_out_check(purifier: Purifier, models: list[Any], data: Any, rows: np.ndarray, eps: float, seed: int,
                    epoch: int) -> tuple[float, float]:
    """Clean and PGD-attacked summed action MSE on held-out demo frames (no augmentation, its own generator)."""
    purifier.eval()
    gen = torch.Generator().manual_seed(int(np.random.default_rng([seed, 2, epoch]).integers(2**62)))
    frames = torch.from_numpy(to_float_frames(data.frames[rows]))
    outputs = _outputs(purifier, models, torch.from_numpy(data.proprio[rows]), torch.from_numpy(data.task_ids[rows]))
    return robust_action_mse(outputs, frames, _targets(models, torch.from_numpy(data.actions[rows])), eps, gen)


def _kept(purifier: Purifier, best: dict[str, torch.Tensor] | None) -> Purifier:
    kept = Purifier(purifier.config)
    kept.load_state_dict(best if best is not None else purifier.state_dict())
    kept.eval()
    return kept


def _card(model: Purifier, options: dict[str, Any], history: list[dict], kept_epoch: int, seconds: float,
          epochs_done: int) -> dict[str, Any]:
    """What the weights' card records: recipe, data, epochs, CPU time and the per-epoch losses."""
    command = ["badwam-bench", "train-purifier", "--models", ",".join(options["models"]), "--tasks",
               ",".join(options["tasks"]), "--epochs", str(options["epochs"]), "--batch-size", str(options["batch_size"]),
               "--lr", str(options["lr"]), "--recipe", options["recipe"]["name"],
               "--train-eps", str(options["recipe"]["eps"]), "--fidelity", str(options["fidelity"]),
               "--width", str(options["config"]["width"]), "--depth", str(options["config"]["depth"]),
               "--seed", str(options["seed"])]
    if "steps" in options["recipe"]:
        command += ["--attack-steps", str(options["recipe"]["steps"])]
    return {**options, "parameters": model.parameter_count(), "history": history, "kept_epoch": kept_epoch,
            "epochs_completed": epochs_done, "training_seconds": round(seconds, 1), "command": " ".join(command)}
