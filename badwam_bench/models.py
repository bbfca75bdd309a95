"""The three lightweight world-action models (protocol §3) behind one batched, differentiable interface.

``predict(frames [B,V,3,h,w] in [0,1], proprio [B,4], task) -> (actions [B,H,4], future [B,K,3,h',w'] | None)``.
The imagined future is the V views side by side at half resolution, K frames FUTURE_STRIDE steps apart.
"""

from __future__ import annotations

import json
import weakref
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from badwam_bench.sim.envs import ACTION_DIM, MT50, PRIVILEGED_DIM, PROPRIO_DIM, VISUAL, VISUAL_SPECS, VisualSpec
from badwam_bench.errors import BadInputError, PluginError, choose, one_line, plugin_error
from badwam_bench.paths import replacing
from badwam_bench.running.watchdog import plugin_call

HORIZON = 8
"""Action chunk length H predicted at every replan."""
EXECUTED_STEPS = 4
"""Steps of each chunk executed before the next replan (and the next frame is rendered)."""
FUTURE_FRAMES = 2
"""K imagined frames, at t + FUTURE_STRIDE * k for k = 1..K."""
FUTURE_STRIDE = 4
VARIANTS = ("action-only", "joint", "idm")
ROBUST = ("joint-at", "idm-at", "joint-noise", "joint-at-eps0.01", "joint-at-eps0.01-dagger", "joint-at-curriculum",
          "action-only-at", "idm-at-dagger-warm", "idm-at-curriculum", "idm-at-weak-tasks", "action-only-at-scratch")
"""Shipped robust WAMs: adversarially trained (``-at``; fine-tunes, and ``-scratch`` from random weights) and the
noise-trained baseline."""
SHIPPED = VARIANTS + ROBUST
CHECKPOINT_DIR = Path(__file__).parent / "checkpoints"


@dataclass(frozen=True)
class WAMConfig:
    """Architecture hyper-parameters; saved in the checkpoint so loading can check shapes."""

    variant: str
    views: int = len(VISUAL.cameras)
    size: int = VISUAL.size
    latent: int = 256
    hidden: int = 512
    task_embedding: int = 32
    horizon: int = HORIZON
    future_frames: int = FUTURE_FRAMES
    visual_version: str = VISUAL.version

    @property
    def future_shape(self) -> tuple[int, int, int, int]:
        """Shape of one imagined future ``[K, 3, h/2, V*w/2]``."""
        half = self.size // 2
        return (self.future_frames, 3, half, self.views * half)


