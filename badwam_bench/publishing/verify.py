"""Verifying a board before it is published: re-run a seeded sample of every entry's episodes and compare.

Validation checks that a submission is well formed and consistent with itself; it cannot tell an honest file from
a forged one that is consistent. Publishing therefore re-runs, from each entry's own configuration and with the
installed plugins, a random sample of the episodes the entry reports (success, undefended, strength-check,
evading-attack and protected outcomes alike), and refuses the board when one re-run outcome differs, naming the
entry, the condition, the task and the seed. An entry whose plugin or checkpoint is not installed, or whose
recorded plugin identities and checkpoint hashes are not the installed ones, cannot be verified and is refused.

A forgery that changes m of an entry's n sampled-from outcomes escapes a sample of k with probability
C(n - m, k) / C(n, k) (about (1 - m/n)^k): ``docs/leaderboard.md`` tabulates it.
"""

from __future__ import annotations

import hashlib
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from badwam_bench.errors import BadInputError
from badwam_bench.leaderboard.protocol import SUITES, RequiredRun, required_records
from badwam_bench.leaderboard.records import describe_record, record_key
from badwam_bench.leaderboard.validation import Submission, claimed_runs
from badwam_bench.publishing.protocol_runs import installed_runs, run_config
from badwam_bench.publishing.submit import entry_point, provenance
from badwam_bench.version import VERIFY_SAMPLE

SAMPLED = ("success", "undefended_success", "strength_check", "attack_success", "protected")
"""The records with per-episode outcomes; detection records are checked against their own ROC points instead."""


@dataclass(frozen=True)
class Draw:
    """One sampled episode of one entry: the record it comes from, the run that produced it, and the stated outcome."""

    entry: str
    record: dict[str, Any]
    run: RequiredRun
    task: str
    seed: int
    stated: bool


@dataclass
class Verification:
    """What publishing checked: per entry, the episodes it re-ran; the wall time it took."""

    draws: list[Draw]
    seconds: float

    def summary(self, subs: list[Submission], sample: int, seed: int) -> dict[str, Any]:
        """A JSON-ready account of the check, written beside the board as ``verification.json``: per entry, the
        sha256 of the submission file it checked and the episodes it re-ran."""
        from badwam_bench.version import CODE_VERSION

        entries = {s.name: {"sha256": hashlib.sha256(s.path.read_bytes()).hexdigest(), "episodes": []} for s in subs}
        for d in self.draws:
            entries[d.entry]["episodes"].append({"record": describe_record(d.record), "task": d.task, "seed": d.seed,
                                                 "outcome": int(d.stated)})
        return {"code_version": CODE_VERSION, "sample": sample, "seed": seed, "episodes": len(self.draws),
                "seconds": round(self.seconds, 1), "entries": entries}


def installed_problem(sub: Submission) -> str | None:
    """Why ``sub`` cannot be verified on this machine (its plugin missing or another version, a recorded identity or
    checkpoint hash that is not the installed one), or None."""
    data, kind = sub.data, sub.kind
    name = data["plugin"]["entry_point"]
    ep = entry_point(kind, name)
    want = f"{data['plugin']['distribution']}=={data['plugin']['version']}"
    if ep is None:
        return f"cannot be verified: the {kind} {name!r} is not installed here (pip install {want})"
    dist = getattr(ep, "dist", None)
    have = f"{dist.name}=={dist.version}" if dist else "unknown"
    if have != want:
        return f"cannot be verified: the installed {kind} {name!r} is {have}, the submission was computed with {want}"
    runs = _runs(sub)
    claimed = claimed_runs(data)
    if set(runs) != set(claimed):
        (run, which), *_ = sorted([(r, "lacks") for r in set(runs) - set(claimed)]
                                  + [(r, "holds") for r in set(claimed) - set(runs)])
        return (f"cannot be verified: its conditions claim another variant than the installed {kind} {name!r} (it "
                f"{which} {run.model} {run.condition.label()}): an imagined future or a differentiable detector")
    installed = provenance(runs)
    for part in ("models", "plugins"):
        stated = data["provenance"][part]
        for key in sorted(set(stated) | set(installed[part])):
            if stated.get(key) != installed[part].get(key):
                have, want = (repr(d[key]) if key in d else "absent" for d in (installed[part], stated))
                return (f"cannot be verified: {part[:-1]} {key!r} is {have} in this entry's installed runs, the "
                        f"submission records {want}")
    return None


