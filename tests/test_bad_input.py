"""The bad-input catalogue: every entry is one line on stderr naming the problem, a non-zero exit,
no traceback, and no partial output (no store, checkpoint, cache, submission or report file left
behind). Misbehaving plugins, which need a package installed, are in test_plugins.py."""

import json
import sqlite3
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from safetensors.torch import save_file

from badwam_bench.sim.envs import VISUAL
from badwam_bench.models import CHECKPOINT_DIR, WAM, WAMConfig, shipped_state_dict
from tests.conftest import assert_one_line_error

RUN = ("run", "--tasks", "push-v3", "--episodes", "1", "--attack", "none", "--detectors", "none")


def _truncated(tmp: Path) -> str:
    path = tmp / "truncated.safetensors"
    path.write_bytes((CHECKPOINT_DIR / "joint.safetensors").read_bytes()[:4096])
    return str(path)


def _garbage(tmp: Path) -> str:
    path = tmp / "garbage.safetensors"
    path.write_bytes(b"definitely not tensors" * 50)
    return str(path)


def _wrong_shape(tmp: Path) -> str:
    model = WAM(WAMConfig(variant="joint"))
    state = shipped_state_dict(model)
    state["action_head.0.weight"] = torch.zeros(3, 3)
    path = tmp / "wrong.safetensors"
    save_file(state, str(path), metadata={"config": json.dumps({"variant": "joint"})})
    return str(path)


def _junk_db(tmp: Path) -> str:
    path = tmp / "junk.sqlite"
    path.write_bytes(b"garbage" * 100)
    return str(path)


def _badwam_store(tmp: Path) -> Path:
    """A real results store in WAL mode, big enough to span many pages."""
    from badwam_bench.results.store import Store

    path = tmp / "store.sqlite"
    with Store(path) as store:
        for i in range(300):
            store.add_config(f"key{i}", {"model": "joint", "padding": "x" * 400, "i": i})
    return path


def _good_store(tmp: Path) -> str:
    return str(_badwam_store(tmp))


def _torn_store(tmp: Path) -> str:
    path = _badwam_store(tmp)
    path.write_bytes(path.read_bytes()[: 20 * 1024])  # a copy cut short
    return str(path)


def _foreign_db(tmp: Path) -> str:
    path = tmp / "foreign.sqlite"
    conn = sqlite3.connect(path)
    conn.execute("CREATE TABLE customers (id INTEGER)")
    conn.commit()
    conn.close()
    return str(path)


def _folder(tmp: Path) -> str:
    (tmp / "afolder").mkdir()
    return str(tmp / "afolder")


def _bad_json_submission(tmp: Path) -> str:
    folder = tmp / "subs"
    folder.mkdir()
    (folder / "broken.json").write_text('{"name": "broken", ')
    return str(folder)


def _schema_submission(tmp: Path) -> str:
    folder = tmp / "subs"
    folder.mkdir()
    (folder / "thin.json").write_text(json.dumps({"name": "thin", "kind": "defense"}))
    return str(folder)


def _truncated_demos(tmp: Path) -> str:
    cache = tmp / "cache"
    path = cache / "demos" / VISUAL.version / "push-v3.npz"
    path.parent.mkdir(parents=True)
    path.write_bytes(b"PK\x03\x04 truncated")
    return str(cache)


def _stale_expert_demos(tmp: Path) -> str:
    cache = tmp / "stale_cache"
    path = cache / "demos" / VISUAL.version / "peg-insert-side-v3.npz"
    path.parent.mkdir(parents=True)
    np.savez(path, frames=np.zeros((1, 2, 64, 64, 3), np.uint8), frame_episode=np.zeros(1, np.int64),
             proprio=np.zeros((1, 4), np.float32), privileged=np.zeros((1, 6), np.float32),
             actions=np.zeros((1, 4), np.float32), episode_steps=np.ones(1, np.int64),
             visual_version=np.asarray(VISUAL.version))
    return str(cache)


