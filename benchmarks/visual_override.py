"""A WAM shown frames of another visual spec: how the benchmarks time v1 rendering against v2 on one model."""

from __future__ import annotations

from typing import Any

from badwam_bench.sim.envs import VisualSpec, visual_spec
from badwam_bench.models import load_wam


class RenderedWith:
    """``wam`` queried as usual, but its episodes rendered with ``visual`` (a timing device, not a benchmark result)."""

    def __init__(self, wam: Any, visual: VisualSpec):
        self.wam, self.visual = wam, visual
        self.exposes_future = wam.exposes_future

    def predict(self, frames: Any, proprio: Any, task: Any) -> Any:
        return self.wam.predict(frames, proprio, task)


class V1Loader:
    """A picklable loader (for the runner's worker processes): the named WAM, rendered with visual spec v1."""

    def __call__(self, name: str) -> RenderedWith:
        return RenderedWith(load_wam(name), visual_spec("v1"))
