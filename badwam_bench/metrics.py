"""Success rates with 95% confidence intervals (Wilson score, via SciPy) and per-task tables."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass

from scipy.stats import binomtest


@dataclass(frozen=True)
class Rate:
    """A success fraction with its 95% Wilson interval."""

    successes: int
    trials: int

    @property
    def value(self) -> float:
        return self.successes / self.trials if self.trials else float("nan")

    @property
    def ci(self) -> tuple[float, float]:
        if not self.trials:
            return (float("nan"), float("nan"))
        ci = binomtest(self.successes, self.trials).proportion_ci(confidence_level=0.95, method="wilson")
        return (float(ci.low), float(ci.high))

    def __str__(self) -> str:
        lo, hi = self.ci
        return f"{100 * self.value:5.1f}% [{100 * lo:.1f}, {100 * hi:.1f}]"


def success_by_task(results: Iterable) -> dict[str, Rate]:
    """Per-task success rates from episode results (anything with ``task`` and ``success``)."""
    counts: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    for r in results:
        counts[r.task][0] += int(r.success)
        counts[r.task][1] += 1
    return {task: Rate(*c) for task, c in counts.items()}


def mean_success(by_task: dict[str, Rate]) -> Rate:
    """Mean over tasks; with equal episodes per task this is the pooled rate, so its Wilson CI applies."""
    return Rate(sum(r.successes for r in by_task.values()), sum(r.trials for r in by_task.values()))
