"""Running an entry's protocol in one go: every required run, as a cascade or as a full grid, resumable.

AutoAttack's standard mode runs its attacks in sequence, each only on the points still robust, and
reports the number a full grid would. The cascade does the same per track: each attack runs only on
the (task, seed) episodes that the clean run and every stronger attack of its track left successful.
Robust success is a per-episode worst case, so it is identical to the full grid's by construction;
only the per-attack rates change meaning (they are over the episodes each attack ran).
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass
from typing import Any

from tqdm import tqdm

from badwam_bench.errors import BadInputError
from badwam_bench.leaderboard.protocol import MODES, Cascade, RequiredRun, Suite
from badwam_bench.publishing.protocol_runs import installed_runs, run_config
from badwam_bench.publishing.submit import StoreView


@dataclass
class ProtocolRun:
    """What one ``run_protocol`` did: episodes the protocol holds in all, run now, found stored, pruned."""

    total: int
    ran: int
    stored: int
    pruned: int


def stages(runs: list[RequiredRun]) -> list[list[RequiredRun]]:
    """The runs in cascade stages: first every run outside a chain (clean, undefended, detector), then the k-th
    attack of every (model, track) chain together, so each stage keeps every worker busy."""
    chains: dict[tuple[str, str], list[RequiredRun]] = defaultdict(list)
    for r in runs:
        if r.chain:
            chains[(r.model, r.chain)].append(r)
    depth = max((len(c) for c in chains.values()), default=0)
    return [[r for r in runs if not r.chain]] + [[c[k] for c in chains.values() if k < len(c)] for k in range(depth)]


def run_protocol(kind: str, name: str, suite: Suite, store: Any, mode: str = "cascade", workers: int = 2,
                 executor: str = "local", address: str | None = None, batch_size: int = 10,
                 progress: bool = True, checks: tuple[dict[str, Any], ...] = ()) -> ProtocolRun:
    """Run every episode the ``kind`` entry ``name`` needs under ``suite`` into ``store``; a rerun resumes.

    ``checks`` adds optional strength checks (parameter sets of ``CONVERGENCE_CHECKS``) to the white-box
    chain. One progress bar covers the whole protocol: episodes run now, found in the store, or pruned
    by the cascade (already failed in their track) all advance it.
    """
    from badwam_bench.running.execution import execute, validate
    from badwam_bench.running.configs import check_trained_tasks

    if mode not in MODES:
        raise BadInputError(f"unknown mode {mode!r}; valid: {', '.join(MODES)}")
    runs = [r for r in installed_runs(kind, name, suite, optional=bool(checks))
            if not r.optional or dict(r.params) in [dict(c) for c in checks]]
    configs = {r: run_config(r) for r in runs}
    for config in configs.values():  # every run is checked before the first episode, not when its stage comes
        check_trained_tasks(config, suite.tasks, False)
        validate(config)
    keys = {r: configs[r].key() for r in runs}
    view = StoreView(store, suite)
    cascade = Cascade(view.pairs, mode)
    stats = ProtocolRun(len(runs) * len(view.pairs), 0, 0, 0)
    bar = tqdm(total=stats.total, desc=f"{name} ({suite.name}, {mode})", unit="ep", disable=not progress)
    try:
        for stage in stages(runs):
            wanted = {r: cascade.wanted(r) for r in stage}
            stored = {r: set(view.outcomes(keys[r])) & wanted[r] for r in stage}
            skipped = sum(len(view.pairs) - len(wanted[r]) for r in stage)
            found = sum(len(s) for s in stored.values())
            stats.pruned += skipped
            stats.stored += found
            bar.update(skipped + found)
            bar.set_postfix(pruned=stats.pruned, stored=stats.stored)
            new = execute([configs[r] for r in stage], list(suite.tasks), suite.episodes, workers, store,
                          batch_size=batch_size, executor=executor, address=address,
                          only={configs[r]: wanted[r] for r in stage}, bar=bar, validated=True)
            stats.ran += sum(len(rows) for rows in new.values())
            for r in stage:
                cascade.record(r, view.outcomes(keys[r]))
    finally:
        bar.close()
    return stats
