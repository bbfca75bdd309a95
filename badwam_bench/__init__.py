"""badwam-bench: closed-loop adversarial robustness of world-action models on Meta-World.

Public API (stable): ``load_wam``, ``Episode``, ``run_episode``, ``evaluate``, ``EpisodeResult``.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless software rendering; must precede any mujoco import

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
