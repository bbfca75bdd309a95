"""Report tables on a small hand-made store: main/drop, pass@k, failure profile, mean over tasks."""

import pytest

from badwam_bench import registry
from badwam_bench.results.metrics import Rate, mean_success
from badwam_bench.running.provenance import scores_key
from badwam_bench.results.report import build_tables
from badwam_bench.results.store import Store


def _config(attack, params=None):
    return {"model": "joint", "model_id": "joint@abc", "attack": attack, "attack_params": params or {},
            "attack_source": None, "attack_source_id": None, "defense": "none", "run_seed": 0, "code_version": "0.1.0"}


def _episode(task, seed, success):
    return {"task": task, "seed": seed, "success": success, "steps": 10, "replans": 1, "cumulative_action_shift": 1.0,
            "mean_d_act": 1.0 if not success else 0.5, "mean_d_img": 0.1, "future_sq_error": 0.0, "copy_sq_error": 0.0,
            "future_pairs": 0, "render_seconds": 0, "model_seconds": 0, "physics_seconds": 0, "attack_seconds": 0,
            "replan_records": [{"replan": 0, "step": 0, "d_act": 1.0, "d_img": 0.1, "decoupling": 10.0,
                                "channel_shift": [0.1, 0.2, 0.3, 0.0], "horizon_shift": [0.5] * 8, "linf": 0.03, "l2": 1.0,
                                "queries": 17, "gradients": 0, "attack_seconds": 0.0}]}


def _store(tmp_path):
    tmp_path.mkdir(exist_ok=True)
    store = Store(tmp_path / "r.sqlite")
    spsa = {"eps": 0.03, "budget": 16, "c": 0.01, "step": 0.01}
    outcomes = {"none": {"reach-v3": [1, 1, 1, 1], "push-v3": [1, 1, 1, 0]},
                "spsa": {"reach-v3": [0, 1, 0, 0], "push-v3": [0, 0, 0, 0]}}
    for attack, per_task in outcomes.items():
        key = f"k-{attack}"
        store.add_config(key, _config(attack, spsa if attack == "spsa" else None))
        for task, results in per_task.items():
            for seed, ok in enumerate(results):
                store.write_episode(key, _episode(task, seed, bool(ok)))
    return store


def test_main_pass_at_k_and_failure_profile(tmp_path):
    with _store(tmp_path) as store:
        tables = {t.title.split(":")[0]: t for t in build_tables(store)}
    main = tables["Main"]
    assert main.columns[:3] == ["model", "episodes", "none"]
    row = main.rows[0]
    assert row[0] == "joint" and row[1] == 8 and row[2].startswith("87.5%") and row[3].startswith("12.5%")
    assert main.columns[3:] == ["spsa", "drop spsa (pp)"]  # attacks the store never ran get no column
    assert row[4] == "75.0"  # drop in pp
    pass_k = tables["pass@k"].rows
    assert ["joint", "spsa", "0.0%"] == pass_k[1][:3]  # first trial of both tasks failed
    profile = {r[1]: r[2:] for r in tables["Failure profile"].rows}
    assert profile["spsa"] == ["50%", "50%", "0%", "0%"] and profile["none"] == ["0%", "0%", "0%", "100%"]


def test_mean_success_is_mean_over_tasks_not_pooled():
    by_task = {"a": Rate(1, 1), "b": Rate(0, 9)}
    assert mean_success(by_task).value == 0.5
    lo, hi = mean_success(by_task).ci
    assert lo < 0.5 < hi


def test_defense_and_detector_tables(tmp_path):
    store = Store(tmp_path / "d.sqlite")
    spsa = {"eps": 0.03, "budget": 16, "c": 0.01, "step": 0.01}
    jpeg = {"views": 4, "quality": 60, "noise": 0.02}
    runs = {  # (attack, defense) -> successes of 4 episodes, detector score of every replan
        ("none", "none"): ([1, 1, 1, 1], 0.1), ("spsa", "none"): ([0, 0, 1, 0], 0.9),
        ("none", "jpeg"): ([1, 1, 1, 0], 0.2), ("spsa", "jpeg"): ([1, 1, 0, 0], 0.2),
    }
    for (attack, defense), (outcomes, score) in runs.items():
        key = f"k-{attack}-{defense}"
        config = {**_config(attack, spsa if attack == "spsa" else None), "defense": defense}
        if defense != "none":
            config.update(defense_params=jpeg, adaptive=False)
        store.add_config(key, config)
        for seed, ok in enumerate(outcomes):
            episode = _episode("push-v3", seed, bool(ok))
            episode["replan_records"][0]["scores"] = {scores_key(registry.create("detector", "aug-consistency")):
                                                          score + 0.01 * seed}
            store.write_episode(key, episode)
    tables = {t.title.split(":")[0]: t for t in build_tables(store)}
    defenses = {(r[1], r[2]): r for r in tables["Defenses"].rows}
    assert defenses[("none", "non-adaptive")][3:6] == [4, "100.0% [51.0, 100.0]", "25.0% [4.6, 69.9]"]
    assert defenses[("jpeg", "non-adaptive")][4].startswith("75.0%") and defenses[("jpeg", "non-adaptive")][5].startswith("50.0%")
    detectors = {r[1]: r for r in tables["Detectors"].rows}
    assert detectors["none"][4] == "aug-consistency" and detectors["none"][5].startswith("1.000")  # 0.9x vs 0.1x: separable
    assert detectors["jpeg"][5].startswith("0.500")  # same scores under both: chance
    assert detectors["none"][9] == "4/4"
    store.close()


