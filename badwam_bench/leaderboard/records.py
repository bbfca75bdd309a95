"""The record codec every leaderboard stage shares: per-episode outcome strings and a record's identity."""

from __future__ import annotations

import json
from typing import Any

from badwam_bench.leaderboard.protocol import Condition, Suite


def encode(outcomes: dict[tuple[str, int], bool], suite: Suite) -> dict[str, str]:
    """Per-episode outcomes as one string per task in the protocol's seed order: '1' success, '0' failure,
    '-' not run (a cascade skipped the episode: it had already failed in its track)."""
    return {t: "".join("-" if (t, s) not in outcomes else "1" if outcomes[(t, s)] else "0" for s in suite.seeds)
            for t in suite.tasks}


def decode(encoded: dict[str, str], seeds: list[int]) -> dict[tuple[str, int], bool]:
    """Outcomes for the worst case: an episode not run ('-') was already decided as a failure in its track."""
    return {(t, s): bit == "1" for t, bits in encoded.items() for s, bit in zip(seeds, bits)}


def record_key(r: dict[str, Any]) -> tuple:
    return (r.get("metric", ""), r.get("model", ""), r.get("defense", ""), r.get("attack", ""), bool(r.get("adaptive")),
            r.get("evade", ""), r.get("detector", ""), r.get("level", ""), json.dumps(r.get("params", {}), sort_keys=True))


def describe_record(r: dict[str, Any]) -> str:
    c = Condition(r.get("attack", "?"), bool(r.get("adaptive")), r.get("evade", "") or "")
    parts = [r.get("metric"), r.get("model"), r.get("defense"), c.label(), r.get("detector"), r.get("level")]
    return " ".join(str(p) for p in parts if p)
