"""Checking submissions against a results store: every number must be what the store gives for the entry."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from badwam_bench.errors import BadInputError
from badwam_bench.leaderboard.protocol import SUITES
from badwam_bench.leaderboard.records import describe_record, record_key
from badwam_bench.publishing.submit import store_results
from badwam_bench.leaderboard.validation import TOLERANCE, Submission


def compare(data: dict[str, Any], store: Any) -> str | None:
    """Why ``data``'s numbers differ from what ``store`` gives for its entry, or None when they match."""
    try:
        expected, protocol, code_version = store_results(store, data["plugin"]["entry_point"], data["kind"],
                                                         SUITES[data["protocol"]["name"]], data["mode"])
    except BadInputError as exc:
        return f"does not match --db: {exc}"
    if code_version != data["code_version"]:
        return f"does not match --db: code_version {data['code_version']!r}, the store's runs have {code_version!r}"
    if protocol != data["protocol"]:
        field = next(k for k in protocol if protocol[k] != data["protocol"].get(k))
        return f"does not match --db: protocol {field} differs from what the store gives"
    want = {record_key(r): r for r in expected}
    have = {record_key(r): r for r in data["results"]}
    for key in sorted(set(want) | set(have)):
        if key not in want:
            return f"does not match --db: the store has no {describe_record(have[key])}"
        if key not in have:
            return f"does not match --db: missing {describe_record(want[key])}, which the store has"
        diff = _differs(have[key], want[key])
        if diff:
            return f"does not match --db: {describe_record(have[key])}: {diff}"
    return None


def _differs(have: Any, want: Any, where: str = "") -> str | None:
    if isinstance(want, dict):
        if not isinstance(have, dict) or set(have) != set(want):
            return f"{where or 'record'} has fields {sorted(have) if isinstance(have, dict) else have}, the store {sorted(want)}"
        for k in sorted(want):
            d = _differs(have[k], want[k], f"{where}.{k}" if where else k)
            if d:
                return d
        return None
    if isinstance(want, list):
        if not isinstance(have, list) or len(have) != len(want):
            return f"{where} has {len(have) if isinstance(have, list) else have} values, the store {len(want)}"
        for i, (h, w) in enumerate(zip(have, want)):
            d = _differs(h, w, f"{where}[{i}]")
            if d:
                return d
        return None
    if isinstance(want, (bool, str)) or isinstance(have, (bool, str)) or want is None or have is None:
        return None if have == want else f"{where} {have!r}, the store gives {want!r}"
    return None if abs(float(have) - float(want)) <= TOLERANCE else f"{where} {have!r}, the store gives {want!r}"


def match_store(subs: list[Submission], db: Path) -> tuple[list[Submission], list[str]]:
    """(the submissions whose numbers match the store ``db``, one error line per one that does not)."""
    from badwam_bench.results.store import Store

    matched, errors = [], []
    with Store(db, readonly=True) as store:
        for sub in subs:
            problem = compare(sub.data, store)
            if problem:
                errors.append(f"{sub.path}: {problem}")
            else:
                matched.append(sub)
    return matched, errors
