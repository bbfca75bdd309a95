"""The SQLite store: atomic episodes, resume keys, refusal of corrupt or foreign files."""

import sqlite3

import pytest

from badwam_bench.errors import BadInputError
from badwam_bench.results.store import Store


def _episode(task="reach-v3", seed=0, replans=2):
    return {
        "task": task, "seed": seed, "success": True, "steps": 8, "replans": replans,
        "cumulative_action_shift": 1.0, "mean_d_act": 0.5, "mean_d_img": None, "future_sq_error": 0.0,
        "copy_sq_error": 0.0, "future_pairs": 0, "render_seconds": 0.1, "model_seconds": 0.1,
        "physics_seconds": 0.1, "attack_seconds": 0.0,
        "replan_records": [{"replan": r, "step": 4 * r, "d_act": 0.5, "d_img": None, "decoupling": None,
                     "channel_shift": [0.1, 0.1, 0.1, 0.0], "horizon_shift": [0.2] * 8, "linf": 0.03, "l2": 1.0,
                     "queries": 17, "gradients": 0, "attack_seconds": 0.01} for r in range(replans)],
    }


def test_write_read_resume(tmp_path):
    path = tmp_path / "r.sqlite"
    with Store(path) as store:
        store.add_config("k", {"model": "joint"})
        store.write_episode("k", _episode(seed=0))
        store.write_episode("k", _episode(seed=0))  # a duplicate is ignored, not doubled
        store.write_episode("k", _episode(seed=1, replans=3))
    with Store(path, readonly=True) as store:
        assert store.done("k") == {("reach-v3", 0), ("reach-v3", 1)}
        assert len(list(store.replans("k"))) == 5
        assert store.configs() == {"k": {"model": "joint"}}


def test_failed_episode_write_leaves_nothing(tmp_path):
    path = tmp_path / "r.sqlite"
    bad = _episode()
    bad["replan_records"][1]["d_act"] = None  # violates NOT NULL on the second replan row
    with Store(path) as store:
        store.add_config("k", {})
        with pytest.raises(sqlite3.IntegrityError):
            store.write_episode("k", bad)
        assert store.done("k") == set() and list(store.replans("k")) == []


def test_corrupt_and_foreign_files_are_refused_untouched(tmp_path):
    junk = tmp_path / "junk.sqlite"
    junk.write_bytes(b"this is not a database" * 10)
    with pytest.raises(BadInputError, match="not a SQLite database"):
        Store(junk)
    assert junk.read_bytes() == b"this is not a database" * 10
    foreign = tmp_path / "foreign.sqlite"
    conn = sqlite3.connect(foreign)
    conn.execute("CREATE TABLE customers (id INTEGER)")
    conn.commit()
    conn.close()
    before = foreign.read_bytes()
    with pytest.raises(BadInputError, match="another application"):
        Store(foreign)
    assert foreign.read_bytes() == before
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    with pytest.raises(BadInputError, match="a-file is a file, not a folder"):
        Store(blocker / "x.sqlite")
    with pytest.raises(BadInputError, match="is a folder"):
        Store(tmp_path)
