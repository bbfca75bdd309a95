"""Hostile submissions: each known way to game or crash the leaderboard is refused in one line; fuzzed ones never crash."""

from __future__ import annotations

import copy
import json
import re
import shutil
from pathlib import Path
from typing import Any, Callable

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from badwam_bench.publishing.publish import publish

PUBLISHED = Path(__file__).resolve().parent.parent / "leaderboard" / "submissions"
BLUR = json.loads((PUBLISHED / "blur.json").read_text())


def _verdict(tmp: Path, text: str) -> tuple[list, list[str], Path]:
    """Generate a leaderboard from the published 'none' entry plus ``text`` as blur.json: (accepted, errors, out)."""
    folder, out = tmp / "subs", tmp / "out"
    shutil.rmtree(tmp, ignore_errors=True)
    folder.mkdir(parents=True)
    shutil.copy(PUBLISHED / "none.json", folder / "none.json")
    (folder / "blur.json").write_text(text, encoding="utf-8", errors="surrogatepass")
    subs, errors = publish(folder, out, verify_sample=0)
    return subs, errors, out


def _without(pred: Callable[[dict], bool]) -> Callable[[dict], None]:
    def mutate(d: dict) -> None:
        d["protocol"]["conditions"] = [c for c in d["protocol"]["conditions"] if not pred(c)]
        d["results"] = [r for r in d["results"] if not pred(r)]
    return mutate


def _first_success(field: str, value: Any, attack: str = "square") -> Callable[[dict], None]:
    def mutate(d: dict) -> None:
        next(r for r in d["results"] if r["metric"] == "success" and r["attack"] == attack)[field] = value
    return mutate


def _set(field: str, value: Any) -> Callable[[dict], None]:
    return lambda d: d.__setitem__(field, value)


def _outcome(d: dict) -> None:
    outcomes = d["results"][0]["outcomes"]
    outcomes["push-v3"] += "\n"


def _eot(d: dict) -> None:
    next(r for r in d["results"] if r.get("params", {}).get("eot")).__setitem__("params", {"eot": 4.5})


MUTANTS = {
    "every square condition dropped": (_without(lambda c: c["attack"] == "square"), "lack idm square"),
    "spsa dropped": (_without(lambda c: c["attack"] == "spsa"), "lack idm spsa"),
    "img-pres dropped": (_without(lambda c: c["attack"] == "img-pres"), "lack idm img-pres"),
    "square-img-pres dropped": (_without(lambda c: c["attack"] == "square-img-pres"), "lack idm square-img-pres"),
    "adaptive square dropped": (_without(lambda c: c["attack"] == "square" and c["adaptive"]), "lack idm square (adaptive)"),
    "forged ci": (_first_success("ci", [0.999, 1.0]), "is not the Wilson 95% interval"),
    "forged value": (_first_success("value", 0.9), "is not the mean over tasks"),
    "track against the protocol": (_first_success("track", "white-box"), "the protocol puts it in 'query'"),
    "defense against the protocol": (_first_success("defense", "none"), "is not a record protocol v3 asks"),
    "outcome with a trailing newline": (_outcome, "holds characters other than 0, 1 and -"),
    "name with a trailing space": (_set("name", "blur "), "name"),
    "name with a zero-width space": (_set("name", "bl\u200bur"), "name"),
    "upper-case name": (_set("name", "BLUR"), "name"),
    "non-integer eot": (_eot, "is not a record protocol v3 asks"),
}
RAW = {
    "NaN": (lambda t: re.sub(r'"value": [0-9.]+', '"value": NaN', t, count=1), "field results/0/value is NaN"),
    "Infinity": (lambda t: re.sub(r'"value": [0-9.]+', '"value": -Infinity', t, count=1),
                 "is -Infinity, not a finite number"),
    "lone surrogate": (lambda t: t.replace('"blur"', '"bl\\ud800ur"', 1), "holds a lone surrogate"),
    "4,300-digit integer": (lambda t: t.replace('"episodes": 50', '"episodes": ' + "9" * 5000, 1), "an integer of 5000 digits"),
    "100,000-deep nesting": (lambda t: t.replace('"link": ', '"x": ' + "[" * 100_000 + "]" * 100_000 + ', "link": ', 1),
                             "nested deeper than"),
}


