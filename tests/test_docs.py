"""The docs hold together: links and anchors resolve, the protocol's numbers are the code's, nothing cites SPEC."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def anchors(path: Path) -> set[str]:
    """GitHub's heading anchors: lower case, punctuation dropped, spaces to hyphens."""
    out = set()
    for line in path.read_text().splitlines():
        if line.startswith("#"):
            text = line.lstrip("#").strip().lower()
            out.add(re.sub(r"\s", "-", re.sub(r"[^\w\s-]", "", text)))
    return out


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_every_relative_link_and_anchor_resolves(doc: Path) -> None:
    for target in LINK.findall(doc.read_text()):
        if re.match(r"^[a-z]+:", target):
            continue
        path, _, anchor = target.partition("#")
        resolved = (doc.parent / path).resolve() if path else doc
        assert resolved.exists(), f"{doc.name}: link {target} points at nothing"
        if anchor and resolved.suffix == ".md":
            assert anchor in anchors(resolved), f"{doc.name}: anchor #{anchor} is not a heading of {resolved.name}"


CITED_FILE = re.compile(r"`((?:badwam_bench|tests|benchmarks|defenses|detectors|examples|leaderboard)/[\w/.-]+\.(?:py|md|json|j2))`")


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_every_file_a_doc_cites_exists(doc: Path) -> None:
    """A module named in the docs (`badwam_bench/running/configs.py`) is where the docs say: moves update the docs."""
    missing = [path for path in CITED_FILE.findall(doc.read_text()) if not (ROOT / path).exists()]
    assert not missing, f"{doc.name} cites files that do not exist: {missing}"


def test_no_spec_reference_points_outside_the_repository() -> None:
    files = [*DOCS, *ROOT.glob("badwam_bench/**/*.py"), *ROOT.glob("defenses/*.py"), *ROOT.glob("detectors/*.py"),
             *ROOT.glob("badwam_bench/**/*.j2")]
    cited = [f"{p.relative_to(ROOT)}" for p in files if re.search(r"\bSPEC\b", p.read_text())]
    assert not cited, cited


def test_the_protocols_numbers_are_the_codes() -> None:
    from badwam_bench import models, registry
    from badwam_bench.sim import envs
    from badwam_bench.attacks import DEFAULT_EPS
    from badwam_bench.attacks.evasion import DEFAULT_MU
    from badwam_bench.leaderboard import protocol, ranking
    from badwam_bench.results.metrics import MAX_FPR

    text = (ROOT / "docs" / "protocol.md").read_text()
    claims = {
        f"eps = {DEFAULT_EPS:g}": "attacks.DEFAULT_EPS",
        f"H = {models.HORIZON} actions": "models.HORIZON",
        f"{models.EXECUTED_STEPS} of them are executed": "models.EXECUTED_STEPS",
        f"K = {models.FUTURE_FRAMES} frames": "models.FUTURE_FRAMES",
        f"{models.FUTURE_STRIDE} steps apart": "models.FUTURE_STRIDE",
        f"{envs.STEP_LIMIT['mt10']} steps on MT10 and {envs.STEP_LIMIT['mt50']} on MT50": "envs.STEP_LIMIT",
        f"`{envs.DEMO_SEED_BASE}`": "envs.DEMO_SEED_BASE",
        f"mu = {DEFAULT_MU:g}": "DEFAULT_MU",
        f"{MAX_FPR:.0%} FPR": "metrics.MAX_FPR",
        f"p < {ranking.ALPHA:g}": "ranking.ALPHA",
        f"more than {ranking.CLEAN_DROP_FLAG_PP:g} pp": "ranking.CLEAN_DROP_FLAG_PP",
        f"{protocol.SUITES['quick'].episodes} episodes": "the quick suite",
        f"MT10 x {protocol.SUITES['full'].episodes}": "the full suite",
        ", ".join(protocol.QUERY_ORDER): "QUERY_ORDER",
        f"{envs.VISUAL_SPECS['v2'].size}x{envs.VISUAL_SPECS['v2'].size} RGB": "VisualSpec size",
        "the strength checks " + ", ".join(f"{a} `{k}={str(v).lower()}`" if p else f"plain {a}"
                                           for a, p in protocol.WHITE_BOX_CHECKS for k, v in (p or {"": ""}).items()):
            "WHITE_BOX_CHECKS",
        f"re-runs {len(json.loads((ROOT / 'tests' / 'golden' / 'episodes.json').read_text()))} committed episodes":
            "tests/golden/episodes.json",
    }
    for phrase, source in claims.items():
        assert phrase in text, f"docs/protocol.md should say {phrase!r} ({source})"
    square, spsa = registry.create("attack", "square").params(), registry.create("attack", "spsa").params()
    apgd, pgd = registry.create("attack", "apgd").params(), registry.create("attack", "pgd").params()
    assert f"{spsa['budget']} queries per replan, c {spsa['c']:g}, step {spsa['step']:g}" in text
    assert f"p_init {square['p_init']:g}" in text and f"momentum {apgd['alpha']:g}" in text
    assert f"{pgd['steps']} steps of {pgd['step']:g}" in text and f"Auto-PGD, {apgd['steps']} steps" in text
    assert f"lambda {registry.create('attack', 'img-pres').params()['lambda']:g} (calibrated)" in text
    assert f"lambda {registry.create('attack', 'square-img-pres').params()['lambda']:g}" in text
    jpeg, crop = registry.create("defense", "jpeg").params(), registry.create("defense", "resize-crop").params()
    assert f"sigma {registry.create('defense', 'blur').params()['sigma']:g}" in text
    assert f"{jpeg['views']} views, each JPEG at quality {jpeg['quality']} plus Gaussian noise of std {jpeg['noise']:g}" in text
    assert f"{crop['views']} random resized crops of scale {crop['scale']:g}" in text
    assert f"quality {registry.create('detector', 'aug-consistency').params()['quality']}" in text
    smooth = registry.create("defense", "smooth").params()
    assert f"{smooth['views']} copies plus Gaussian noise of std {smooth['sigma']:g}, unclipped; the {smooth['aggregate']}" in text
    assert f"`reference={registry.create('detector', 'robust-reference').params()['reference']}` by default" in text