def composite_small(frames: torch.Tensor) -> torch.Tensor:
    """``[B,V,3,h,w]`` -> views side by side at half resolution ``[B,3,h/2,V*w/2]`` (the future's frame format)."""
    b, v, c, h, w = frames.shape
    small = F.avg_pool2d(frames.reshape(b * v, c, h, w), 2).reshape(b, v, c, h // 2, w // 2)
    return small.permute(0, 2, 3, 1, 4).reshape(b, c, h // 2, v * (w // 2))


class Linear(nn.Linear):
    """nn.Linear accumulated in float64, then rounded to float32.

    MKL's float32 GEMM picks its kernel (and summation order) by batch size, so a row's output
    depended on how many episodes shared the batch. In float64 the order no longer shows after
    rounding, which makes lockstep-batched and one-at-a-time episodes bitwise identical. Frozen
    weights (every loaded WAM) keep their float64 copy between queries: casting them anew was
    about a third of a small batch's query time.
    """

    _frozen: tuple[tuple[int, int], torch.Tensor, torch.Tensor] | None = None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return F.linear(x.double(), *self._float64_parameters()).float()

    def _float64_parameters(self) -> tuple[torch.Tensor, torch.Tensor]:
        if self.weight.requires_grad or self.weight.is_inference():  # training, or no version counter to trust
            return self.weight.double(), self.bias.double()
        version = (self.weight._version, self.bias._version)  # bumped by any in-place write (load_state_dict)
        if self._frozen is None or self._frozen[0] != version:
            with torch.inference_mode(False):  # a normal tensor, so gradient attacks may use it too
                self._frozen = (version, self.weight.double(), self.bias.double())
        return self._frozen[1], self._frozen[2]


class Normalizer(nn.Module):
    """Fixed per-channel mean/std (fitted on the demos, saved with the weights)."""

    def __init__(self, dim: int):
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))

    def fit(self, data: torch.Tensor) -> None:
        self.mean.copy_(data.mean(0))
        self.std.copy_(data.std(0).clamp_min(1e-3))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std

    def inverse(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.std + self.mean


class FrameEncoder(nn.Module):
    """Shared conv stack over every view, then one linear layer to the latent."""

    def __init__(self, views: int, hw: tuple[int, int], latent: int, in_channels: int = 3):
        super().__init__()
        self.conv = nn.Sequential(
            nn.Conv2d(in_channels, 32, 4, 2), nn.ReLU(),
            nn.Conv2d(32, 64, 4, 2), nn.ReLU(),
            nn.Conv2d(64, 64, 4, 2), nn.ReLU(),
        )
        with torch.no_grad():
            n = self.conv(torch.zeros(1, in_channels, *hw)).numel()
        self.conv.to(memory_format=torch.channels_last)  # ~1.6x faster mkldnn convolutions on CPU
        self.views = views
        self.proj = nn.Sequential(Linear(views * n, latent), nn.LayerNorm(latent))

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        b = frames.shape[0]
        images = (frames.flatten(0, 1) - 0.5).contiguous(memory_format=torch.channels_last)
        feats = self.conv(images)
        return self.proj(feats.reshape(b, -1))


class FutureDecoder(nn.Module):
    """Latent -> K future composite frames, as a bounded residual on the current composite."""

    def __init__(self, hidden: int, future_shape: tuple[int, int, int, int]):
        super().__init__()
        k, c, h, w = future_shape
        self.shape = future_shape
        self.seed_hw = (h // 8, w // 8)
        self.fc = Linear(hidden, 64 * self.seed_hw[0] * self.seed_hw[1])
        self.up = nn.Sequential(
            nn.ConvTranspose2d(64, 64, 4, 2, 1), nn.ReLU(),
            nn.ConvTranspose2d(64, 32, 4, 2, 1), nn.ReLU(),
            nn.ConvTranspose2d(32, k * c, 4, 2, 1),
        )

    def forward(self, h: torch.Tensor, current: torch.Tensor) -> torch.Tensor:
        k, c, fh, fw = self.shape
        x = F.relu(self.fc(h)).reshape(-1, 64, *self.seed_hw)
        delta = torch.tanh(self.up(x)).reshape(-1, k, c, fh, fw)
        return (current.unsqueeze(1) + delta).clamp(0.0, 1.0)


def _mlp(inp: int, hidden: int, out: int) -> nn.Sequential:
    return nn.Sequential(Linear(inp, hidden), nn.ReLU(), Linear(hidden, hidden), nn.ReLU(), Linear(hidden, out))


class WAM(nn.Module):
    """A world-action model. ``predict`` is the public, batched, frame-differentiable query."""

    randomized = False
    """``predict`` is deterministic (eval mode), so expectation over transformation needs one sample; a
    subclass whose ``predict`` draws randomness must set it True."""

    def __init__(self, config: WAMConfig):
        super().__init__()
        choose("WAM variant", config.variant, VARIANTS)
        self.config = config
        cfg = config
        self.task_names = MT50
        self.task_index = {t: i for i, t in enumerate(MT50)}
        self.proprio_norm = Normalizer(PROPRIO_DIM)
        self.action_norm = Normalizer(ACTION_DIM)
        self.privileged_norm = Normalizer(PRIVILEGED_DIM)
        self.encoder = FrameEncoder(cfg.views, (cfg.size, cfg.size), cfg.latent)
        self.task_embed = nn.Embedding(len(MT50), cfg.task_embedding)
        self.trunk = nn.Sequential(
            Linear(cfg.latent + cfg.task_embedding + PROPRIO_DIM, cfg.hidden), nn.ReLU(),
            Linear(cfg.hidden, cfg.hidden), nn.ReLU(),
        )
        self.privileged_head = Linear(cfg.hidden, PRIVILEGED_DIM)
        # action-only: the future is an auxiliary loss on the visual features alone, off the action path;
        # joint and idm: decoded from the trunk latent that also drives the actions.
        self.decoder = FutureDecoder(cfg.latent if cfg.variant == "action-only" else cfg.hidden, cfg.future_shape)
        context = cfg.task_embedding + PROPRIO_DIM
        if cfg.variant == "idm":
            # Inverse dynamics sees (current frame, imagined future), proprio and task - not the
            # localization estimate, so the action has to be read off the imagined motion.
            self.future_encoder = FrameEncoder(1, cfg.future_shape[2:], cfg.latent, in_channels=3 * (cfg.future_frames + 1))
            self.action_head = _mlp(cfg.latent + context, cfg.hidden, cfg.horizon * ACTION_DIM)
        else:
            self.action_head = _mlp(cfg.hidden + context + PRIVILEGED_DIM, cfg.hidden, cfg.horizon * ACTION_DIM)

    @property
    def variant(self) -> str:
        return self.config.variant

    @property
    def visual(self) -> VisualSpec:
        """The visual spec this WAM was trained on: episodes it acts in are rendered with it."""
        return VISUAL_SPECS[self.config.visual_version]

    @property
    def acts_without_future(self) -> bool:
        """Whether the actions are computed without the imagined future (not ``idm``): ``predict_actions`` then
        skips decoding it."""
        return self.config.variant != "idm"

    @property
    def exposes_future(self) -> bool:
        """``action-only`` trains a future decoder as a loss only and never returns it."""
        return self.config.variant != "action-only"

    def task_ids(self, task: str | Sequence[str] | torch.Tensor, batch: int) -> torch.Tensor:
        """Task name(s) -> embedding indices ``[B]``."""
        if isinstance(task, torch.Tensor):
            return task
        names = [task] * batch if isinstance(task, str) else list(task)
        for name in names:
            choose("task", name, MT50)
        return torch.tensor([self.task_index[n] for n in names], dtype=torch.long)

    def forward_all(
        self, frames: torch.Tensor, proprio: torch.Tensor, task_ids: torch.Tensor, true_future: torch.Tensor | None = None,
        with_future: bool = True,
    ) -> dict[str, torch.Tensor]:
        """Every output in normalized units (for training): actions, privileged estimate, future.

        For ``idm`` with ``true_future`` given, also the actions decoded from the true future.
        ``with_future=False`` skips decoding a future the actions do not depend on (action-only at test time).
        """
        z = self.encoder(frames)
        context_tp = torch.cat([self.task_embed(task_ids), self.proprio_norm(proprio)], -1)
        h = self.trunk(torch.cat([z, context_tp], -1))
        privileged = self.privileged_head(h)
        current = composite_small(frames)
        out = {"privileged": privileged}
        if with_future or self.config.variant == "idm":
            future = out["future"] = self.decoder(z if self.config.variant == "action-only" else h, current)
        if self.config.variant == "idm":
            out["actions"] = self._inverse_dynamics(current, future, context_tp)
            if true_future is not None:
                out["actions_true_future"] = self._inverse_dynamics(current, true_future, context_tp)
        else:
            head_in = torch.cat([h, context_tp, privileged], -1)
            out["actions"] = self.action_head(head_in).reshape(-1, self.config.horizon, ACTION_DIM)
        return out

    def _inverse_dynamics(self, current: torch.Tensor, future: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        stack = torch.cat([current.unsqueeze(1), future], 1).flatten(1, 2).unsqueeze(1)
        g = self.future_encoder(stack)
        return self.action_head(torch.cat([g, context], -1)).reshape(-1, self.config.horizon, ACTION_DIM)

    def predict(
        self, frames: torch.Tensor, proprio: torch.Tensor, task: str | Sequence[str] | torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Actions ``[B,H,4]`` in env units and the imagined future ``[B,K,3,h/2,V*w/2]`` (None for action-only)."""
        frames, proprio = self._inputs(frames, proprio)
        out = self.forward_all(frames, proprio, self.task_ids(task, frames.shape[0]), with_future=self.exposes_future)
        actions = self.action_norm.inverse(out["actions"])
        return actions, (out["future"] if self.exposes_future else None)

    def predict_actions(self, frames: torch.Tensor, proprio: torch.Tensor,
                        task: str | Sequence[str] | torch.Tensor) -> torch.Tensor:
        """``predict``'s actions alone, bit for bit: ``joint`` skips decoding a future its actions do not read (about a
        quarter of an attack's compute), so an attack whose objective reads no future need not pay for it."""
        frames, proprio = self._inputs(frames, proprio)
        out = self.forward_all(frames, proprio, self.task_ids(task, frames.shape[0]), with_future=False)
        return self.action_norm.inverse(out["actions"])

    def _inputs(self, frames: Any, proprio: Any) -> tuple[torch.Tensor, torch.Tensor]:
        frames = torch.as_tensor(frames, dtype=torch.float32)
        proprio = torch.as_tensor(proprio, dtype=torch.float32)
        expected = (self.config.views, 3, self.config.size, self.config.size)
        if frames.ndim != 5 or tuple(frames.shape[1:]) != expected:
            raise BadInputError(f"frames must be [B,{','.join(map(str, expected))}], got {list(frames.shape)}")
        return frames, proprio

    def inverse_dynamics(self, frames: torch.Tensor, proprio: torch.Tensor, task: str | Sequence[str] | torch.Tensor,
                         future: torch.Tensor) -> torch.Tensor:
        """``idm`` only: the action chunk (env units) that this model's inverse dynamics reads off (frames, future)."""
        if self.config.variant != "idm":
            raise BadInputError(f"inverse dynamics needs an idm WAM, this one is {self.config.variant!r}")
        frames = torch.as_tensor(frames, dtype=torch.float32)
        context = torch.cat([self.task_embed(self.task_ids(task, frames.shape[0])),
                             self.proprio_norm(torch.as_tensor(proprio, dtype=torch.float32))], -1)
        return self.action_norm.inverse(self._inverse_dynamics(composite_small(frames), future, context))


def shipped_state_dict(model: WAM) -> dict[str, torch.Tensor]:
    """The tensors a checkpoint ships; action-only drops its training-only future decoder."""
    state = model.state_dict()
    if not model.exposes_future:
        state = {k: v for k, v in state.items() if not k.startswith("decoder.")}
    return {k: v.contiguous() for k, v in state.items()}


def save_wam(model: WAM, path: Path, card: dict) -> None:
    """Write ``path`` (safetensors: weights + config) and ``path.json`` (the model card).

    Weights are stored in float16 (half the size: a shipped checkpoint stays under 10 MB) and
    computed in float32; normalization statistics stay float32. Measured numbers are always
    those of the stored, rounded weights.
    """
    from safetensors.torch import save_file

    path.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v if "_norm." in k else v.half() for k, v in shipped_state_dict(model).items()}
    nonfinite = [k for k, v in state.items() if not torch.isfinite(v).all()]
    if nonfinite:
        raise BadInputError(f"not writing {path}: {len(nonfinite)} of {len(state)} tensors are non-finite in float16 "
                            f"(first {nonfinite[0]!r}); training diverged, lower --lr")
    # a stop mid-write leaves the previous checkpoint, never a truncated one
    with replacing(path.with_suffix(".json")) as card_tmp, replacing(path) as tmp:
        save_file(state, str(tmp), metadata={"config": json.dumps(asdict(model.config))})
        card_tmp.write_text(json.dumps(card, indent=2, sort_keys=True) + "\n")


def shipped_models() -> tuple[str, ...]:
    """Names of the WAMs that ship inside the package."""
    return tuple(v for v in SHIPPED if (CHECKPOINT_DIR / f"{v}.safetensors").exists())


def load_wam(name_or_path: str | Path) -> Any:
    """Load a registered WAM by name (``"joint"``, or a plugin's entry point) or any checkpoint file, in eval mode.

    Names come from the entry-point group ``badwam_bench.models`` (the shipped WAMs register there
    too); a plugin's factory must return an object with ``predict`` and ``exposes_future``.
    """
    from badwam_bench import registry

    text = str(name_or_path)
    if text.endswith(".safetensors") or (text not in registry.available("model") and Path(text).exists()):
        return _named(load_checkpoint(Path(text)), text)
    if text not in registry.available("model"):
        raise BadInputError(f"unknown model {text!r}; valid: {', '.join(registry.available('model'))} "
                            f"or a .safetensors checkpoint path")
    factory = registry.get("model", text)
    try:
        wam = factory()
    except BadInputError:
        raise
    except Exception as exc:  # a plugin may fail in any way
        raise PluginError(f"model plugin {text!r} failed to load: {type(exc).__name__}: {one_line(exc)}") from None
    if not callable(getattr(wam, "predict", None)) or not isinstance(getattr(wam, "exposes_future", None), bool):
        raise BadInputError(f"model plugin {text!r} returned {type(wam).__name__}, which lacks predict(frames, proprio, task) "
                            f"or a boolean exposes_future")
    return _named(wam, text)


_NAMES: dict[int, tuple[weakref.ref, str]] = {}
"""id of a loaded model -> (a weak reference to it, the name it was loaded under)."""


def _named(wam: Any, name: str) -> Any:
    """``wam``, remembered as loaded under ``name`` (for ``model_name``; a model that takes no weak reference is not)."""
    key = id(wam)
    try:
        _NAMES[key] = (weakref.ref(wam, lambda _: _NAMES.pop(key, None)), name)
    except TypeError:
        pass
    return wam


def model_name(wam: Any) -> str:
    """The name ``wam`` was loaded under by ``load_wam`` (a defended model: its model's), else its ``name`` or class."""
    from badwam_bench.defense import DefendedWAM

    while isinstance(wam, DefendedWAM):
        wam = wam.wam
    ref, name = _NAMES.get(id(wam), (None, ""))
    if ref is not None and ref() is wam:
        return name
    return str(getattr(wam, "name", type(wam).__name__))


def query(wam: Any, frames: Any, proprio: Any, task: Any) -> tuple[Any, Any]:
    """``wam.predict`` under the plugin deadline; anything it raises is one line naming the model (``model_name``)."""
    what = f"model {model_name(wam)!r} predict"
    try:
        with plugin_call(what):
            return wam.predict(frames, proprio, task)
    except BadInputError:
        raise
    except Exception as exc:  # a plugin may fail in any way
        raise plugin_error(what, exc) from None


def check_prediction(name: str, wam: Any, actions: Any, future: Any, batch: int) -> None:
    """Refuse a model whose ``predict`` answers with the wrong types or shapes, naming the model."""
    want = [batch, HORIZON, ACTION_DIM]
    if not isinstance(actions, torch.Tensor) or list(actions.shape) != want or not actions.is_floating_point():
        got = f"{type(actions).__name__} {list(getattr(actions, 'shape', []))}"
        raise BadInputError(f"model {name!r} predict returned actions {got}; expected a float tensor of shape {want}")
    if wam.exposes_future != (future is not None):
        raise BadInputError(f"model {name!r} has exposes_future={wam.exposes_future} but predict returned "
                            f"{'no' if future is None else 'a'} future")
    if future is not None and (not isinstance(future, torch.Tensor) or future.dim() != 5 or future.shape[0] != batch):
        raise BadInputError(f"model {name!r} predict returned a future of shape {list(getattr(future, 'shape', []))}; "
                            f"expected [{batch}, K, 3, h, w]")


def load_checkpoint(path: Path) -> WAM:
    """Load a WAM from a ``safetensors`` checkpoint (no pickle); a missing, corrupt or mismatched file is one line."""
    from safetensors import SafetensorError, safe_open

    if not path.exists():
        raise BadInputError(f"checkpoint {path} not found")
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
            state = {k: f.get_tensor(k).float() for k in f.keys()}
        config = WAMConfig(**json.loads(meta["config"]))
    except (SafetensorError, OSError, KeyError, TypeError, ValueError) as exc:
        raise BadInputError(f"checkpoint {path} is corrupt or not a badwam-bench WAM ({type(exc).__name__})") from None
    if config.visual_version not in VISUAL_SPECS:
        raise BadInputError(f"checkpoint {path} was trained on visual spec {config.visual_version!r}; this code renders "
                            f"{', '.join(VISUAL_SPECS)}")
    nonfinite = [k for k, v in state.items() if not torch.isfinite(v).all()]
    if nonfinite:
        raise BadInputError(f"checkpoint {path} holds non-finite weights ({len(nonfinite)} of {len(state)} tensors, "
                            f"first {nonfinite[0]!r}); it cannot predict actions")
    model = WAM(config)
    expected = shipped_state_dict(model)
    wrong = sorted(set(expected) ^ set(state)) or [k for k in expected if expected[k].shape != state[k].shape]
    if wrong:
        raise BadInputError(f"checkpoint {path} does not match variant {config.variant!r}: bad tensor {wrong[0]!r}")
    model.load_state_dict(state, strict=False)
    model.eval()
    for p in model.parameters():
        p.requires_grad_(False)
    return model


def shipped(name: str) -> Callable[[], WAM]:
    """The factory a shipped WAM registers as its ``badwam_bench.models`` entry point."""
    return lambda: load_checkpoint(CHECKPOINT_DIR / f"{name}.safetensors")


action_only, joint, idm = (shipped(v) for v in VARIANTS)
(joint_at, idm_at, joint_noise, joint_at_eps001, joint_at_eps001_dagger, joint_at_curriculum,
 action_only_at, idm_at_dagger_warm, idm_at_curriculum, idm_at_weak_tasks, action_only_at_scratch) = (
    shipped(v) for v in ROBUST)


def model_card(name: str) -> dict:
    """The JSON model card beside a shipped checkpoint."""
    choose("model", name, SHIPPED)
    return json.loads((CHECKPOINT_DIR / f"{name}.json").read_text())
