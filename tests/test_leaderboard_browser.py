"""The generated leaderboard page in a real headless browser (Debian's Chromium, driven by Playwright).

Checks that the headline chart is in the first screenful at laptop size, that the tables render
without sideways scrolling, that clicking a header sorts the rows, that a submission whose author is
``<script>alert(1)</script>`` shows it as text (no dialog, no injected element), and that the console
stays free of errors. Screenshots are saved beside the page (and to ``$LEADERBOARD_SCREENSHOT``).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from badwam_bench import leaderboard as lb
from tests import synthetic as syn
from tests.conftest import run_cli

sync_api = pytest.importorskip("playwright.sync_api")
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium (installed by .ci/run)")

EVIL = "<script>alert(1)</script>"
LAPTOP = {"width": 1366, "height": 768}


def _authored(sub, author: str):
    """The submission with ``author`` as its author (names are refused outside lower-case words; authors are free text)."""
    sub.data["authors"] = [author]
    return sub


def rate(clean: int, query: int, white: int):
    return lambda m, c: syn.survivors(clean if c.attack == "none" else white if c.track == "white-box" else query)


@pytest.fixture(scope="module")
def page_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("leaderboard")
    subs = root / "submissions"
    subs.mkdir()
    entries = [syn.defense("none", rate(50, 20, 5)), syn.defense("alpha", rate(50, 35, 30)),
               syn.defense("beta", rate(38, 30, 28)), _authored(syn.defense("evil", rate(49, 44, 40)), EVIL),
               syn.defense("my-wam", rate(50, 25, 10), kind="model"),
               syn.detector("det-a", lambda m, c: 0.03 if c.evade else 0.4),
               syn.detector("det-b", lambda m, c: 0.3 if c.evade else 0.35)]
    for sub in entries:
        (subs / sub.path.name).write_text(json.dumps(sub.data, indent=2))
    good, errors = lb.load_submissions(subs)
    assert not errors and len(good) == len(entries)
    proc = run_cli("leaderboard", "--submissions", str(subs), "--out", str(root), "--verify-sample", "0")  # synthetic
    assert proc.returncode == 0, proc.stderr
    return root / "index.html"


def _column(page, table: str, index: int) -> list[str]:
    return page.locator(f"{table} tbody tr").evaluate_all(f"rows => rows.map(r => r.cells[{index}].textContent.trim())")


def test_leaderboard_page_in_chromium(page_file: Path) -> None:
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM)
        try:
            page = browser.new_page(viewport=LAPTOP)
            errors, dialogs = [], []
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.on("dialog", lambda d: (dialogs.append(d.message), d.dismiss()))
            page.on("request", lambda r: errors.append(f"network request {r.url}") if r.url != page_file.as_uri() else None)
            page.goto(page_file.as_uri())
            page.wait_for_load_state("load")

            # the answer first: the first screenful holds the first headline chart, whole
            page.screenshot(path=str(page_file.with_name("first-screen.png")))
            if os.environ.get("LEADERBOARD_SCREENSHOT"):
                page.screenshot(path=os.environ["LEADERBOARD_SCREENSHOT"])
            chart = page.locator("figure.headline svg").first
            box = chart.bounding_box()
            assert chart.is_visible() and box["y"] >= 0 and box["y"] + box["height"] <= LAPTOP["height"], box
            assert chart.locator("rect").count() >= 4 * 4
            assert page.evaluate("document.documentElement.scrollWidth") <= LAPTOP["width"]  # no sideways scroll
            table = "#entries-joint-table"
            wrap = page.locator(table).locator("xpath=..")
            assert wrap.evaluate("w => w.scrollWidth <= w.clientWidth"), "the ranked table scrolls sideways"
            page.screenshot(path=str(page_file.with_name("leaderboard.png")), full_page=True)

            # rules and protocol are folded away; the details open on click
            assert not page.locator("#rules li").first.is_visible()
            page.locator("#rules summary").click()
            assert page.locator("#rules li").first.is_visible()

            # ranking: the script-authored entry first; alpha and beta cannot be told apart (shared rank)
            assert _column(page, table, 1) == ["evil", "alpha", "beta", "none"]
            assert _column(page, table, 0) == ["1", "2", "2", "4"]
            flagged = page.locator(f"{table} tbody td.flag")
            assert flagged.count() == 1 and "-24.0 pp" in flagged.inner_text()  # beta's clean cost
            assert page.locator("#entries-models-table tbody tr").count() == 1
            assert _column(page, "#detectors-joint-table", 1) == ["det-b", "det-a"]

            # sorting a column reorders the rows (and toggles)
            page.locator(f"{table} thead th", has_text="clean").first.click()
            clean = [float(x.split("%")[0]) for x in _column(page, table, 7)]
            assert clean == sorted(clean) and _column(page, table, 1)[0] == "beta"
            page.locator(f"{table} thead th", has_text="clean").first.click()
            assert [float(x.split("%")[0]) for x in _column(page, table, 7)] == sorted(clean, reverse=True)
            page.locator(f"{table} thead th", has_text="entry").click()
            assert _column(page, table, 1) == sorted(["evil", "alpha", "beta", "none"], key=str.lower)

            # the script-authored submission's author is text, not markup
            assert page.locator("#submissions-table tbody td", has_text=EVIL).count() == 1
            assert page.locator("script").count() == 2  # the embedded data and the page's own script
            assert page.evaluate("JSON.parse(document.getElementById('leaderboard-data').textContent)"
                                 ".submissions.map(s => s.authors[0])").count(EVIL) == 1
            assert "7 submissions" in page.locator("#download-data").inner_text()  # the page's script ran
            assert dialogs == [] and errors == []
        finally:
            browser.close()
