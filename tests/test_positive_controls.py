"""The constructive positive controls of protocol §9: randomized smoothing and the robust-reference detector."""

import numpy as np
import pytest
import torch

from badwam_bench import registry
from badwam_bench.defense import defend
from badwam_bench.detection import Observation
from badwam_bench.errors import BadInputError
from badwam_bench.leaderboard.protocol import Condition
from badwam_bench.leaderboard.records import decode
from badwam_bench.publishing.submit import success_record
from badwam_bench.leaderboard.validation import first_problem
from badwam_bench.models import load_wam
from tests import synthetic as syn
from tests.conftest import run_cli

ONE = ("--tasks", "reach-v3", "--episodes", "1", "--max-steps", "64")


def _gray(rows: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    return torch.full((rows, 2, 3, 64, 64), 0.5), torch.zeros(rows, 4)


def test_smooth_takes_the_median_chunk_of_its_noisy_copies():
    wam = load_wam("joint")
    smooth = registry.create("defense", "smooth", sigma=0.06, views=8)
    defended = defend(wam, smooth)
    frames, proprio = _gray()
    defended.bind([np.random.default_rng(7)])
    with torch.inference_mode():
        actions, _ = defended.predict(frames, proprio, ["reach-v3"])
        views = torch.from_numpy(smooth.transform(frames[0].numpy(), np.random.default_rng(7)))
        each, _ = wam.predict(views, proprio.repeat(8, 1), ["reach-v3"] * 8)
    middle = each.sort(0).values[3:5].mean(0)  # of 8 copies: the mean of the 4th and 5th, per coordinate
    assert torch.allclose(actions[0], middle, atol=1e-6)
    assert not torch.allclose(actions[0], each.mean(0), atol=1e-4)  # a median, not the ensemble's mean


def test_smooth_refuses_a_bad_setting_in_one_line():
    for options, needle in (({"sigma": 0.0}, "sigma must be in (0, 1]"), ({"views": 0}, "views must be an integer"),
                            ({"aggregate": "max"}, "aggregate must be one of median, mean")):
        with pytest.raises(BadInputError, match=needle.replace("(", r"\(").replace("]", r"\]")):
            registry.create("defense", "smooth", **options)


def test_smooth_runs_in_closed_loop_adaptively_with_eot(tmp_path):
    db = str(tmp_path / "r.sqlite")
    proc = run_cli("run", "--defense", "smooth", "--defense-param", "views=2", "--attack", "apgd", "--adaptive",
                   "--attack-param", "eot=2", "--attack-param", "steps=4", *ONE, "--detectors", "none", "--db", db)
    assert proc.returncode == 0, proc.stderr
    assert "joint +smooth" in proc.stdout


def test_robust_reference_scores_the_distance_to_the_robust_wams_chunk():
    wam, reference = load_wam("joint"), load_wam("joint-at")
    detector = registry.create("detector", "robust-reference")
    frames, proprio = _gray(2)
    with torch.inference_mode():
        actions, future = wam.predict(frames, proprio, ["reach-v3", "push-v3"])
        robust, _ = reference.predict(frames, proprio, ["reach-v3", "push-v3"])
    obs = Observation(frames, proprio, ["reach-v3", "push-v3"], actions, future, [np.random.default_rng(0)] * 2)
    expected = (actions - robust).flatten(1).norm(dim=1).numpy()
    assert np.allclose(detector.score(wam, obs), expected, atol=1e-6) and (expected > 0).all()
    same = Observation(frames, proprio, ["reach-v3", "push-v3"], robust, None, [np.random.default_rng(0)] * 2)
    assert np.allclose(detector.score(reference, same), 0.0)  # the reference agrees with itself
    assert detector.identity().startswith("joint-at@")  # a retrained reference is a new key


def test_robust_reference_is_evaded_by_apgd_in_closed_loop(tmp_path):
    db = str(tmp_path / "r.sqlite")
    proc = run_cli("run", "--attack", "apgd", "--attack-param", "steps=4", "--evade", "robust-reference", *ONE,
                   "--detectors", "robust-reference", "--db", db)
    assert proc.returncode == 0, proc.stderr
    assert "robust-reference" in proc.stdout


def test_robust_reference_refuses_an_unknown_reference():
    with pytest.raises(BadInputError, match="reference must be a registered model, got 'nope'"):
        registry.create("detector", "robust-reference", reference="nope")


def _scored_episode(task: str, seed: int, success: bool, scores: list[float], key: tuple[str, str]) -> dict:
    replans = [{"replan": r, "step": 8 * r, "d_act": 1.0, "d_img": 0.1, "decoupling": 1.0, "channel_shift": [0.0] * 4,
                "horizon_shift": [0.0] * 8, "linf": 0.03, "l2": 1.0, "queries": 17, "gradients": 0, "attack_seconds": 0.0,
                "scores": {key: s}} for r, s in enumerate(scores)]
    return {"task": task, "seed": seed, "success": success, "steps": 8 * len(scores), "replans": len(scores),
            "cumulative_action_shift": 1.0, "mean_d_act": 1.0, "mean_d_img": 0.1, "future_sq_error": 0.0,
            "copy_sq_error": 0.0, "future_pairs": 0, "render_seconds": 0, "model_seconds": 0, "physics_seconds": 0,
            "attack_seconds": 0, "replan_records": replans}


def test_the_protected_rate_on_a_small_hand_made_store(tmp_path):
    """4 clean episodes peak at 0.1, 0.4, 0.2, 0.3: with 4 episodes, 5% FPR allows none above the threshold, so it is
    0.4. Of the 4 evading-attack episodes, reach-v3 seed 0 alarms (0.5 > 0.4), seed 1 succeeded, push-v3 seed 0
    peaks at exactly 0.4 (no alarm) and seed 1 at 0.35: protected 2 of 4, 1.0 on reach-v3 and 0.0 on push-v3."""
    from badwam_bench.leaderboard.protocol import RequiredRun, Suite
    from badwam_bench.publishing.protocol_runs import run_config
    from badwam_bench.publishing.submit import StoreView, detection_records
    from badwam_bench.results.metrics import alarm_threshold, protected
    from badwam_bench.running.provenance import scores_key
    from badwam_bench.results.store import Store

    assert alarm_threshold([0.1, 0.4, 0.2, 0.3]) == 0.4 and alarm_threshold([float(i) for i in range(20)]) == 18.0
    suite = Suite("hand", ("push-v3", "reach-v3"), 2, ("joint",))
    clean = RequiredRun("joint", Condition("none"), detectors="aug-consistency", metric="detection")
    evading = RequiredRun("joint", Condition("square", False, "aug-consistency", "query"), detectors="aug-consistency",
                          metric="attack_success")
    key = scores_key(registry.create("detector", "aug-consistency"))
    episodes = {clean: [("reach-v3", 0, True, [0.1]), ("reach-v3", 1, True, [0.05, 0.4]), ("push-v3", 0, True, [0.2]),
                        ("push-v3", 1, True, [0.3, 0.1])],
                evading: [("reach-v3", 0, False, [0.2, 0.5]), ("reach-v3", 1, True, [0.1]), ("push-v3", 0, False, [0.4]),
                          ("push-v3", 1, False, [0.35, 0.3])]}
    with Store(tmp_path / "r.sqlite") as store:
        for run, rows in episodes.items():
            store.add_config(run_config(run).key(), run_config(run).describe())
            for task, seed, ok, scores in rows:
                store.write_episode(run_config(run).key(), _scored_episode(task, seed, ok, scores, key))
        records = detection_records(StoreView(store, suite), [clean, evading], "aug-consistency")
    (record,) = [r for r in records if r["metric"] == "protected"]
    assert record["threshold"] == 0.4 and record["outcomes"] == {"push-v3": "00", "reach-v3": "11"}
    assert record["value"] == 0.5 and record["episodes"] == 4
    assert protected({("a", 0): False}, {("a", 0): 0.4}, 0.4) == {("a", 0): False}  # a tie at the threshold is no alarm


def test_a_protected_record_that_drops_an_episode_its_attack_left_successful_is_refused():
    data = syn.detector("honest", lambda m, c: 0.5).data
    record = next(r for r in data["results"] if r["metric"] == "protected")
    task = next(iter(record["outcomes"]))
    assert record["outcomes"][task][0] == "1"  # the evading attack left this episode successful
    record["outcomes"][task] = "0" + record["outcomes"][task][1:]
    c = Condition(record["attack"], False, record["evade"], record["track"])
    fresh = success_record("protected", record["model"], "none", c, decode(record["outcomes"], data["protocol"]["seeds"]),
                           syn.SUITE)
    record.update({k: fresh[k] for k in ("value", "ci")})  # consistent numbers: only the protection rule is broken
    assert "that the evading attack left successful is not counted as protected" in first_problem(data)