def test_schema_1_store_is_upgraded_in_place(tmp_path):
    import sqlite3

    path = tmp_path / "old.sqlite"
    with _store(tmp_path / "x") as store:
        pass
    conn = sqlite3.connect(tmp_path / "x" / "r.sqlite")
    conn.execute("DROP TABLE detector_scores")
    for table, column in (("episodes", "mean_psnr"), ("episodes", "mean_ssim"), ("replans", "psnr"), ("replans", "ssim")):
        conn.execute(f"ALTER TABLE {table} DROP COLUMN {column}")
    conn.execute("PRAGMA user_version=1")
    conn.commit()
    conn.close()
    (tmp_path / "x" / "r.sqlite").rename(path)
    with Store(path, readonly=True) as store:  # read-only, an old store reads as not measured
        assert {e["mean_psnr"] for e in store.episodes("k-spsa")} == {None}
    with Store(path) as store:
        assert len(store.episodes("k-spsa")) == 8 and store.scores("k-spsa") == {}
    conn = sqlite3.connect(path)
    assert conn.execute("PRAGMA user_version").fetchone()[0] == 3
    assert {"psnr", "ssim"} <= {r[1] for r in conn.execute("PRAGMA table_info(replans)")}


def test_robust_success_is_the_per_episode_worst_case_over_the_set(tmp_path):
    store = Store(tmp_path / "robust.sqlite")
    spsa = {"eps": 0.03, "budget": 16, "c": 0.01, "step": 0.01}
    square = registry.create("attack", "square").params()
    runs = {  # each attack fails different episodes: robust success is below every single attack's
        "none": ({"eps": None}, [1, 1, 1, 1, 0]),
        "spsa": (spsa, [0, 1, 1, 1, 1]), "square": (square, [1, 0, 1, 1, 1]),
        "square-far": ({**square, "eps": 0.1}, [0, 0, 0, 0, 0]),  # another threat model: its own row
    }
    for name, (params, outcomes) in runs.items():
        attack = name.split("-")[0]
        store.add_config(f"k-{name}", _config(attack, None if attack == "none" else params))
        for seed, ok in enumerate(outcomes):
            store.write_episode(f"k-{name}", _episode("push-v3", seed, bool(ok)))
    store.write_episode("k-spsa", _episode("push-v3", 9, True))  # an episode not every attack ran is left out
    rows = {r[2]: r for r in {t.title.split(":")[0]: t for t in build_tables(store)}["Robust success"].rows}
    assert rows[0.03][3:7] == ["all", "none, spsa, square", 5, "40.0% [11.8, 76.9]"]
    assert rows[0.03][7].startswith("spsa: 80.0%") or rows[0.03][7].startswith("square: 80.0%")
    assert rows[0.1][3:7] == ["all", "none, square", 5, "0.0% [0.0, 43.4]"]


def test_robust_success_has_a_black_box_row_when_white_box_attacks_are_in_the_set(tmp_path):
    store = Store(tmp_path / "tracks.sqlite")
    runs = {"none": [1, 1, 1, 1], "square": [1, 1, 0, 1], "pgd": [0, 0, 0, 1]}
    for attack, outcomes in runs.items():
        store.add_config(f"k-{attack}", _config(attack, registry.create("attack", attack).params()))
        for seed, ok in enumerate(outcomes):
            store.write_episode(f"k-{attack}", _episode("push-v3", seed, bool(ok)))
    rows = {r[3]: r for r in {t.title.split(":")[0]: t for t in build_tables(store)}["Robust success"].rows}
    assert rows["all"][4:7] == ["none, pgd, square", 4, "25.0% [4.6, 69.9]"]
    assert rows["black-box"][4:7] == ["none, square", 4, "75.0% [30.1, 95.4]"]