@pytest.mark.parametrize("name", list(MUTANTS))
def test_a_gamed_submission_is_refused_in_one_line(name: str, tmp_path: Path) -> None:
    mutate, needle = MUTANTS[name]
    data = copy.deepcopy(BLUR)
    mutate(data)
    subs, errors, out = _verdict(tmp_path / "t", json.dumps(data))
    assert len(errors) == 1 and "blur.json: " in errors[0] and needle in errors[0] and "\n" not in errors[0], errors
    assert [s.name for s in subs] == ["none"] and not out.exists()


@pytest.mark.parametrize("name", list(RAW))
def test_json_no_honest_submission_holds_is_refused_naming_the_field(name: str, tmp_path: Path) -> None:
    edit, needle = RAW[name]
    text = edit((PUBLISHED / "blur.json").read_text())
    subs, errors, _ = _verdict(tmp_path / "t", text)
    assert len(errors) == 1 and needle in errors[0], errors


def test_submitted_text_reaches_the_markdown_escaped(tmp_path: Path) -> None:
    data = copy.deepcopy(BLUR)
    data["authors"] = ["<script>alert(1)</script>", "*bold* | pipe"]
    subs, errors, out = _verdict(tmp_path / "t", json.dumps(data))
    assert errors == []
    readme = (out / "README.md").read_text()
    assert "<script>" not in readme and "&lt;script&gt;" in readme and r"\*bold\* \| pipe" in readme
    assert "<script>alert" not in (out / "index.html").read_text()
    none = json.loads((PUBLISHED / "none.json").read_text())
    none["code_version"] = "<script>alert(1)</script>"  # not this code's version: refused before anything renders it
    (tmp_path / "t" / "subs" / "none.json").write_text(json.dumps(none))
    _, errors = publish(tmp_path / "t" / "subs", out, verify_sample=0)
    assert len(errors) == 1 and "code_version '<script>alert(1)</script>' is not this code's '0.3.0'" in errors[0]


def _leaves(value: Any, path: tuple = ()) -> list[tuple]:
    if isinstance(value, dict):
        return [path] + [p for k, v in value.items() for p in _leaves(v, path + (k,))]
    if isinstance(value, list):
        return [path] + [p for i, v in enumerate(value) for p in _leaves(v, path + (i,))]
    return [path]


PATHS = [p for p in _leaves(BLUR) if p]
HOSTILE = st.one_of(st.none(), st.booleans(), st.integers(), st.floats(allow_nan=True, allow_infinity=True),
                    st.text(max_size=12), st.sampled_from(["", " ", "<b>x</b>", "0000\n", "--", "\u200b", "blur", "BLUR"]),
                    st.lists(st.integers(0, 2), max_size=3), st.dictionaries(st.text(max_size=3), st.integers(), max_size=2))


@settings(max_examples=200, derandomize=True, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(path=st.sampled_from(PATHS), replacement=HOSTILE, delete=st.booleans())
def test_a_fuzzed_submission_never_crashes_and_what_is_accepted_renders_escaped(path: tuple, replacement: Any,
                                                                                delete: bool, tmp_path: Path) -> None:
    data = copy.deepcopy(BLUR)
    parent = data
    for step in path[:-1]:
        parent = parent[step]
    if delete:
        del parent[path[-1]]
    else:
        parent[path[-1]] = replacement
    subs, errors, out = _verdict(tmp_path / "fuzz", json.dumps(data, allow_nan=True))
    assert all("\n" not in e and "Traceback" not in e for e in errors)
    if not errors:  # accepted: then it still is the same entry's honest numbers, and every string it holds is escaped
        assert {s.name for s in subs} == {"none", "blur"}
        readme = (out / "README.md").read_text()
        if isinstance(replacement, str) and "<" in replacement and not delete:
            assert replacement not in readme


def test_there_is_one_version_number() -> None:
    """The installed package, ``badwam_bench.__version__`` and the code version in every store key are one number, and
    every committed built-in entry records it: publishing refuses an entry whose recorded version is not installed."""
    from importlib.metadata import version

    import badwam_bench
    from badwam_bench.version import CODE_VERSION

    assert version("badwam-bench") == badwam_bench.__version__ == CODE_VERSION
    recorded = {p.name: json.loads(p.read_text())["plugin"] for p in PUBLISHED.glob("*.json")}
    assert {name: p["version"] for name, p in recorded.items() if p["distribution"] == "badwam-bench"
            and p["version"] != CODE_VERSION} == {}
