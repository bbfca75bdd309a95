"""badwam-bench: closed-loop adversarial robustness of world-action models on Meta-World.

Public API (stable): ``load_wam``, ``Episode``, ``run_episode``, ``evaluate``, ``EpisodeResult``.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless software rendering; must precede any mujoco import
# oneDNN picks its convolution kernels by the CPU's vector width, and an AVX-512 kernel sums in another order than an
# AVX2 one: a last-bit difference that a closed-loop episode grows into another outcome. Capping it at AVX2 (which
# every x86-64 machine that runs the suite has) gives every machine the published numbers; it is read at the first
# convolution, so it holds as long as badwam_bench is imported before one runs.
os.environ.setdefault("ONEDNN_MAX_CPU_ISA", "AVX2")

import importlib
from typing import Any

from badwam_bench.version import CODE_VERSION

_API = {"MT10": "sim.envs", "MT50": "sim.envs", "Episode": "sim.envs", "WAM": "models", "load_wam": "models",
        "shipped_models": "models", "EpisodeResult": "running.runner", "evaluate": "running.plan",
        "run_episode": "running.runner"}
__all__ = sorted(_API)
__version__ = CODE_VERSION


def __getattr__(name: str) -> Any:
    """The public API, imported on first use: the CLI starts (and reports a machine that cannot render) without MuJoCo."""
    if name in _API:
        return getattr(importlib.import_module(f"badwam_bench.{_API[name]}"), name)
    raise AttributeError(f"module 'badwam_bench' has no attribute {name!r}")