def test_the_readme_stays_short() -> None:
    assert len((ROOT / "README.md").read_text().splitlines()) <= 250


def test_every_board_block_in_the_docs_is_what_the_submissions_give() -> None:
    """README and docs embed the board's numbers as generated blocks; a changed submission fails here until
    ``python benchmarks/refresh_docs.py`` regenerates them."""
    from badwam_bench.leaderboard.digest import MARKER, board_blocks, stale

    generated = board_blocks(ROOT / "leaderboard")  # the quick board's blocks, and the full board's as full-*
    assert any(MARKER.search(doc.read_text()) for doc in DOCS), "no doc embeds a board block"
    stale_blocks = [f"{doc.name}: {name}" for doc in DOCS for name in stale(doc.read_text(), generated, doc.name)]
    assert not stale_blocks, f"stale board blocks {stale_blocks}: run python benchmarks/refresh_docs.py"


def test_a_changed_submission_makes_its_docs_block_stale(tmp_path: Path) -> None:
    """The docs test can fail: one outcome flipped in a copy of the board changes the WAM table's block."""
    import shutil

    from badwam_bench.leaderboard import load_submissions
    from badwam_bench.leaderboard.digest import blocks, stale

    folder = tmp_path / "subs"
    shutil.copytree(ROOT / "leaderboard" / "submissions", folder)
    data = json.loads((folder / "joint-at.json").read_text())
    record = next(r for r in data["results"] if r["metric"] == "success" and r["attack"] == "none")
    task = sorted(record["outcomes"])[0]
    bits = record["outcomes"][task]
    record["outcomes"][task] = ("0" if bits[0] == "1" else "1") + bits[1:]
    (folder / "joint-at.json").write_text(json.dumps(data))
    original, _ = load_submissions(ROOT / "leaderboard" / "submissions")
    changed, _ = load_submissions(folder)
    text = "<!-- board:wams-undefended -->\n" + blocks(original)["wams-undefended"] + "\n<!-- /board:wams-undefended -->"
    assert stale(text, blocks(original), "t") == [] and stale(text, blocks(changed), "t") == ["wams-undefended"]
