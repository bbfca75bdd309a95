"""The defense protocol and the wrapper that makes a defended WAM a WAM (protocol §5).

A defense turns one observation ``[V,3,h,w]`` into ``views`` transformed copies; the defended
WAM queries the model on all of them in one batch and averages actions (and futures) over the
copies. Attacks, detectors and the runner see a model with the ordinary ``predict`` and need no
special case. Randomness comes from per-episode generators bound at every replan.
"""

from __future__ import annotations

import copy
from typing import Any, ClassVar

import numpy as np
import torch

from badwam_bench.sim.envs import VisualSpec, visual_of
from badwam_bench.errors import BadInputError, plugin_error
from badwam_bench.running.watchdog import plugin_call


class Defense:
    """Base class for defenses; a plugin subclasses it and overrides ``transform`` (and ``params``).

    A plugin may also define ``identity() -> str`` (e.g. a hash of the weights it loads): with its distribution's
    version and ``revision`` it is part of every stored result's key (``provenance.plugin_id``).
    """

    name: ClassVar[str]
    views: int = 1
    """How many transformed copies ``transform`` returns per observation (the ensemble size)."""
    passthrough: ClassVar[bool] = False
    """True only for the ``none`` defense: the model is then queried unwrapped."""
    revision: ClassVar[int] = 0
    """Part of every result's key: bump it when ``transform`` or ``backward`` changes a number, so a store never
    serves results of the older code (a third-party plugin's distribution version is in the key too)."""
    aggregate: str = "mean"
    """How the model's outputs on the ``views`` copies become one: their ``mean``, or their per-coordinate ``median``."""
    deterministic: ClassVar[bool] = False
    """True when ``transform`` draws nothing from its generator: EOT's copies would be identical, so an
    attack takes one (the defended WAM checks, at every call, that the generator did not move)."""

    def params(self) -> dict[str, Any]:
        """The parameters that identify this defense's results in the store."""
        return {}

    def transform(self, frames: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """``[V,3,h,w]`` float32 in [0,1] -> ``[views,V,3,h,w]`` float32."""
        raise NotImplementedError

    def backward(self, grad: np.ndarray, frames: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Gradient w.r.t. ``frames`` given ``grad`` w.r.t. the views, for white-box adaptive attacks.

        ``rng`` replays the draws ``transform`` made for these views. Default: BPDA with the identity
        (Athalye et al., 2018), i.e. the sum over views; override it where the transform moves pixels.
        """
        return grad.sum(0)


class _ThroughDefense(torch.autograd.Function):
    """Apply a (non-differentiable, OpenCV) defense; backward is the defense's approximate gradient."""

    @staticmethod
    def forward(ctx: Any, frames: torch.Tensor, wrapper: DefendedWAM, rngs: list[np.random.Generator]) -> torch.Tensor:
        ctx.wrapper, ctx.replays = wrapper, []
        ctx.save_for_backward(frames)
        views = []
        for f, g in zip(frames.detach().numpy(), rngs):
            if ctx.needs_input_grad[0]:  # only a white-box query's backward replays this row's draws
                ctx.replays.append(copy.deepcopy(g))
            views.append(wrapper.transform_one(f, g))
        return torch.from_numpy(np.stack(views))

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> tuple[torch.Tensor, None, None]:
        (frames,) = ctx.saved_tensors
        defense = ctx.wrapper.defense
        out = [checked_backward(defense, g, f, r) for g, f, r in zip(grad.numpy(), frames.numpy(), ctx.replays)]
        return torch.from_numpy(np.stack(out)), None, None


def checked_backward(defense: Defense, grad: np.ndarray, frames: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """``defense.backward`` for one observation, its answer checked: a float array of the frames' shape, finite."""
    name = getattr(defense, "name", type(defense).__name__)
    try:
        with plugin_call(f"defense plugin {name!r} backward"):
            out = defense.backward(grad, frames, rng)
    except BadInputError:
        raise
    except Exception as exc:  # a plugin may fail in any way; one line naming it
        raise plugin_error(f"defense plugin {name!r} backward", exc) from None
    if not isinstance(out, np.ndarray) or out.shape != frames.shape or not np.issubdtype(out.dtype, np.floating):
        got = f"{type(out).__name__} {getattr(out, 'dtype', '')} {list(getattr(out, 'shape', []))}"
        raise BadInputError(f"defense plugin {name!r} backward returned {got.strip()}; expected a float array of the "
                            f"frames' shape {list(frames.shape)}")
    if not np.isfinite(out).all():
        raise BadInputError(f"defense plugin {name!r} backward returned non-finite gradient values")
    return out.astype(np.float32, copy=False)


class DefendedWAM:
    """``defense`` in front of ``wam``: itself a WAM with ``predict`` and ``exposes_future``."""

    def __init__(self, wam: Any, defense: Defense):
        self.wam, self.defense = wam, defense
        self.exposes_future = wam.exposes_future
        self.randomized = not defense.deterministic or getattr(wam, "randomized", True)
        self._rngs: list[np.random.Generator] | None = None

    @property
    def visual(self) -> VisualSpec:
        """The wrapped WAM's visual spec (a defense changes what the model sees, not what is rendered)."""
        return visual_of(self.wam)

    def bind(self, rngs: list[np.random.Generator]) -> None:
        """The generators for the next queries, one per episode of the batch (rows repeat them in order)."""
        self._rngs = list(rngs)

    def transform_one(self, frames: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Run the defense on one observation and check what it returned."""
        name = getattr(self.defense, "name", type(self.defense).__name__)
        before = rng.bit_generator.state if self.defense.deterministic else None
        try:
            with plugin_call(f"defense plugin {name!r} transform"):
                views = self.defense.transform(frames, rng)
        except BadInputError:
            raise
        except Exception as exc:  # a plugin may fail in any way; one line naming it
            raise plugin_error(f"defense plugin {name!r}", exc) from None
        expected = (self.defense.views, *frames.shape)
        if not isinstance(views, np.ndarray) or views.dtype != np.float32 or views.shape != expected:
            got = f"{type(views).__name__} {getattr(views, 'dtype', '')} {list(getattr(views, 'shape', []))}"
            raise BadInputError(f"defense plugin {name!r} returned {got.strip()}; expected float32 array of shape {list(expected)}")
        if not np.isfinite(views).all():
            raise BadInputError(f"defense plugin {name!r} returned non-finite pixel values")
        if before is not None and rng.bit_generator.state != before:
            raise BadInputError(f"defense plugin {name!r} declares deterministic = True but its transform draws from the "
                                "generator; declare deterministic = False")
        return views

    def predict(self, frames: torch.Tensor, proprio: torch.Tensor, task: Any) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Query the model on every defended view of every row and average the outputs over views."""
        views, proprio, tasks, rows, n = self._views(frames, proprio, task)
        actions, future = self.wam.predict(views, proprio, tasks)
        pool = self._pool
        return pool(actions.unflatten(0, (rows, n))), None if future is None else pool(future.unflatten(0, (rows, n)))

    @property
    def acts_without_future(self) -> bool:
        """Whether ``predict_actions`` gives ``predict``'s actions bit for bit without decoding a future: a
        deterministic defense in front of a model that does."""
        return not self.randomized and getattr(self.wam, "acts_without_future", False)

    def predict_actions(self, frames: torch.Tensor, proprio: torch.Tensor, task: Any) -> torch.Tensor:
        """``predict``'s actions alone, with the same draws: a shipped WAM behind the defense skips its future."""
        views, proprio, tasks, rows, n = self._views(frames, proprio, task)
        if getattr(self.wam, "acts_without_future", False):
            actions = self.wam.predict_actions(views, proprio, tasks)
        else:
            actions = self.wam.predict(views, proprio, tasks)[0]
        return self._pool(actions.unflatten(0, (rows, n)))

    @property
    def _pool(self) -> Any:
        """How the views' outputs become one: the defense's ``aggregate``, median or mean."""
        return _median if self.defense.aggregate == "median" else _mean

    def _views(self, frames: Any, proprio: Any, task: Any) -> tuple[torch.Tensor, torch.Tensor, Any, int, int]:
        """Every row's defended views, flattened into one batch, with each row's proprio and task repeated per view."""
        frames = torch.as_tensor(frames, dtype=torch.float32)
        rows = frames.shape[0]
        if self._rngs is None and not self.defense.deterministic:
            name = getattr(self.defense, "name", type(self.defense).__name__)
            raise BadInputError(f"defense {name!r} draws random views: bind one generator per episode before querying, "
                                f"e.g. defended.bind([np.random.default_rng(seed)])")
        streams = self._rngs or [np.random.default_rng(0)]  # a deterministic defense never draws from it
        if rows % len(streams):
            raise BadInputError(f"defended query of {rows} rows does not repeat the {len(streams)} bound episodes")
        views = _ThroughDefense.apply(frames, self, [streams[i % len(streams)] for i in range(rows)])
        n = views.shape[1]
        if isinstance(task, str):
            tasks: Any = task
        elif isinstance(task, torch.Tensor):
            tasks = task.repeat_interleave(n)
        else:
            tasks = [t for t in task for _ in range(n)]
        return views.flatten(0, 1), torch.as_tensor(proprio).repeat_interleave(n, 0), tasks, rows, n


def _mean(outputs: torch.Tensor) -> torch.Tensor:
    return outputs.mean(1)


def _median(outputs: torch.Tensor) -> torch.Tensor:
    """The per-coordinate median over the views (dimension 1); for an even count, the mean of the middle two, so it
    is symmetric and its gradient reaches both."""
    ordered = outputs.sort(dim=1).values
    n = ordered.shape[1]
    return ordered[:, (n - 1) // 2:n // 2 + 1].mean(1)


def defend(wam: Any, defense: Defense) -> Any:
    """The defended model; the ``none`` defense returns ``wam`` itself (no overhead)."""
    return wam if defense.passthrough else DefendedWAM(wam, defense)