# (id, argv with {tmp}/{fn} placeholders filled by the setup functions, message fragments)
UNIVERSAL = ["universal", "--model", "joint", "--tasks", "reach-v3", "--steps", "1", "--out", "{tmp}/d.safetensors"]
CASES = [
    ("unknown-attack", [*RUN, "--attack", "fgsm"], ["unknown attack 'fgsm'", "spsa"]),
    ("unknown-model", [*RUN, "--model", "big"], ["unknown model 'big'", "action-only", "joint", "idm", ".safetensors checkpoint path"]),
    ("unknown-task", [*RUN, "--tasks", "reach-v9"], ["unknown task 'reach-v9'"]),
    ("unknown-suite", [*RUN, "--tasks", "mt11"], ["'mt11'"]),
    ("untrained-task", [*RUN, "--tasks", "assembly-v3"], ["not trained on assembly-v3", "--zero-shot"]),
    ("collect-visual-spec", ["collect", "--visual", "v9", "--cache", "{tmp}/cache"], ["unknown visual spec 'v9'", "v1, v2"]),
    ("train-visual-spec", ["train", "--variant", "joint", "--visual", "v0", "--cache", "{tmp}/cache"],
     ["unknown visual spec 'v0'", "v1, v2"]),
    ("eps-zero", [*RUN, "--eps", "0"], ["eps must be in (0, 1]", "got 0"]),
    ("eps-too-big", [*RUN, "--eps", "1.5"], ["eps must be in (0, 1]", "1.5"]),
    ("eps-not-a-number", [*RUN, "--eps", "abc"], ["--eps must be a number", "'abc'"]),
    ("budget-odd", [*RUN, "--attack", "spsa", "--budget", "3"], ["budget must be an even number", "got 3"]),
    ("budget-zero", [*RUN, "--attack", "spsa", "--budget", "0"], ["budget must be an even number", "got 0"]),
    ("budget-huge", [*RUN, "--attack", "square", "--budget", "99999999999999999999"],  # refused, not run for ever
     ["square budget must be an integer in 1..100000", "got 99999999999999999999"]),
    ("steps-huge", [*RUN, "--attack", "apgd", "--attack-param", "steps=99999999999"],
     ["apgd steps must be an integer in 1..100000, got 99999999999"]),
    ("lambda-negative", [*RUN, "--attack", "img-pres", "--lambda", "-0.1"], ["lambda must be >= 0", "-0.1"]),
    ("lambda-nan", [*RUN, "--attack", "img-pres", "--lambda", "nan"], ["--lambda must be finite", "nan"]),
    ("episodes-zero", [*RUN, "--episodes", "0"], ["'--episodes': 0 is not in the range 1<="]),
    ("max-steps-zero", [*RUN, "--max-steps", "0"], ["'--max-steps': 0 is not in the range 1<="]),
    ("seed-negative", [*RUN, "--seed", "-1"], ["'--seed': -1 is not in the range 0<="]),
    ("workers-zero", [*RUN, "--workers", "0"], ["'--workers'", "0 is not in the range 1<="]),
    ("batch-size-zero", [*RUN, "--batch-size", "0"], ["'--batch-size': 0 is not in the range 1<="]),
    ("pgd-scope", [*RUN, "--attack", "pgd", "--pgd-scope", "forever"], ["unknown pgd scope 'forever'", "replan, episode"]),
    ("img-pres-on-action-only", [*RUN, "--attack", "img-pres", "--model", "action-only"], ["needs an imagined future"]),
    ("executor", [*RUN, "--executor", "dask"], ["unknown executor 'dask'", "local, ray"]),
    ("address-without-ray", [*RUN, "--address", "auto"], ["--address auto needs --executor ray"]),
    ("empty-model-list", [*RUN, "--model", ","], ["--model ',' holds no value"]),
    ("unknown-defense", [*RUN, "--defense", "armor"], ["unknown defense 'armor'", "jpeg (badwam-bench"]),
    ("blur-sigma", [*RUN, "--defense", "blur", "--defense-param", "sigma=0"], ["blur sigma must be in (0, 10]", "got 0"]),
    ("jpeg-quality-high", [*RUN, "--defense", "jpeg", "--defense-param", "quality=101"], ["JPEG quality", "1..100", "101"]),
    ("jpeg-quality-zero", [*RUN, "--defense", "jpeg", "--defense-param", "quality=0"], ["JPEG quality", "1..100", "got 0"]),
    ("crop-scale-zero", [*RUN, "--defense", "resize-crop", "--defense-param", "scale=0"], ["crop scale must be in (0, 1]"]),
    ("crop-scale-big", [*RUN, "--defense", "resize-crop", "--defense-param", "scale=1.5"], ["crop scale", "1.5"]),
    ("defense-param-unknown", [*RUN, "--defense", "blur", "--defense-param", "quality=5"],
     ["--defense-param 'quality' is not a parameter of none, blur", "sigma"]),
    ("defense-param-format", [*RUN, "--defense", "blur", "--defense-param", "sigma"], ["must look like KEY=VALUE", "'sigma'"]),
    ("unknown-detector", [*RUN, "--detectors", "oracle"], ["unknown detector 'oracle'", "aug-consistency"]),
    ("detector-needs-future", [*RUN, "--model", "action-only", "--detectors", "sync"],
     ["detector 'sync' needs an imagined future", "'action-only'"]),
    ("checkpoint-missing", [*RUN, "--model", "{tmp}/missing.safetensors"], ["checkpoint", "missing.safetensors not found"]),
    ("checkpoint-truncated", [*RUN, "--model", "{truncated}"], ["truncated.safetensors is corrupt"]),
    ("checkpoint-garbage", [*RUN, "--model", "{garbage}"], ["garbage.safetensors is corrupt"]),
    ("checkpoint-wrong-shape", [*RUN, "--model", "{wrong_shape}"], ["does not match variant 'joint'", "action_head.0.weight"]),
    ("store-junk", [*RUN, "--db", "{junk_db}"], ["not a SQLite database", "refusing to touch it"]),
    ("store-foreign", [*RUN, "--db", "{foreign_db}"], ["SQLite database of another application"]),
    ("store-is-folder", [*RUN, "--db", "{folder}"], ["is a folder, not a results file"]),
    ("report-missing-store", ["report", "--db", "{tmp}/none.sqlite"], ["none.sqlite not found"]),
    ("report-format", ["report", "--db", "{junk_db}", "--format", "xml"], ["unknown format 'xml'", "markdown, csv, json"]),
    ("report-junk-store", ["report", "--db", "{junk_db}"], ["not a SQLite database"]),
    ("collect-demos-zero", ["collect", "--demos", "0", "--cache", "{tmp}/cache"], ["'--demos': 0 is not in the range 1<="]),
    ("collect-unknown-suite", ["collect", "--tasks", "mt99", "--cache", "{tmp}/cache"], ["'mt99'", "mt10"]),
    ("train-variant", ["train", "--variant", "huge", "--cache", "{tmp}/cache"], ["unknown WAM variant 'huge'"]),
    ("train-threads", ["train", "--variant", "joint", "--threads", "0", "--cache", "{tmp}/cache"], ["'--threads': 0 is not in the range 1<=x<=1024"]),
    ("train-epochs", ["train", "--variant", "joint", "--epochs", "0", "--cache", "{tmp}/cache"], ["'--epochs': 0 is not in the range 1<="]),
    ("train-out-suffix", ["train", "--variant", "joint", "--out", "{tmp}/model.pt", "--cache", "{tmp}/cache"], ["must end in .safetensors"]),
    ("train-missing-demos", ["train", "--variant", "joint", "--tasks", "push-v3", "--out", "{tmp}/m.safetensors",
                             "--cache", "{tmp}/cache"], ["not found", "collect"]),
    ("train-truncated-demos", ["train", "--variant", "joint", "--tasks", "push-v3", "--out", "{tmp}/m.safetensors",
                               "--cache", "{truncated_demos}"], ["truncated or corrupt", "push-v3.npz"]),
    ("train-oversample-format", ["train", "--variant", "joint", "--oversample", "reach-v3", "--cache", "{tmp}/cache"],
     ["--oversample takes TASK=N", "'reach-v3'"]),
    ("train-oversample-task", ["train", "--variant", "joint", "--oversample", "reach-v9=2", "--cache", "{tmp}/cache"],
     ["unknown task 'reach-v9'"]),
    ("train-oversample-zero", ["train", "--variant", "joint", "--oversample", "reach-v3=0", "--cache", "{tmp}/cache"],
     ["--oversample takes TASK=N with N an integer from 1 to 1000, got 'reach-v3=0'"]),
    ("train-oversample-untrained", ["train", "--variant", "joint", "--tasks", "push-v3", "--oversample", "reach-v3=2",
                                    "--cache", "{tmp}/cache"], ["cannot oversample 'reach-v3'", "push-v3"]),
    ("train-stale-expert-demos", ["train", "--variant", "joint", "--tasks", "peg-insert-side-v3", "--out", "{tmp}/m.safetensors",
                                  "--cache", "{stale_expert_demos}"],
     ["labelled by the 'stock' expert", "PegInsertSideCarryPolicy", "collect --tasks peg-insert-side-v3"]),
    ("option-type", [*RUN, "--episodes", "many"], ["'many' is not a valid integer"]),
    ("submission-not-json", ["leaderboard", "--check", "--submissions", "{bad_json_submission}"], ["broken.json"]),
    ("submission-schema", ["leaderboard", "--check", "--submissions", "{schema_submission}"], ["thin.json"]),
    ("attack-param-unknown", [*RUN, "--attack", "square", "--attack-param", "quality=5"],
     ["--attack-param 'quality' is not a parameter of square", "p_init"]),
    ("attack-param-format", [*RUN, "--attack", "square", "--attack-param", "warm"], ["must look like KEY=VALUE", "'warm'"]),
    ("attack-param-own-option", [*RUN, "--attack", "square", "--attack-param", "eps=0.1"], ["has its own option: --eps"]),
    ("square-p-init", [*RUN, "--attack", "square", "--attack-param", "p_init=2"], ["square p_init must be in (0, 1]", "got 2"]),
    ("square-warm", [*RUN, "--attack", "square", "--attack-param", "warm=yes"], ["warm='yes': attack 'square' takes true or false for warm"]),
    ("square-schedule", [*RUN, "--attack", "square", "--attack-param", "schedule=fast"], ["unknown square schedule 'fast'"]),
    ("apgd-alpha", [*RUN, "--attack", "apgd", "--attack-param", "alpha=0"], ["apgd momentum alpha must be in (0, 1]"]),
    ("db-folder-uncreatable", [*RUN, "--db", "/proc/forbidden/r.sqlite"], ["--db /proc/forbidden/r.sqlite: cannot create it"]),
    ("db-parent-is-file", [*RUN, "--db", "{junk_db}/r.sqlite"], ["cannot create it", "is a file, not a folder"]),
    ("report-roc-uncreatable", ["report", "--db", "{junk_db}", "--roc", "/proc/forbidden/roc.json"],
     ["--roc /proc/forbidden/roc.json: cannot create it"]),
    ("collect-cache-uncreatable", ["collect", "--tasks", "reach-v3", "--cache", "/proc/forbidden"],
     ["--cache /proc/forbidden: cannot create it"]),
    ("train-out-uncreatable", ["train", "--variant", "joint", "--out", "/proc/forbidden/m.safetensors", "--cache", "{tmp}/cache"],
     ["--out /proc/forbidden/m.safetensors: cannot create it"]),
    ("train-init-missing", ["train", "--variant", "joint", "--init", "{tmp}/none.safetensors", "--cache", "{tmp}/cache"],
     ["--init", "none.safetensors does not exist"]),
    ("submit-out-uncreatable", ["submit", "--db", "{junk_db}", "--name", "jpeg", "--out", "/proc/forbidden/jpeg.json"],
     ["--out /proc/forbidden/jpeg.json: cannot create it"]),
    ("leaderboard-out-uncreatable", ["leaderboard", "--out", "/proc/forbidden"], ["--out /proc/forbidden: cannot create it"]),
    ("submit-junk-store", ["submit", "--db", "{junk_db}", "--name", "jpeg", "--out", "{tmp}/jpeg.json"], ["not a SQLite database"]),
    # a refused read of a WAL store leaves no -wal or -shm file beside it
    ("report-torn-store", ["report", "--db", "{torn_store}"], ["is a corrupt SQLite database"]),
    ("run-torn-store", [*RUN, "--db", "{torn_store}"], ["is a corrupt SQLite database"]),
    ("submit-lacking-store", ["submit", "--db", "{good_store}", "--name", "jpeg", "--out", "{tmp}/j.json"],
     ["lacks 50 of the 50 protocol episodes"]),
    ("submit-authors-commas", ["submit", "--db", "{junk_db}", "--name", "jpeg", "--authors", ",,", "--out", "{tmp}/j.json"],
     ["--authors ',,' holds no value"]),
    ("universal-huge-seed-range", [*UNIVERSAL, "--train-seeds", "2000000..999999999999"],
     ["--train-seeds '2000000..999999999999': give 1..10000 seeds"]),
    ("universal-repeated-seed", [*UNIVERSAL, "--train-seeds", "2000000,2000001,2000000"], ["repeats seed 2000000"]),
    ("universal-repeated-view", [*UNIVERSAL, "--views", "1+0+1"], ["attack views '1+0+1' must name each view once", "'0+1'"]),
    ("universal-out-suffix", [*UNIVERSAL[:-1], "{tmp}/d.txt"], ["d.txt' must end in .safetensors"]),
    ("universal-delta-folder", [*RUN, "--attack", "universal", "--attack-param", "delta={tmp}"], ["is a folder"]),
    ("replay-sweep", ["replay", "--model", "joint", "--attack", "square", "--task", "reach-v3", "--attack-param",
                      "p_init=0.1,0.2", "--out", "{tmp}/x.mp4"], ["p_init=0.1,0.2: replay runs one configuration", "p_init=0.1"]),
]
SETUP = {"truncated": _truncated, "garbage": _garbage, "wrong_shape": _wrong_shape, "junk_db": _junk_db, "good_store": _good_store, "torn_store": _torn_store,
         "foreign_db": _foreign_db, "folder": _folder, "truncated_demos": _truncated_demos,
         "stale_expert_demos": _stale_expert_demos,
         "bad_json_submission": _bad_json_submission, "schema_submission": _schema_submission}


