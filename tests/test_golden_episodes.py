"""Golden episodes: `main` reproduces a pinned handful of the published board's episodes, under the same store key.

The episodes come from the store the quick board was published from (``benchmarks/golden_episodes.py``):
a few per attack, on joint and idm, clean and attacked, through a defense. A change that alters a number
without a new key (a core ``CODE_VERSION`` or a plugin ``revision`` bump) fails here, and so does a key
change that the board was not republished for.
"""

import json
from pathlib import Path

import pytest

from badwam_bench.running.configs import build_config
from badwam_bench.running.execution import execute
from badwam_bench.leaderboard.records import record_key
from badwam_bench.results.store import Store

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = json.loads((ROOT / "tests" / "golden" / "episodes.json").read_text())


def _label(g: dict) -> str:
    extra = "".join(f" {k}={v}" for k, v in sorted(g["params"].items()))
    return f"{g['defense']}-{g['model']}-{g['attack']}{extra}{' adaptive' if g['adaptive'] else ''}"


def test_the_golden_episodes_are_on_the_committed_board():
    """Each golden episode's outcome is the one its committed submission publishes (or '-': pruned by the cascade)."""
    for g in GOLDEN:
        board = json.loads((ROOT / g["board"]).read_text())
        record = next(r for r in board["results"] if record_key(r) == record_key(g["record"]))
        bit = record["outcomes"][g["task"]][board["protocol"]["seeds"].index(g["seed"])]
        assert bit == ("1" if g["success"] else "0"), (_label(g), g["task"], g["seed"], bit)
        assert board["code_version"] == build_config("joint").describe()["code_version"]


@pytest.mark.parametrize("golden", GOLDEN, ids=_label)
def test_main_reproduces_a_golden_episode(tmp_path, golden):
    config = build_config(golden["model"], golden["attack"], golden["params"], golden["defense"], {}, golden["adaptive"])
    assert config.key() == golden["key"], "the store key changed: republish the board, then regenerate the golden episodes"
    with Store(tmp_path / "r.sqlite") as store:
        episodes = golden["seed"] % 10_000 + 1  # the grid up to the golden seed; ``only`` runs that one episode
        execute([config], [golden["task"]], episodes, 1, store, only={config: {(golden["task"], golden["seed"])}}, progress=False)
        (episode,) = store.episodes(config.key())
    assert (bool(episode["success"]), episode["steps"]) == (golden["success"], golden["steps"])
    assert episode["cumulative_action_shift"] == pytest.approx(golden["cumulative_action_shift"], rel=1e-3, abs=1e-6)