def _runs(sub: Submission) -> list[RequiredRun]:
    return installed_runs(sub.kind, sub.data["plugin"]["entry_point"], SUITES[sub.data["protocol"]["name"]], optional=True)


def draws(sub: Submission, sample: int, seed: int) -> list[Draw]:
    """``sample`` episodes drawn without replacement from every outcome ``sub`` states, seeded by (``seed``, entry)."""
    by_key = {record_key(r): run for run in _runs(sub) for r in required_records(run)}
    candidates = []
    for r in sub.data["results"]:
        if r["metric"] not in SAMPLED:
            continue
        run = by_key.get(record_key(r))
        if run is None:
            raise BadInputError(f"{sub.path}: cannot be verified: {describe_record(r)} is not a record the installed "
                                f"plugins' protocol produces")
        for task, bits in sorted(r["outcomes"].items()):
            candidates += [Draw(sub.name, r, run, task, s, bit == "1")
                           for s, bit in zip(sub.seeds, bits) if bit in "01"]
    entropy = int.from_bytes(hashlib.sha256(f"{seed}/{sub.name}".encode()).digest()[:8], "big")
    picked = np.random.default_rng(entropy).choice(len(candidates), size=min(sample, len(candidates)), replace=False)
    return [candidates[i] for i in sorted(picked)]


def verify(subs: list[Submission], sample: int = VERIFY_SAMPLE, seed: int = 0, workers: int = 2,
           progress: bool = True) -> tuple[Verification, list[str]]:
    """Re-run ``sample`` episodes of every entry of ``subs`` into a throw-away store: (what was checked, one error line
    per entry that cannot be verified or whose re-run differs from what it states). An entry that cannot be verified
    here (a plugin or checkpoint that is not installed) refuses the board before any episode runs: the re-runs of the
    others (a quarter of an hour for the quick board) could not make it publishable."""
    from badwam_bench.running.execution import execute
    from badwam_bench.results.metrics import protected
    from badwam_bench.running.provenance import scores_key
    from badwam_bench.results.store import Store

    if sample < 1:
        raise BadInputError(f"--verify-sample must be >= 1, got {sample}")
    start = time.perf_counter()
    errors: list[str] = []
    todo: list[Draw] = []
    for sub in subs:
        try:
            problem = installed_problem(sub)
            todo += [] if problem else draws(sub, sample, seed)
        except BadInputError as exc:
            problem = str(exc).removeprefix(f"{sub.path}: ")
        if problem:
            errors.append(f"{sub.path}: {problem}")
    if errors:
        return Verification([], time.perf_counter() - start), sorted(errors)
    configs: dict[Any, set[tuple[str, int]]] = {}
    for d in todo:
        configs.setdefault(run_config(d.run), set()).add((d.task, d.seed))
    refused = set()
    with tempfile.TemporaryDirectory(prefix="badwam-verify-") as folder, Store(Path(folder) / "verify.sqlite") as store:
        if configs:
            episodes = max(s for pairs in configs.values() for _, s in pairs) + 1
            tasks = sorted({t for pairs in configs.values() for t, _ in pairs})
            execute(list(configs), tasks, episodes, workers=workers, store=store, progress=progress,
                    only=configs)
        for d in todo:
            key = run_config(d.run).key()
            outcome = next(bool(e["success"]) for e in store.episodes(key) if (e["task"], e["seed"]) == (d.task, d.seed))
            if d.record["metric"] == "protected":
                detector = next(x for x in run_config(d.run).plugins.detectors if x.name == d.record["detector"])
                peak = float(np.max(store.scores(key)[scores_key(detector)][(d.task, d.seed)]))
                outcome = protected({(d.task, d.seed): outcome}, {(d.task, d.seed): peak},
                                    d.record["threshold"])[(d.task, d.seed)]
            if outcome != d.stated and d.entry not in refused:
                refused.add(d.entry)
                sub = next(s for s in subs if s.name == d.entry)
                errors.append(f"{sub.path}: verification failed: {describe_record(d.record)} on {d.task} seed {d.seed} "
                              f"states {'success' if d.stated else 'failure'}, a re-run gives "
                              f"{'success' if outcome else 'failure'}")
    return Verification(todo, time.perf_counter() - start), sorted(errors)