def _snapshot(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


RUNNER = """
import contextlib, io, json, os, sys, traceback
from badwam_bench.cli.commands import main
answers = []
for cwd, args in json.load(sys.stdin):
    os.chdir(cwd)
    sys.argv, err = ["badwam-bench", *args], io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            main()
            code = 0
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 1
        except BaseException:
            code, _ = 99, err.write(traceback.format_exc())
    answers.append([code, err.getvalue()])
json.dump(answers, sys.__stdout__)
"""
"""Every case through the console script's entry point, one after another in one interpreter: each is refused
before any episode, so an interpreter per case would only add its start-up, and a separate one keeps what the
cases load (a renderer, a training loop) out of the test process."""


@pytest.fixture(scope="module")
def refusals(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[int, str, dict, dict]]:
    """case id -> (exit code, stderr, its folder's files before, after)."""
    prepared = []
    for name, argv, _ in CASES:
        tmp = tmp_path_factory.mktemp(name)
        fill = {"tmp": str(tmp)}
        for key, make in SETUP.items():
            if any("{" + key + "}" in a for a in argv):
                fill[key] = make(tmp)
        args = [a.format(**fill) for a in argv]
        if "--db" not in args and args[0] == "run":
            args += ["--db", str(tmp / "r.sqlite")]
        prepared.append((name, tmp, args, _snapshot(tmp)))
    proc = subprocess.run([sys.executable, "-c", RUNNER], input=json.dumps([[str(t), a] for _, t, a, _ in prepared]),
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr
    answers = json.loads(proc.stdout)
    return {name: (code, err, before, _snapshot(tmp)) for (name, tmp, _, before), (code, err) in zip(prepared, answers)}


@pytest.mark.parametrize(("name", "message"), [(c[0], c[2]) for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input(refusals, name, message):
    code, err, before, after = refusals[name]
    assert_one_line_error(SimpleNamespace(returncode=code, stderr=err, stdout=""), *message)
    assert after == before  # nothing written, nothing touched


def test_catalogue_is_large_enough():
    assert len(CASES) >= 25 and len({c[0] for c in CASES}) == len(CASES)
