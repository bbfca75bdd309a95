"""The purifier: a small learned image front end, frames to frames, trained adversarially through frozen WAMs.

A residual convolutional network applied to each 64x64 view on its own (DnCNN-style: it predicts what to
remove). It is deterministic and differentiable, so as a defense (``defenses/purifier.py``) white-box
attacks go straight through it with exact gradients. Weights are safetensors with a JSON card in the
metadata, never pickle.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from badwam_bench.errors import BadInputError
from badwam_bench.paths import replacing

MAX_PARAMETERS = 300_000
"""The protocol's bound on a purifier's size (a few hundred thousand parameters)."""


@dataclass(frozen=True)
class PurifierConfig:
    """The architecture: ``depth`` 3x3 convolutions of ``width`` channels between an input and an output one.

    The default (16 x 1, 3,203 parameters) is the shipped one: at width 32 and depth 4 (38,755) one training batch of
    128 took about 8x longer on this project's 2-core machine (docs/components.md), too slow to train here.
    """

    width: int = 16
    depth: int = 1

    def __post_init__(self) -> None:
        for name, value, high in (("width", self.width, 256), ("depth", self.depth, 32)):
            if isinstance(value, bool) or not isinstance(value, int) or not 1 <= value <= high:
                raise BadInputError(f"purifier {name} must be an integer in 1..{high}, got {value!r}")


class Purifier(nn.Module):
    """``[B, V, 3, h, w]`` in [0, 1] -> the same shape: each view minus a learned residual, clamped to [0, 1]."""

    def __init__(self, config: PurifierConfig = PurifierConfig()):
        super().__init__()
        self.config = config
        layers: list[nn.Module] = [nn.Conv2d(3, config.width, 3, padding=1), nn.ReLU()]
        for _ in range(config.depth):
            layers += [nn.Conv2d(config.width, config.width, 3, padding=1), nn.ReLU()]
        layers.append(nn.Conv2d(config.width, 3, 3, padding=1))
        self.residual = nn.Sequential(*layers)
        nn.init.zeros_(layers[-1].weight)  # starts as the identity: training moves it only as far as it helps
        nn.init.zeros_(layers[-1].bias)
        if self.parameter_count() > MAX_PARAMETERS:
            raise BadInputError(f"a purifier of width {config.width} and depth {config.depth} has "
                                f"{self.parameter_count()} parameters; the protocol allows at most {MAX_PARAMETERS}")

    def parameter_count(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        views = frames.flatten(0, 1)
        return (views - self.residual(views)).clamp(0.0, 1.0).unflatten(0, frames.shape[:2])


def save_purifier(model: Purifier, path: Path, card: dict[str, Any]) -> None:
    """Write the weights atomically, and the card as JSON beside them. The weights file holds only tensors and the
    architecture, so one training run gives byte-identical weights however often it was stopped and resumed."""
    from safetensors.torch import save_file

    path = Path(path)
    state = {k: v.detach().contiguous() for k, v in model.state_dict().items()}
    with replacing(path.with_suffix(".json")) as card_tmp, replacing(path) as tmp:
        save_file(state, str(tmp), metadata={"config": json.dumps(asdict(model.config))})
        card_tmp.write_text(json.dumps(card, indent=1, sort_keys=True) + "\n", encoding="utf-8")


def load_purifier(path: Path) -> Purifier:
    """The purifier in ``path`` (safetensors, no pickle), frozen; a missing, corrupt or mismatched file is one line."""
    from safetensors import SafetensorError, safe_open

    path = Path(path)
    if not path.is_file():
        raise BadInputError(f"purifier weights {path} not found; train them with `badwam-bench train-purifier --out {path}`")
    try:
        with safe_open(str(path), framework="pt") as f:
            config = PurifierConfig(**json.loads((f.metadata() or {})["config"]))
            state = {k: f.get_tensor(k).float() for k in f.keys()}
    except (SafetensorError, OSError, KeyError, TypeError, ValueError) as exc:
        raise BadInputError(f"purifier weights {path} are corrupt or not a badwam-bench purifier ({type(exc).__name__})") from None
    model = Purifier(config)
    try:
        model.load_state_dict(state)
    except RuntimeError:
        raise BadInputError(f"purifier weights {path} do not fit a purifier of width {config.width} and depth "
                            f"{config.depth} (missing or misshapen tensors)") from None
    if not all(torch.isfinite(v).all() for v in state.values()):
        raise BadInputError(f"purifier weights {path} hold non-finite values")
    model.eval()
    for p in model.parameters():
        p.requires_grad_(False)
    return model


def weights_hash(path: Path) -> str:
    """The first 12 hex digits of the weights file's SHA-256: the purifier defense's identity in the store key."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:12]
