"""Visual specs: v2 (no multisampling) is current, v1 still renders and loads, mismatches are refused."""

import json

import numpy as np
import pytest

from badwam_bench.sim.envs import VISUAL, VISUAL_SPECS, Episode, visual_spec
from badwam_bench.errors import BadInputError
from badwam_bench.running.execution import execute
from badwam_bench.models import WAM, WAMConfig, load_wam, save_wam
from badwam_bench.results.report import build_tables, run_tables
from badwam_bench.running.configs import RunConfig
from badwam_bench.running.runner import run_episode, visual_of
from badwam_bench.results.store import Store
from tests.conftest import assert_one_line_error, run_cli


def _checkpoint(tmp_path, version="v1", variant="joint"):
    path = tmp_path / f"{version}-{variant}.safetensors"
    save_wam(WAM(WAMConfig(variant=variant, visual_version=version)).eval(), path, {"variant": variant, "tasks": ["push-v3"]})
    return path


def test_current_spec_is_v2_without_multisampling():
    assert VISUAL.version == "v2" and VISUAL.multisamples == 0 and VISUAL_SPECS["v1"].multisamples == 4
    with pytest.raises(BadInputError, match="unknown visual spec 'v9'; valid: v1, v2"):
        visual_spec("v9")


def test_v1_and_v2_render_the_same_scene_differently_only_at_edges():
    with Episode("pick-place-v3", 3, VISUAL_SPECS["v1"]) as a, Episode("pick-place-v3", 3) as b:
        old, new = a.render_uint8().astype(int), b.render_uint8().astype(int)
    assert old.shape == new.shape == (2, 64, 64, 3)
    diff = np.abs(old - new)
    assert diff.max() > 20  # aliased edges
    assert diff.mean() < 8  # same scene, same colours
    with Episode("pick-place-v3", 3) as c:
        assert np.array_equal(c.render_uint8(), new)


def test_a_v1_checkpoint_loads_and_acts_in_v1_frames(tmp_path):
    model = load_wam(_checkpoint(tmp_path))
    assert visual_of(model).version == "v1" and visual_of(load_wam("joint")).version == VISUAL.version
    result = run_episode(model, "push-v3", 0)
    assert result.steps > 0 and result.replans > 0


def test_checkpoint_of_an_unknown_spec_is_refused(tmp_path):
    path = tmp_path / "future.safetensors"
    save_wam(WAM(WAMConfig(variant="joint")).eval(), path, {})
    from safetensors import safe_open
    from safetensors.torch import save_file

    with safe_open(str(path), framework="pt") as f:
        state = {k: f.get_tensor(k) for k in f.keys()}
        config = json.loads(f.metadata()["config"])
    save_file(state, str(path), metadata={"config": json.dumps({**config, "visual_version": "v7"})})
    with pytest.raises(BadInputError, match="visual spec 'v7'; this code renders v1, v2"):
        load_wam(path)


def test_transfer_across_specs_is_refused_before_anything_is_written(tmp_path):
    old, new = _checkpoint(tmp_path, "v1"), _checkpoint(tmp_path, "v2")
    db = tmp_path / "r.sqlite"
    proc = run_cli("run", "--model", str(new), "--attack", "random", "--attack-source", str(old), "--tasks", "push-v3",
                   "--episodes", "1", "--detectors", "none", "--db", str(db))
    assert_one_line_error(proc, "visual spec v1", "v2", "transfer needs both trained on one spec")
    assert not db.exists()


def test_demo_cache_of_another_spec_is_refused(tmp_path):
    cache = tmp_path / "cache"
    path = cache / "demos" / VISUAL.version / "push-v3.npz"
    path.parent.mkdir(parents=True)
    np.savez(path, frames=np.zeros((1, 2, 64, 64, 3), np.uint8), frame_episode=np.zeros(1, np.int64),
             proprio=np.zeros((1, 4), np.float32), privileged=np.zeros((1, 6), np.float32),
             actions=np.zeros((1, 4), np.float32), episode_steps=np.ones(1, np.int64), visual_version=np.asarray("v1"))
    proc = run_cli("train", "--variant", "joint", "--tasks", "push-v3", "--cache", str(cache),
                   "--out", str(tmp_path / "m.safetensors"))
    assert_one_line_error(proc, "has visual spec v1, need v2")
    assert not (tmp_path / "m.safetensors").exists()


def test_fine_tune_moves_a_v1_checkpoint_to_v2_and_keeps_its_lineage(tmp_path):
    cache = tmp_path / "cache"
    assert run_cli("collect", "--tasks", "push-v3", "--demos", "1", "--workers", "1", "--cache", str(cache)).returncode == 0
    old = _checkpoint(tmp_path)
    out = tmp_path / "new.safetensors"
    proc = run_cli("train", "--variant", "joint", "--tasks", "push-v3", "--epochs", "1", "--threads", "1", "--init", str(old),
                   "--cache", str(cache), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    card = json.loads(out.with_suffix(".json").read_text())
    assert load_wam(out).config.visual_version == "v2" and card["visual_spec"] == "v2"
    assert card["initialized_from"]["path"] == str(old)


def test_untrained_task_is_refused_unless_zero_shot_and_then_marked(tmp_path):
    db = tmp_path / "r.sqlite"
    args = ("run", "--model", "joint", "--attack", "none", "--tasks", "push-v3,hammer-v3", "--episodes", "1",
            "--detectors", "none", "--db", str(db))
    assert_one_line_error(run_cli(*args), "model 'joint' was not trained on hammer-v3", "reach-v3", "--zero-shot")
    assert not db.exists()
    proc = run_cli(*args, "--zero-shot")
    assert proc.returncode == 0, proc.stderr
    assert "| joint none | joint (zero-shot) none |" in proc.stdout
    with Store(db) as store:
        pass_at_k = {t.title.split(":")[0]: t for t in build_tables(store)}["pass@k"]
        per_run = run_tables(store, [RunConfig("joint")], [("push-v3", 0), ("hammer-v3", 0)])[0]
    assert sorted(r[0] for r in pass_at_k.rows) == ["joint", "joint (zero-shot)"]
    assert per_run.columns[1:] == ["joint none", "joint (zero-shot) none"]
    assert [r[0] for r in per_run.rows[:2]] == ["hammer-v3", "push-v3"]
    assert per_run.rows[0][1] == "-" and per_run.rows[1][2] == "-"


def test_an_execute_call_refuses_untrained_tasks_too():
    with pytest.raises(BadInputError, match="not trained on assembly-v3"):
        execute([RunConfig("joint")], "assembly-v3", 1, workers=1, progress=False)


def test_a_machine_that_cannot_render_gets_one_line_and_no_store(tmp_path):
    db = tmp_path / "r.sqlite"
    args = ("run", "--attack", "none", "--tasks", "push-v3", "--episodes", "1", "--detectors", "none", "--db", str(db))
    # Mesa present but no EGL vendor library found: the GL context fails at the first renderer.
    assert_one_line_error(run_cli(*args, env={"__EGL_VENDOR_LIBRARY_DIRS": str(tmp_path / "none")}),
                          "headless rendering needs EGL and Mesa", "apt-get install libegl1 libgl1-mesa-dri")
    # PyOpenGL pointed at another platform: importing MuJoCo's EGL backend fails.
    assert_one_line_error(run_cli(*args, env={"PYOPENGL_PLATFORM": "osmesa"}), "headless rendering needs EGL and Mesa")
    assert not db.exists()
