"""Success rates with 95% confidence intervals (Wilson score), exact McNemar tests, per-task tables, and detection
ROC metrics (scikit-learn)."""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np

# scikit-learn is imported where it is used: every CLI command imports this module. The Wilson interval and the exact
# binomial test are closed forms written here rather than SciPy's ``binomtest``: importing ``scipy.stats`` cost about a
# second of every ``run``, ``submit`` and ``leaderboard`` start-up, and ``tests/test_report.py`` holds both to SciPy.

Z95 = NormalDist().inv_cdf(0.975)
"""The two-sided 95% normal quantile of the Wilson interval."""


def wilson_interval(successes: int, trials: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of ``successes`` of ``trials`` (no continuity correction), as SciPy's
    ``binomtest(k, n).proportion_ci(method="wilson")`` gives it."""
    n, p = trials, successes / trials
    center, spread = p + z * z / (2 * n), z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    scale = 1 + z * z / n
    return (max(0.0, (center - spread) / scale), min(1.0, (center + spread) / scale))


def binomial_two_sided_p(k: int, n: int) -> float:
    """The exact two-sided binomial test of ``k`` of ``n`` against a fair coin: twice the smaller tail, at most 1
    (integer arithmetic, so it is exact for any ``n``)."""
    tail = sum(math.comb(n, i) for i in range(min(k, n - k) + 1))
    return min(1.0, 2 * tail / 2**n)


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
        return wilson_interval(self.successes, self.trials)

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


@dataclass(frozen=True)
class TaskMean:
    """Mean over tasks of per-task success fractions (protocol §7), with a 95% CI.

    With equal episodes per task the mean is the pooled rate and the Wilson interval of the pooled
    counts is used; otherwise a stratified normal interval whose per-task variances use the
    Agresti-Coull-style adjusted rate (k+1)/(n+2), so a task at 0% or 100% still carries uncertainty.
    """

    rates: tuple[Rate, ...]

    @property
    def value(self) -> float:
        return sum(r.value for r in self.rates) / len(self.rates) if self.rates else float("nan")

    @property
    def ci(self) -> tuple[float, float]:
        if not self.rates:
            return (float("nan"), float("nan"))
        if len({r.trials for r in self.rates}) == 1:
            return Rate(sum(r.successes for r in self.rates), sum(r.trials for r in self.rates)).ci
        adjusted = [((r.successes + 1) / (r.trials + 2), r.trials + 2) for r in self.rates]
        var = sum(p * (1 - p) / n for p, n in adjusted) / len(self.rates) ** 2
        half = 1.959964 * var**0.5
        return (max(0.0, self.value - half), min(1.0, self.value + half))

    def __str__(self) -> str:
        lo, hi = self.ci
        return f"{100 * self.value:5.1f}% [{100 * lo:.1f}, {100 * hi:.1f}]"


def mean_success(by_task: dict[str, Rate]) -> TaskMean:
    """Success as protocol §7 defines it: the mean over tasks of each task's success fraction."""
    return TaskMean(tuple(r for r in by_task.values() if r.trials))


def worst_case(outcomes: list[dict[tuple[str, int], bool]]) -> dict[tuple[str, int], bool]:
    """Per episode ``(task, seed)`` that every condition ran: whether it succeeded under all of them."""
    shared = set.intersection(*(set(o) for o in outcomes)) if outcomes else set()
    return {k: all(o[k] for o in outcomes) for k in shared}


def robust_success(outcomes: list[dict[tuple[str, int], bool]]) -> TaskMean:
    """RobustBench's per-sample worst case (protocol §7): an episode ``(task, seed)`` is robust only if it
    succeeds under every attack of the set; counted over the episodes every attack ran, meaned over tasks."""
    counts: dict[str, list[int]] = defaultdict(lambda: [0, 0])
    for (task, _), ok in worst_case(outcomes).items():
        counts[task][0] += int(ok)
        counts[task][1] += 1
    return mean_success({task: Rate(*c) for task, c in sorted(counts.items())})


@dataclass(frozen=True)
class Paired:
    """Two conditions on the same episodes: the discordant counts and the exact McNemar p-value."""

    episodes: int
    first_only: int  # episodes the first condition succeeds on and the second fails
    second_only: int

    @property
    def p_value(self) -> float:
        """Two-sided exact McNemar test: the discordant episodes split as a fair coin under equality."""
        n = self.first_only + self.second_only
        return 1.0 if n == 0 else binomial_two_sided_p(self.first_only, n)


def paired(first: dict[tuple[str, int], bool], second: dict[tuple[str, int], bool]) -> Paired:
    """Compare two conditions' per-episode outcomes on the ``(task, seed)`` episodes both ran (protocol §7)."""
    shared = set(first) & set(second)
    return Paired(len(shared), sum(first[k] and not second[k] for k in shared),
                  sum(second[k] and not first[k] for k in shared))


MAX_FPR = 0.05
BOOTSTRAP_RESAMPLES = 200


def alarm_threshold(clean_peaks: list[float], max_fpr: float = MAX_FPR) -> float:
    """The episode-level alarm threshold: the lowest t such that at most ``max_fpr`` of the clean episodes have a
    peak score above t (an episode alarms when its highest replan score is strictly above t).

    Written out rather than read off scikit-learn's ROC: the deployer's rule is one number fixed on clean episodes
    alone, and ties at t must not alarm, so the clean false-positive rate never exceeds ``max_fpr``.
    """
    ordered = sorted(clean_peaks, reverse=True)
    allowed = int(np.floor(max_fpr * len(ordered) + 1e-9))
    return float(ordered[allowed]) if allowed < len(ordered) else float("-inf")


def protected(success: dict[tuple[str, int], bool], peaks: dict[tuple[str, int], float],
              threshold: float) -> dict[tuple[str, int], bool]:
    """Per attacked episode: protected if it still succeeded, or if its peak score is above the alarm ``threshold``
    (protocol §9). An attack that stops attacking to evade a detector leaves the robot safe, and counts as such."""
    return {k: bool(ok) or peaks[k] > threshold for k, ok in success.items()}


@dataclass(frozen=True)
class Detection:
    """A detector's ROC summary against one attack: AUROC and TPR at 5% FPR, each with a bootstrap 95% CI."""

    auroc: float
    auroc_ci: tuple[float, float]
    tpr: float
    tpr_ci: tuple[float, float]
    negatives: int
    positives: int
    fpr_curve: tuple[float, ...]
    tpr_curve: tuple[float, ...]


def _roc(neg: np.ndarray, pos: np.ndarray) -> tuple[float, float, np.ndarray, np.ndarray]:
    from sklearn.metrics import roc_auc_score, roc_curve

    labels = np.r_[np.zeros(len(neg)), np.ones(len(pos))]
    scores = np.r_[neg, pos]
    fpr, tpr, _ = roc_curve(labels, scores, drop_intermediate=False)
    # protocol §6: the operating point is the lowest threshold whose FPR is still <= 5%
    return float(roc_auc_score(labels, scores)), float(tpr[fpr <= MAX_FPR].max()), fpr, tpr


def _resampled_roc(neg: np.ndarray, pos: np.ndarray) -> tuple[float, float]:
    """AUROC and TPR@5%FPR of one bootstrap resample, the same numbers as ``_roc``, from the two classes sorted.

    Written out rather than calling scikit-learn: its input checks cost about 2 ms a call, and every report pays
    them 200 times per cell. AUROC is the Mann-Whitney statistic (a tie counts one half), which is the area under
    the ROC curve; the TPR is read at every distinct score as a threshold, as ``roc_curve`` places them.
    ``tests/test_report.py`` checks both against scikit-learn."""
    neg, pos = np.sort(neg), np.sort(pos)
    below = np.searchsorted(neg, pos, "left")
    auroc = float((below + 0.5 * (np.searchsorted(neg, pos, "right") - below)).sum() / (len(neg) * len(pos)))
    thresholds = np.unique(np.r_[neg, pos])
    fpr = (len(neg) - np.searchsorted(neg, thresholds, "left")) / len(neg)
    tpr = (len(pos) - np.searchsorted(pos, thresholds, "left")) / len(pos)
    return auroc, float(tpr[fpr <= MAX_FPR].max(initial=0.0))


def detection(negatives: list[np.ndarray], positives: list[np.ndarray], seed: int = 0,
              resamples: int = BOOTSTRAP_RESAMPLES) -> Detection:
    """ROC metrics from per-episode score arrays (negatives: clean episodes, positives: attacked ones).

    The CIs come from a cluster bootstrap that resamples whole episodes within each class, since
    replans of one episode are correlated.
    """
    neg, pos = np.concatenate(negatives), np.concatenate(positives)
    auroc, tpr, _, _ = _roc(neg, pos)
    rng = np.random.default_rng(seed)
    boot = []
    for _ in range(resamples):
        n = np.concatenate([negatives[i] for i in rng.integers(0, len(negatives), len(negatives))])
        p = np.concatenate([positives[i] for i in rng.integers(0, len(positives), len(positives))])
        boot.append(_resampled_roc(n, p))
    lo, hi = np.percentile(np.array(boot), [2.5, 97.5], axis=0)
    from sklearn.metrics import roc_curve

    labels = np.r_[np.zeros(len(neg)), np.ones(len(pos))]
    fpr_curve, tpr_curve, _ = roc_curve(labels, np.r_[neg, pos])  # corner points only, for plotting
    return Detection(auroc, (float(lo[0]), float(hi[0])), tpr, (float(lo[1]), float(hi[1])), len(neg), len(pos),
                     tuple(np.round(fpr_curve, 5).tolist()), tuple(np.round(tpr_curve, 5).tolist()))
