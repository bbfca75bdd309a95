"""badwam-bench: closed-loop adversarial robustness of world-action models on Meta-World.

Public API (stable): ``load_wam``, ``Episode``, ``run_episode``, ``evaluate``, ``EpisodeResult``.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # headless software rendering; must precede any mujoco import

from badwam_bench.envs import MT10, MT50, Episode
from badwam_bench.models import WAM, load_wam, shipped_models
from badwam_bench.runner import EpisodeResult, evaluate, run_episode

__all__ = ["MT10", "MT50", "WAM", "Episode", "EpisodeResult", "evaluate", "load_wam", "run_episode", "shipped_models"]
__version__ = "0.1.0"
