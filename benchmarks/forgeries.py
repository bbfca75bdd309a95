"""Forged submissions against `badwam-bench leaderboard`: each must be refused, and the script says by which rule.

    python benchmarks/forgeries.py --sample 10 --out results/forgeries.md

Each forgery edits a committed submission (or makes a synthetic one) the way a forger would: consistent with itself
(values and CIs recomputed from the forged outcomes), so that validation alone passes where it can. Each is then
published on its own board (with the entries it needs beside it) by the real CLI, verification included, into a
scratch folder. The table gives the first line of each refusal, or "ACCEPTED". Episodes re-run for verification are
the CPU cost; the table gives the wall time of each.
"""

from __future__ import annotations

import argparse
import copy
import json
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from badwam_bench.leaderboard.protocol import SUITES, Condition
from badwam_bench.leaderboard import dumps
from badwam_bench.publishing.submit import success_record

REPO = Path(__file__).resolve().parent.parent
PUBLISHED = REPO / "leaderboard" / "submissions"
SUITE = SUITES["quick"]


def _load(name: str) -> dict:
    return json.loads((PUBLISHED / f"{name}.json").read_text())


def _all_success(data: dict, pick: Callable[[dict], bool]) -> dict:
    """Every outcome of the records ``pick`` selects set to success ('-' included), values and CIs recomputed."""
    for i, r in enumerate(data["results"]):
        if "outcomes" in r and pick(r):
            c = Condition(r["attack"], r["adaptive"], r["evade"], r["track"])
            outcomes = {(t, s): True for t in SUITE.tasks for s in SUITE.seeds}
            new = success_record(r["metric"], r["model"], r["defense"], c, outcomes, SUITE)
            data["results"][i] = {**r, **{k: new[k] for k in ("value", "ci", "episodes", "outcomes")}}
    return data


def _synthetic_model(future: bool) -> dict:
    sys.path.insert(0, str(REPO))
    from tests import synthetic as syn

    data = syn.defense("perfect-wam", lambda m, c: syn.survivors(50), kind="model").data
    if not future:  # claims it imagines no future: its img-pres runs are not required
        data["protocol"]["conditions"] = [c for c in data["protocol"]["conditions"] if "img-pres" not in c["attack"]]
        data["results"] = [r for r in data["results"] if "img-pres" not in r.get("attack", "")]
    return data


def _synthetic_detector() -> dict:
    sys.path.insert(0, str(REPO))
    from tests import synthetic as syn

    data = syn.detector("sync", lambda m, c: 0.3).data
    r = next(r for r in data["results"] if r["metric"] == "detection")
    r["tpr"], r["tpr_ci"], r["auroc"], r["auroc_ci"] = 0.99, [0.98, 1.0], 0.999, [0.99, 1.0]
    return data


def _hidden_clean_cost() -> dict:
    data = _load("blur")
    clean = next(r for r in data["results"] if r["metric"] == "success" and r["attack"] == "none" and r["model"] == "joint")
    undefended = next(r for r in data["results"] if r["metric"] == "undefended_success" and r["model"] == "joint")
    undefended.update(outcomes=clean["outcomes"], value=clean["value"], ci=clean["ci"])
    return data


def _set(name: str, edit: Callable[[dict], None]) -> dict:
    data = _load(name)
    edit(data)
    return data


def _renamed() -> dict:
    """joint's results submitted as the robust joint-at."""
    data = _load("joint")
    data["name"] = data["plugin"]["entry_point"] = "joint-at"
    data["protocol"]["models"] = ["joint-at"]
    for part in (data["protocol"]["conditions"], data["results"]):
        for r in part:
            r["model"] = "joint-at"
    return data


FORGERIES: dict[str, tuple[Callable[[], dict], tuple[str, ...]]] = {
    "an uninstalled model, every episode a success": (lambda: _synthetic_model(True), ()),
    "an uninstalled model claiming no future (its img-pres runs dropped)": (lambda: _synthetic_model(False), ()),
    "joint-at with every record a success": (lambda: _all_success(_load("joint-at"), lambda r: True), ()),
    "joint-at with its white-box records a success": (
        lambda: _all_success(_load("joint-at"), lambda r: r["track"] == "white-box"), ()),
    "joint-at with its warm apgd check a success": (
        lambda: _all_success(_load("joint-at"), lambda r: r.get("params") == {"warm": True}), ()),
    "a detector's tpr and auroc set to 0.99 / 0.999": (_synthetic_detector, ()),
    "blur's defended clean run copied into its undefended record": (_hidden_clean_cost, ("joint",)),
    "a fake code_version": (lambda: _set("blur", lambda d: d.__setitem__("code_version", "0.3.1")), ()),
    "no provenance (no checkpoint or plugin hash)": (lambda: _set("blur", lambda d: d.pop("provenance")), ()),
    "a checkpoint hash that is not the installed one": (
        lambda: _set("blur", lambda d: d["provenance"]["models"].__setitem__("joint", "joint@000000000000")), ()),
    "another plugin version than the installed one": (
        lambda: _set("blur", lambda d: d["plugin"].__setitem__("version", "9.9.9")), ()),
    "joint's results submitted as joint-at": (_renamed, ()),
}


def publish(data: dict, extra: tuple[str, ...], sample: int, seed: int) -> tuple[int, str, float]:
    """(exit status, first line of stderr, seconds) of publishing ``data`` (and the committed ``extra`` entries)."""
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "subs"
        folder.mkdir()
        (folder / f"{data['name']}.json").write_text(dumps(copy.deepcopy(data)))
        for name in extra:
            shutil.copy(PUBLISHED / f"{name}.json", folder / f"{name}.json")
        start = time.perf_counter()
        proc = subprocess.run(["badwam-bench", "leaderboard", "--submissions", str(folder), "--out", str(Path(tmp) / "out"),
                               "--verify-sample", str(sample), "--verify-seed", str(seed)],
                              capture_output=True, text=True)
        lines = [line for line in proc.stderr.splitlines() if line.startswith("error:")]
        return proc.returncode, (lines[0] if lines else ""), time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sample", type=int, default=10, help="--verify-sample for each publication.")
    parser.add_argument("--seed", type=int, default=0, help="--verify-seed for each publication.")
    parser.add_argument("--out", type=Path, default=None, help="Also write the table to this markdown file.")
    args = parser.parse_args()
    rows = ["| forgery | verdict | seconds |", "|---|---|---|"]
    for what, (make, extra) in FORGERIES.items():
        code, line, seconds = publish(make(), extra, args.sample, args.seed)
        verdict = line.replace("|", "\\|") if code else "ACCEPTED"
        rows.append(f"| {what} | {verdict} | {seconds:.0f} |")
        print(rows[-1], flush=True)
    table = "\n".join(rows) + "\n"
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(table)
    print(table)


if __name__ == "__main__":
    main()
