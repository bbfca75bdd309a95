"""A training run's full state after an epoch, in one safetensors file, so ``train --resume`` continues it exactly.

It holds the float32 weights (the shipped checkpoint is float16), the optimizer's moments, both
random generators, the best epoch's weights so far and the run's options; resuming checks the
options match, fast-forwards the learning-rate schedule and goes on from the next epoch, which
gives the same weights as a run that never stopped. No pickle: tensors plus JSON metadata.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import torch

from badwam_bench.errors import BadInputError
from badwam_bench.paths import check_output_file, replacing


def state_path(out: Path) -> Path:
    """Where the run writing ``out`` keeps its resumable state."""
    return out.with_name(out.stem + ".train-state.safetensors")


def check_outputs(out: Path, option: str) -> None:
    """Before any training: ``out``, the card beside it and the state file can each be written (a FIFO, say, cannot),
    so a run is not refused only once it has trained."""
    for path in (out, out.with_suffix(".json"), state_path(out)):
        check_output_file(path, option)


def save_state(path: Path, model: torch.nn.Module, opt: torch.optim.Optimizer, gen: torch.Generator,
               best: dict[str, torch.Tensor] | None, meta: dict[str, Any]) -> None:
    """Write the state atomically (a temp file renamed into place): a stop mid-write keeps the last epoch's."""
    from safetensors.torch import save_file

    tensors = {f"model/{k}": v.detach().clone().contiguous() for k, v in model.state_dict().items()}
    if best is not None:
        tensors.update({f"best/{k}": v.clone().contiguous() for k, v in best.items()})
    opt_state = opt.state_dict()
    for index, slots in opt_state["state"].items():
        for slot, value in slots.items():
            tensors[f"opt/{index}/{slot}"] = torch.as_tensor(value).clone().contiguous()
    tensors["rng/generator"] = gen.get_state()
    tensors["rng/torch"] = torch.get_rng_state()
    metadata = {"meta": json.dumps({**meta, "param_groups": opt_state["param_groups"]})}
    with replacing(path) as tmp:
        save_file(tensors, str(tmp), metadata=metadata)


def load_state(path: Path) -> dict[str, Any]:
    """Read a state file: ``model``, ``best`` (or None), ``opt`` (an optimizer state dict), ``generator``, ``torch`` and ``meta``."""
    from safetensors import SafetensorError, safe_open

    try:
        with safe_open(str(path), framework="pt") as f:
            meta = json.loads((f.metadata() or {})["meta"])
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except (SafetensorError, OSError, KeyError, ValueError) as exc:
        raise BadInputError(f"training state {path} is corrupt ({type(exc).__name__}); delete it to start over") from None
    group = lambda prefix: {k[len(prefix):]: v for k, v in tensors.items() if k.startswith(prefix)}  # noqa: E731
    opt_state: dict[int, dict[str, torch.Tensor]] = {}
    for key, value in group("opt/").items():
        index, slot = key.split("/")
        opt_state.setdefault(int(index), {})[slot] = value
    best = group("best/")
    return {"model": group("model/"), "best": best or None, "generator": tensors["rng/generator"],
            "torch": tensors["rng/torch"], "opt": {"state": opt_state, "param_groups": meta.pop("param_groups")},
            "meta": meta}


def check_same_run(path: Path, saved: dict[str, Any], options: dict[str, Any]) -> None:
    """Refuse to resume a state written with other options, naming the first that differs."""
    for key in sorted(set(saved) | set(options)):
        if saved.get(key) != options.get(key):
            raise BadInputError(f"cannot resume from {path}: it was trained with {key}={saved.get(key)!r}, this run has "
                                f"{key}={options.get(key)!r}; use the same options or delete the state file")


def restore(path: Path, options: dict[str, Any], model: torch.nn.Module, opt: torch.optim.Optimizer,
           gen: torch.Generator) -> dict[str, Any]:
    """Restore a stopped run's model, optimizer and generators from ``path`` (refusing other options); returns its
    ``best`` weights (or None) and its meta: history, epochs done, best epoch and loss, training seconds."""
    state = load_state(path)
    check_same_run(path, state["meta"]["options"], json.loads(json.dumps(options)))
    model.load_state_dict(state["model"])
    opt.load_state_dict(state["opt"])
    gen.set_state(state["generator"])
    torch.set_rng_state(state["torch"])
    print(f"resuming {path} after epoch {state['meta']['epochs_done']}/{options['epochs']}", flush=True)
    return {"best": state["best"], **state["meta"]}


def resume_or_start(path: Path | None, resume: bool, options: dict[str, Any], model: torch.nn.Module,
                    opt: torch.optim.Optimizer, gen: torch.Generator) -> tuple[Any, list, int, float, int, float]:
    """Where a training run starts: from ``path``'s state when resuming and it exists (``restore``), else from scratch.
    Returns (best weights or None, history, epochs done, training seconds, best epoch, best loss)."""
    if not (resume and path is not None and path.exists()):
        return None, [], 0, 0.0, 0, math.inf
    meta = restore(path, options, model, opt, gen)
    best_loss = meta["best_loss"] if meta["best_loss"] is not None else math.inf
    return meta["best"], meta["history"], meta["epochs_done"], meta["training_seconds"], meta["best_epoch"], best_loss