def test_exact_mcnemar_on_paired_episodes():
    from badwam_bench.results.metrics import paired

    keys = [("push-v3", s) for s in range(8)]
    better = paired({k: True for k in keys}, {k: i >= 6 for i, k in enumerate(keys)})
    assert (better.episodes, better.first_only, better.second_only) == (8, 6, 0)
    assert better.p_value == 2 * 0.5**6  # two-sided exact binomial on the 6 discordant episodes
    assert paired({k: True for k in keys}, {k: True for k in keys[:5]}).p_value == 1.0  # no discordant pair


def test_robust_success_pairs_each_defense_with_the_undefended_model(tmp_path):
    store = Store(tmp_path / "paired.sqlite")
    spsa = registry.create("attack", "spsa").params()
    jpeg = {"views": 4, "quality": 60, "noise": 0.02}
    runs = {("none", "none"): [1] * 8, ("spsa", "none"): [0] * 6 + [1] * 2,
            ("none", "jpeg"): [1] * 8, ("spsa", "jpeg"): [1] * 8}
    for (attack, defense), outcomes in runs.items():
        config = {**_config(attack, spsa if attack == "spsa" else None), "defense": defense}
        if defense != "none":
            config.update(defense_params=jpeg, adaptive=False)
        store.add_config(f"k-{attack}-{defense}", config)
        for seed, ok in enumerate(outcomes):
            store.write_episode(f"k-{attack}-{defense}", _episode("push-v3", seed, bool(ok)))
    rows = {r[1]: r for r in {t.title.split(":")[0]: t for t in build_tables(store)}["Robust success"].rows}
    assert rows["jpeg"][6].startswith("100.0%") and rows["jpeg"][8] == "+6/-0, p=0.031"
    assert rows["none"][8] == "-"


def test_wilson_interval_and_exact_binomial_test_match_scipy():
    """The closed forms the tables use (no scipy.stats import at start-up) agree with SciPy's ``binomtest``."""
    from scipy.stats import binomtest

    from badwam_bench.results.metrics import Rate, binomial_two_sided_p

    for n in (1, 2, 5, 20, 50, 199, 200):
        for k in range(n + 1):
            scipy_ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
            assert Rate(k, n).ci == pytest.approx((scipy_ci.low, scipy_ci.high), abs=1e-12), (k, n)
            assert binomial_two_sided_p(k, n) == pytest.approx(binomtest(k, n, 0.5).pvalue, abs=1e-12), (k, n)
    assert binomial_two_sided_p(0, 2000) == 2 * 0.5**2000  # exact far in the tail, where floats would underflow a sum


def test_detection_bootstrap_intervals_match_scikit_learn_on_every_resample():
    """The bootstrap's own ROC arithmetic gives scikit-learn's AUROC and TPR@5%FPR, ties and all."""
    import numpy as np
    from sklearn.metrics import roc_auc_score, roc_curve

    from badwam_bench.results.metrics import BOOTSTRAP_RESAMPLES, MAX_FPR, detection

    rng = np.random.default_rng(7)
    negatives = [rng.integers(0, 6, rng.integers(1, 9)) / 5.0 for _ in range(30)]
    positives = [rng.integers(2, 8, rng.integers(1, 9)) / 5.0 for _ in range(25)]
    got = detection(negatives, positives, seed=3)
    draw, boot = np.random.default_rng(3), []
    for _ in range(BOOTSTRAP_RESAMPLES):
        n = np.concatenate([negatives[i] for i in draw.integers(0, len(negatives), len(negatives))])
        p = np.concatenate([positives[i] for i in draw.integers(0, len(positives), len(positives))])
        labels, scores = np.r_[np.zeros(len(n)), np.ones(len(p))], np.r_[n, p]
        fpr, tpr, _ = roc_curve(labels, scores, drop_intermediate=False)
        boot.append((roc_auc_score(labels, scores), tpr[fpr <= MAX_FPR].max()))
    lo, hi = np.percentile(np.array(boot), [2.5, 97.5], axis=0)
    assert got.auroc_ci == pytest.approx((lo[0], hi[0]), abs=1e-12)
    assert got.tpr_ci == pytest.approx((lo[1], hi[1]), abs=1e-12)
    assert got.auroc_ci[0] < got.auroc < got.auroc_ci[1]
