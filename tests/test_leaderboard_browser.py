"""The generated leaderboard page in a real headless browser (Debian's Chromium, driven by Playwright).

Checks that the tables and SVG plots render, that clicking a header sorts the rows, that a submission
named ``<script>alert(1)</script>`` shows as text (no dialog, no injected element), and that the console
stays free of errors. A screenshot is saved beside the page (and to ``$LEADERBOARD_SCREENSHOT`` if set).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from badwam_bench import leaderboard as lb
from badwam_bench.metrics import Rate, mean_success
from tests.conftest import run_cli

sync_api = pytest.importorskip("playwright.sync_api")
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium (installed by .ci/run)")

EVIL = "<script>alert(1)</script>"
TASKS = ("push-v3", "reach-v3")
TRIALS = 10


def _success(metric: str, defense: str, attack: str, adaptive: bool, successes: tuple[int, ...]) -> dict:
    rates = {t: Rate(s, TRIALS) for t, s in zip(TASKS, successes)}
    mean = mean_success(rates)
    return {"metric": metric, "model": "joint", "defense": defense, "attack": attack, "adaptive": adaptive,
            "value": round(mean.value, 6), "ci": [round(x, 6) for x in mean.ci], "episodes": TRIALS * len(TASKS),
            "per_task": {t: {"successes": r.successes, "trials": r.trials} for t, r in rates.items()}}


def _common(name: str, kind: str, entry_point: str) -> dict:
    return {"schema_version": 1, "name": name, "kind": kind, "authors": ["Test Author"], "link": "https://example.org/x",
            "plugin": {"distribution": "test-plugins", "entry_point": entry_point, "version": "1.0"},
            "command": f"badwam-bench run --tasks push-v3,reach-v3 --episodes {TRIALS} --attack none,spsa,pgd",
            "code_version": "0.2.0",
            "protocol": {"models": ["joint"], "tasks": list(TASKS), "episodes": TRIALS, "seeds": list(range(TRIALS)),
                         "run_seeds": [0], "attacks": ["pgd", "spsa"], "eps": [0.03], "budget": [16]}}


def defense(name: str, entry_point: str, clean: tuple[int, int], spsa: tuple[int, int], pgd: tuple[int, int]) -> dict:
    results = []
    for adaptive in ((False,) if entry_point == "none" else (False, True)):
        for attack, counts in (("spsa", spsa), ("pgd", pgd)):
            shift = 1 if adaptive else 0
            results.append(_success("success", entry_point, attack, adaptive, tuple(max(0, c - shift) for c in counts)))
    results.append(_success("success", entry_point, "none", False, clean))
    if entry_point != "none":
        results += [_success("undefended_success", "none", "none", False, (10, 9)),
                    _success("undefended_success", "none", "spsa", False, (9, 8)),
                    _success("undefended_success", "none", "pgd", False, (2, 1))]
    return {**_common(name, "defense", entry_point), "results": results}


def detector(name: str, strength: float) -> dict:
    results = []
    for attack, k in (("spsa", 1.0), ("pgd", 1.5)):
        power = 1 / (1 + strength * k)
        fpr = [0.0, 0.05, 0.1, 0.25, 0.5, 0.75, 1.0]
        tpr = [0.0, *[round(min(1.0, x ** power), 6) for x in fpr[1:]]]
        for level in ("replan", "episode"):
            base = {"model": "joint", "defense": "none", "attack": attack, "adaptive": False, "detector": name, "level": level}
            auroc = round(sum((fpr[i + 1] - fpr[i]) * (tpr[i + 1] + tpr[i]) / 2 for i in range(len(fpr) - 1)), 6)
            n = {"negatives": 200, "positives": 200}
            results += [{"metric": "auroc", **base, "value": auroc, "ci": [round(auroc * 0.9, 6), round(min(1, auroc * 1.05), 6)], **n},
                        {"metric": "tpr_at_5fpr", **base, "value": tpr[1], "ci": [round(tpr[1] * 0.5, 6), round(min(1, tpr[1] * 1.5), 6)], **n},
                        {"metric": "roc", **base, "fpr": fpr, "tpr": tpr}]
    return {**_common(name, "detector", name), "results": results}


@pytest.fixture(scope="module")
def page_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("leaderboard")
    subs = root / "submissions"
    subs.mkdir()
    files = {
        "none.json": defense("none", "none", (10, 9), (9, 8), (2, 1)),
        "alpha.json": defense("alpha", "alpha", (10, 8), (9, 8), (6, 5)),
        "beta.json": defense("beta", "beta", (7, 6), (7, 6), (5, 4)),
        "evil.json": defense(EVIL, "evil", (9, 9), (9, 9), (8, 8)),
        "det-a.json": detector("det-a", 2.0),
        "det-b.json": detector("det-b", 0.5),
    }
    for filename, data in files.items():
        (subs / filename).write_text(json.dumps(data, indent=2))
    good, errors = lb.load_submissions(subs)
    assert not errors and len(good) == len(files)
    proc = run_cli("leaderboard", "--submissions", str(subs), "--out", str(root))
    assert proc.returncode == 0, proc.stderr
    return root / "index.html"


def _column(page, table: str, index: int) -> list[str]:
    return page.locator(f"{table} tbody tr").evaluate_all(
        f"rows => rows.map(r => r.cells[{index}].textContent.trim())")


def test_leaderboard_page_in_chromium(page_file: Path) -> None:
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM)
        try:
            page = browser.new_page(viewport={"width": 1300, "height": 900})
            errors, dialogs = [], []
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.on("dialog", lambda d: (dialogs.append(d.message), d.dismiss()))
            page.on("request", lambda r: errors.append(f"network request {r.url}") if r.url != page_file.as_uri() else None)
            page.goto(page_file.as_uri())
            page.wait_for_load_state("load")

            page.screenshot(path=str(page_file.with_name("leaderboard.png")), full_page=True)  # as first shown
            if os.environ.get("LEADERBOARD_SCREENSHOT"):
                page.screenshot(path=os.environ["LEADERBOARD_SCREENSHOT"], full_page=True)

            # tables and plots render
            defenses = "#defenses-joint-table"
            assert page.locator(defenses).is_visible()
            assert page.locator(f"{defenses} tbody tr").count() == 4
            assert page.locator("#detectors-joint-none-table tbody tr").count() == 2
            bars = page.locator("svg.bars")
            assert bars.count() == 1 and bars.is_visible()
            assert bars.locator("rect").count() >= 4 * 3 and bars.bounding_box()["height"] > 100
            rocs = page.locator("svg.roc")
            assert rocs.count() == 2 and rocs.first.is_visible()
            assert page.locator("svg.roc polyline").count() == 4
            assert page.locator("table.heat td.cell[style]").count() > 0

            # ranking: worst-case attacked success, highest first; the clean-drop flag on beta (-30 pp)
            names = _column(page, defenses, 1)
            assert names == [EVIL, "alpha", "beta", "none"]
            flagged = page.locator(f"{defenses} tbody tr", has=page.locator(".flag"))
            assert flagged.count() == 1 and "beta" in flagged.inner_text()

            # sorting a column reorders the rows (and toggles)
            page.locator(f"{defenses} thead th", has_text="rank").click()
            assert _column(page, defenses, 0) == ["4", "3", "2", "1"]
            assert page.locator(f"{defenses} thead th").first.get_attribute("aria-sort") == "descending"
            page.locator(f"{defenses} thead th", has_text="clean success").click()
            clean = [float(x.split("%")[0]) for x in _column(page, defenses, 5)]
            assert clean == sorted(clean) and _column(page, defenses, 1) == ["beta", "alpha", EVIL, "none"]
            page.locator(f"{defenses} thead th", has_text="clean success").click()
            assert [float(x.split("%")[0]) for x in _column(page, defenses, 5)] == sorted(clean, reverse=True)
            page.locator(f"{defenses} thead th", has_text="submission").click()
            assert _column(page, defenses, 1) == sorted(names, key=str.lower)

            # the script-named submission is text, not markup
            assert page.locator(f"{defenses} tbody td a", has_text=EVIL).count() == 1
            assert page.locator("script").count() == 2  # the embedded data and the page's own script
            assert page.evaluate("JSON.parse(document.getElementById('leaderboard-data').textContent)"
                                 ".submissions.map(s => s.name)").count(EVIL) == 1
            assert "6 submissions" in page.locator("#download-data").inner_text()  # the page's script ran

            assert dialogs == []
            assert errors == []
        finally:
            browser.close()
