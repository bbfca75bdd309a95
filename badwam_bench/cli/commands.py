"""The ``badwam-bench`` command line: run closed-loop evaluations, report, publish (collect and train: ``training``)."""

from __future__ import annotations

import os
import sys
import warnings
from pathlib import Path

import click

from badwam_bench.running import options
from badwam_bench.errors import BadInputError
from badwam_bench.running.options import COUNT, FINITE_NONNEGATIVE, PATH, SEED, FiniteFloat
from badwam_bench.paths import check_input_file, check_output_dir, check_output_file, replacing
from badwam_bench.cli.purifier import train_purifier_command
from badwam_bench.cli.training import collect, train
from badwam_bench.cli.universal import universal
from badwam_bench.version import VERIFY_SAMPLE

warnings.filterwarnings("ignore", module="metaworld")


@click.group()
def cli() -> None:
    """Adversarial robustness of world-action models on Meta-World, in closed loop."""


@cli.command()
@click.option("--model", "models", default="joint", show_default=True,
              help="Comma-separated WAMs (action-only, joint, idm) or .safetensors paths.")
@click.option("--attack", "attacks", default="none,spsa,img-pres,square,pgd", show_default=True,
              help="Comma-separated attacks; 'none' is the clean run. See `badwam-bench list`.")
@click.option("--attack-source", default=None, callback=options.attack_source, help="Transfer: optimize on this WAM, execute on --model.")
@click.option("--defense", "defenses", default="none", show_default=True,
              help="Comma-separated defenses wrapping the executed WAM; the undefended baseline always runs too.")
@click.option("--defense-param", "defense_params", multiple=True, metavar="KEY=VALUE",
              help="A defense parameter, e.g. sigma=1.5 or quality=75 (repeatable). See `badwam-bench list`.")
@click.option("--attack-param", "attack_params", multiple=True, metavar="KEY=VALUE",
              help="An attack parameter, e.g. warm=true or p_init=0.1 (repeatable; comma list = sweep). See `badwam-bench list`.")
@click.option("--adaptive", is_flag=True, help="Attacks query (pgd: differentiate through) the defended pipeline.")
@click.option("--evade", multiple=True, metavar="DETECTOR",
              help="The attacks also minimize this detector's score, J - mu * score / clean score (repeatable).")
@click.option("--mu", default=None, type=FINITE_NONNEGATIVE, help="Evasion weight for --evade [default: the calibrated 0.3].")
@click.option("--detectors", default="all", show_default=True,
              help="Comma-separated detectors scoring every replan, 'all' (those the model supports) or 'none'.")
@click.option("--tasks", default="quick", show_default=True, help="Suite (quick, mt10, mt50) or comma-separated tasks.")
@click.option("--episodes", default=5, show_default=True, type=COUNT, help="Evaluation episodes per task.")
@click.option("--max-steps", default=None, type=COUNT,
              help="Stop an unsolved episode after this many steps (keyed; the smoke protocol's short episodes) "
                   "[default: the documented 200 on MT10, 500 on MT50].")
@click.option("--eps", default="0.03", show_default=True, help="l-inf budget in [0,1] units (comma list = sweep).")
@click.option("--budget", default="16", show_default=True, help="Black-box queries per replan (spsa, img-pres: even >= 2; comma list = sweep).")
@click.option("--lambda", "lambdas", default=None, help="img-pres weight on D_img (comma list = sweep) [default: calibrated].")
@click.option("--pgd-scope", default="replan", show_default=True, help="pgd: re-optimize every replan, or once per episode.")
@click.option("--seed", default=0, show_default=True, type=SEED, help="Run seed: episode seeds are seed*10000 + e.")
@options.workers_option()
@click.option("--batch-size", default=10, show_default=True, type=COUNT, help="Episodes per lockstep batch (one job of a worker).")
@click.option("--executor", default="local", show_default=True, help="local (process pool) or ray (pip install 'badwam-bench[ray]').")
@click.option("--address", default=None, help="Ray cluster to join (auto or HOST:PORT) [default: start a local Ray].")
@options.db_option()
@click.option("--zero-shot", is_flag=True,
              help="Allow tasks a model was not trained on (its card's tasks); their rows are marked zero-shot.")
@options.plugin_timeout_option
def run(models: str, attacks: str, attack_source: str | None, defenses: str, defense_params: tuple[str, ...],
        attack_params: tuple[str, ...], adaptive: bool, evade: tuple[str, ...], mu: float | None, detectors: str,
        tasks: str, episodes: int, max_steps: int | None, eps: str, budget: str, lambdas: str | None, pgd_scope: str,
        seed: int, workers: int, batch_size: int, executor: str, address: str | None, db: Path | None,
        zero_shot: bool) -> None:
    """Closed-loop runs of every model x defense x attack (x parameter sweep); results go to the store, tables to stdout.

    With no options: the quick profile (joint WAM, 5 tasks x 5 episodes, clean vs spsa, img-pres, square and pgd),
    every replan scored by every detector. Rerunning a command skips the episodes already in the store.
    """
    from badwam_bench.errors import choose
    from badwam_bench.results.report import run_tables
    from badwam_bench.results.store import Store, default_db_path
    from badwam_bench.results.tables import render
    from badwam_bench.running.execution import EXECUTORS, execute
    from badwam_bench.running.plan import RunSettings, plan_run
    from badwam_bench.running.provenance import scores_key

    if workers < 1 or batch_size < 1:
        raise BadInputError(f"workers and batch size must be >= 1, got {workers} and {batch_size}")
    choose("executor", executor, EXECUTORS)
    if address is not None and executor != "ray":
        raise BadInputError(f"--address {address} needs --executor ray")
    options.refuse_ignored(options.names(attacks, "attack"))  # an option given on the command line and ignored
    db = db or default_db_path()
    plan = plan_run(RunSettings(models, attacks, defenses, tasks, episodes, seed, detectors, attack_params,
                                defense_params, adaptive, evade, mu, eps, budget, lambdas, pgd_scope, attack_source,
                                max_steps, zero_shot), db)
    for skipped in plan.skipped:
        click.echo(f"note: skipping {skipped}", err=True)
    configs, pairs = plan.configs, plan.pairs
    with Store(db) as store:
        before = sum(len(store.done(c.key(), tuple(scores_key(d) for d in c.plugins.detectors)) & set(pairs)) for c in configs)
        results = execute(list(configs), plan.tasks, episodes, workers, store, batch_size=batch_size, executor=executor,
                          address=address, zero_shot=zero_shot, validated=True)
        click.echo(render(run_tables(store, configs, pairs), "markdown"))
    ran = sum(len(r) for r in results.values())
    others = len(configs) * len(pairs) - before - ran
    elsewhere = f", {others} run meanwhile by another process on the same store" if others else ""
    click.echo(f"{ran} episodes run, {before} already in {db}{elsewhere} (`badwam-bench report --db {db}` for all tables)",
               err=True)


@cli.command()
@click.option("--db", type=PATH, default=None, help="Results store [default: results/badwam.sqlite].")
@click.option("--format", "fmt", default="markdown", show_default=True, help="markdown, csv or json.")
@click.option("--roc", type=PATH, default=None, help="Also write every detector's ROC curve points (JSON).")
def report(db: Path | None, fmt: str, roc: Path | None) -> None:
    """Print the paper's tables (main, sanity, pass@k, failure profile, shifts, transfer, ablations, defenses, detectors)."""
    import json

    from badwam_bench.errors import choose
    from badwam_bench.results.groups import load_groups
    from badwam_bench.results.tables import FORMATS, render
    from badwam_bench.results.report import build_tables, detection_cells, per_task_table, roc_curves
    from badwam_bench.results.store import Store, default_db_path

    choose("format", fmt, FORMATS)
    if roc is not None:
        check_output_file(roc, "--roc")
    with Store(db or default_db_path(), readonly=True) as store:
        cells = detection_cells(store, load_groups(store))
        click.echo(render(build_tables(store, cells) + [per_task_table(store)], fmt))
    if roc is not None:
        with replacing(roc, "--roc") as tmp:
            tmp.write_text(json.dumps(roc_curves(cells), indent=1) + "\n")


@cli.command()
@click.option("--db", type=PATH, default=None, help="Results store [default: results/badwam.sqlite].")
@click.option("--out", type=PATH, default=Path("figures"), show_default=True, help="Folder for the PNG and SVG files.")
def figures(db: Path | None, out: Path) -> None:
    """The paper's figures (PNG + SVG) for whatever the store holds; a figure without data is skipped with a note."""
    from badwam_bench.results.figures import make_figures
    from badwam_bench.results.store import Store, default_db_path

    check_output_dir(out, "--out")
    with Store(db or default_db_path(), readonly=True) as store:
        written, skipped = make_figures(store, out)
    for line in skipped:
        click.echo(line, err=True)
    click.echo(f"wrote {len(written) // 2} figures (PNG and SVG) to {out}")


@cli.command()
@click.option("--model", default="joint", show_default=True, help="A registered WAM or a .safetensors path.")
@click.option("--attack", default="square", show_default=True, help="The attack ('none' for a clean episode).")
@click.option("--task", required=True, help="The Meta-World task, e.g. push-v3.")
@click.option("--seed", default=0, show_default=True, type=click.IntRange(0, 2**31 - 1), help="The episode seed, as the store records it (run seed = seed // 10000).")
@click.option("--defense", default="none", show_default=True, help="A defense wrapping the executed WAM.")
@click.option("--defense-param", "defense_params", multiple=True, metavar="KEY=VALUE", help="A defense parameter (repeatable).")
@click.option("--attack-param", "attack_params", multiple=True, metavar="KEY=VALUE", help="An attack parameter (repeatable).")
@click.option("--adaptive", is_flag=True, help="The attack queries (apgd: differentiates through) the defense.")
@click.option("--evade", multiple=True, metavar="DETECTOR", help="The attack also minimizes this detector's score.")
@click.option("--mu", default=None, type=FINITE_NONNEGATIVE, help="Evasion weight for --evade.")
@click.option("--eps", default=0.03, show_default=True, type=FiniteFloat(0, 1), help="l-inf budget in [0, 1] units.")
@click.option("--budget", default=16, show_default=True, type=click.IntRange(1, 100_000), help="Queries per replan.")
@click.option("--max-steps", default=None, type=COUNT, help="The run's --max-steps, if it set one (smoke: 64).")
@click.option("--out", type=PATH, required=True, help="The video file (.mp4, or .gif with --gif).")
@click.option("--gif", is_flag=True, help="Write an animated GIF instead of an MP4.")
@click.option("--scale", default=3, show_default=True, type=click.IntRange(1, 8), help="Draw each view this many times larger.")
@options.db_option("A results store to compare with: the replayed episode must match its stored outcome.")
@options.plugin_timeout_option
def replay(model: str, attack: str, task: str, seed: int, defense: str, defense_params: tuple[str, ...],
           attack_params: tuple[str, ...], adaptive: bool, evade: tuple[str, ...], mu: float | None, eps: float, budget: int,
           max_steps: int | None, out: Path, gif: bool, scale: int, db: Path | None) -> None:
    """Re-run one episode exactly as `run` does and write it as a video: clean, attacked, perturbation, futures, scores."""
    from badwam_bench import registry
    from badwam_bench.sim.envs import resolve_tasks
    from badwam_bench.running.configs import build_config
    from badwam_bench.running.replay import replay as write_replay
    from badwam_bench.running.runner import evaluation_seeds

    tasks = resolve_tasks(task)
    if len(tasks) != 1:
        raise BadInputError(f"--task names one task, got {task!r} ({len(tasks)} tasks); e.g. --task push-v3")
    (task,) = tasks
    if evade and attack == "none":
        raise BadInputError("--evade makes an attack also minimize a detector's score; --attack none has none to evade")
    options.refuse_ignored([attack])
    run_seed, episode = divmod(seed, 10_000)
    evaluation_seeds(run_seed, episode + 1)
    suffix = ".gif" if gif else ".mp4"
    if out.suffix.lower() != suffix:
        raise BadInputError(f"--out must end in {suffix}{' (or drop --gif for .mp4)' if gif else ' (or pass --gif for .gif)'}, got {out}")
    check_output_file(out, "--out")
    registry.get("defense", defense)
    defense_settings = options.defense_options(defense_params, [defense])
    swept = options.attack_options(attack_params, [attack])
    for key, values in swept.items():
        if len(values) > 1:  # run sweeps a comma list; one episode has one value
            raise BadInputError(f"--attack-param {key}={','.join(map(str, values))}: replay runs one configuration; "
                                f"give one value, e.g. {key}={values[0]}")
    combo = {"eps": eps, "budget": budget, **{k: v[0] for k, v in swept.items()}}
    config = build_config(model, attack, combo, defense, defense_settings, adaptive, options.detectors_for(model, "all", True),
                          run_seed, None, options.evasion(evade, mu), max_steps)
    stored = _stored_episode(db, config.key(), task, seed) if db is not None else None
    done = write_replay(config, task, seed, out, gif, scale)
    click.echo(f"wrote {out}: {done.frames} frames (one per replan), {'success' if done.result.success else 'failure'} "
               f"after {done.result.steps} steps")
    if db is not None:
        if stored is None:
            click.echo(f"{db} holds no such episode to compare with", err=True)
        elif (bool(stored["success"]), stored["steps"]) != (done.result.success, done.result.steps):
            raise BadInputError(f"the replay does not reproduce {db}'s episode: stored {'success' if stored['success'] else 'failure'} "
                                f"after {stored['steps']} steps; the code or a plugin changed without a new key")
        else:
            click.echo(f"matches the episode stored in {db}", err=True)


def _stored_episode(db: Path, key: str, task: str, seed: int) -> dict | None:
    """The episode (task, seed) of configuration ``key`` in the store ``db``, or None."""
    from badwam_bench.results.store import Store

    check_input_file(db, "--db")
    with Store(db, readonly=True) as store:
        return next((e for e in store.episodes(key) if e["task"] == task and e["seed"] == seed), None)


@cli.command(name="check")
@click.argument("name")
@click.option("--kind", default=None, help="defense, detector, model or attack [default: whichever NAME is registered as].")
@options.plugin_timeout_option
def check_command(name: str, kind: str | None) -> None:
    """Hold a plugin to its protocol in seconds, before any episode: its name, params() round trip, identity, and a
    call on a gray observation (a defense's transform and backward, a detector's score, a model's predict, an
    attack's replan). `run` and `submit --run` run it first; every failure is one line naming the rule."""
    from badwam_bench.running.plugin_check import check, resolve_kind

    kind = resolve_kind(name, kind)
    passed = check(name, kind)
    click.echo(f"{kind} {name!r} passes: {', '.join(passed)}")


@cli.command(name="list")
def list_components() -> None:
    """Every attack, defense, detector and model, with where it comes from."""
    from badwam_bench import registry
    from badwam_bench.models import CHECKPOINT_DIR, shipped_models

    for kind, title in (("attack", "attacks"), ("defense", "defenses"), ("detector", "detectors")):
        click.echo(f"{title}:")
        for name, source in registry.available(kind).items():
            click.echo(f"  {name:22s} {source}")
            if kind in ("attack", "defense"):
                click.echo(f"  {'':22s} parameters: {options.parameters(kind, name)}")
    click.echo("models:")
    for name, source in registry.available("model").items():
        shipped = name in shipped_models()
        click.echo(f"  {name:22s} {CHECKPOINT_DIR / (name + '.safetensors') if shipped else source}{' [shipped]' if shipped else ''}")


@cli.command()
@options.db_option()
@click.option("--name", required=True, help="A registered defense, detector or model (see `badwam-bench list`).")
@click.option("--kind", default=None, help="defense, detector or model [default: whichever --name is registered as].")
@click.option("--full", is_flag=True, help="Protocol v3 full (MT10 x 20 episodes) instead of quick (5 tasks x 10).")
@click.option("--smoke", is_flag=True, help="Protocol v3 smoke (reach-v3 x 1 episode of at most 64 steps, on joint): a plugin's end-to-end check, "
                   "never ranked with quick.")
@click.option("--authors", default="", help="Comma-separated authors [default: '<distribution> authors'].")
@click.option("--link", default="", help="http(s) link to the method (paper, repository).")
@click.option("--command", "command", default=None,
              help="The exact badwam-bench command(s) that produced the results [default: reconstructed from the store].")
@click.option("--out", type=PATH, default=None,
              help="Submission file [default: leaderboard/submissions/NAME.json; with --full or --smoke, "
                   "leaderboard/full/... or leaderboard/smoke/...].")
@click.option("--run", "run_protocol", is_flag=True,
              help="First run every episode the protocol needs into --db (resumable), then write the submission.")
@click.option("--full-grid", is_flag=True,
              help="Every attack on every episode, for the per-attack tables [default with --run: a cascade, each "
                   "attack only on the episodes its track has not yet broken; the same robust success].")
@click.option("--check", "checks", multiple=True, metavar="KEY=VALUE",
              help="--run: also an optional apgd strength check: eot=8 (warm=true and steps=64 are required of every entry).")
@options.workers_option("--run: worker processes (or Ray CPUs).")
@click.option("--batch-size", default=10, show_default=True, type=COUNT, help="--run: episodes per lockstep batch.")
@click.option("--executor", default="local", show_default=True, help="--run: local (process pool) or ray.")
@click.option("--address", default=None, help="--run: Ray cluster to join (auto or HOST:PORT).")
@options.plugin_timeout_option
def submit(db: Path | None, name: str, kind: str | None, full: bool, smoke: bool, authors: str, link: str, command: str | None,
           out: Path | None, run_protocol: bool, full_grid: bool, checks: tuple[str, ...], workers: int, batch_size: int,
           executor: str, address: str | None) -> None:
    """Write a leaderboard submission (one JSON file) for a defense, detector or model from a results store.

    With --run it is one command from a registered entry to its submission: it runs the protocol's
    required runs first. Without --run the store must hold them: a full grid if it has every episode,
    a cascade otherwise.
    """
    from badwam_bench.errors import choose
    from badwam_bench.running.execution import EXECUTORS
    from badwam_bench.leaderboard import SUITES, default_filename, dumps, write_atomic
    from badwam_bench.results.store import Store, check_writable, default_db_path
    from badwam_bench.publishing.submit import build_submission, read_submission, resolve_kind

    if link and not (link.startswith("http://") or link.startswith("https://")):
        raise BadInputError(f"--link must be an http(s) URL, got {link!r}")
    if full and smoke:
        raise BadInputError("--full and --smoke name two protocols; give one")
    options.only_with(run_protocol, "--run", "workers", "batch_size", "executor", "address")
    choose("executor", executor, EXECUTORS)
    if address is not None and executor != "ray":
        raise BadInputError(f"--address {address} needs --executor ray")
    if checks and not run_protocol:
        raise BadInputError("--check adds a run to --run; give --run too (without it, submit reads the store as it is)")
    suite = "full" if full else "smoke" if smoke else "quick"
    board = Path("leaderboard") if suite == "quick" else Path("leaderboard") / suite  # one board per protocol
    out = out or board / "submissions" / default_filename(name)
    check_output_file(out, "--out")
    kind = resolve_kind(name, kind)
    db = db or default_db_path()
    author_list = tuple(options.names(authors, "authors")) if authors.strip() else ()
    if run_protocol:
        from badwam_bench.publishing.cascade import run_protocol as run_all
        from badwam_bench.running.plugin_check import check

        check(name, kind)  # the entry's name and protocol, before its first episode
        check_writable(db)
        mode = "full-grid" if full_grid else "cascade"
        chosen = optional_checks(checks)
        with Store(db) as store:
            done = run_all(kind, name, SUITES[suite], store, mode, workers, executor, address, batch_size, checks=chosen)
            submission = build_submission(store, name, kind, author_list, link, command, suite, mode)
        click.echo(f"{done.ran} episodes run, {done.stored} already in {db}, {done.pruned} pruned by the cascade "
                   f"(of {done.total} in the full grid)", err=True)
    else:
        with Store(db, readonly=True) as store:
            submission = read_submission(store, name, kind, author_list, link, command, suite, full_grid)
    write_atomic(out, dumps(submission))
    click.echo(f"wrote {out} ({submission['kind']} {name!r}, {submission['mode']}, {len(submission['results'])} results)")


def optional_checks(texts: tuple[str, ...]) -> tuple[dict, ...]:
    """``--check KEY=VALUE`` values as parameter sets of the protocol's optional strength checks."""
    from badwam_bench.errors import choose
    from badwam_bench.leaderboard.protocol import CONVERGENCE_CHECKS

    valid = {",".join(f"{k}={str(v).lower()}" for k, v in p.items()): p for _, p in CONVERGENCE_CHECKS}
    return tuple(valid[choose("optional strength check", t.strip().lower(), tuple(valid))] for t in texts)


@cli.command()
@click.option("--submissions", type=PATH, default=Path("leaderboard/submissions"), show_default=True,
              help="Folder of submission files (*.json).")
@click.option("--out", type=PATH, default=Path("leaderboard"), show_default=True,
              help="Where README.md and index.html are written.")
@click.option("--check", is_flag=True, help="Only validate the submissions; write nothing.")
@click.option("--db", type=PATH, default=None,
              help="Also check every submission's numbers against this results store.")
@click.option("--verify-sample", type=click.IntRange(0, 100_000), default=VERIFY_SAMPLE, show_default=True,
              help="Episodes of each entry re-run before the board is written (0: write it unverified, and say so).")
@click.option("--verify-seed", type=click.IntRange(0, 2**63 - 1), default=None,
              help="Seed of the verification sample [default: a fresh random one, recorded in verification.json].")
@options.workers_option()
@options.plugin_timeout_option
def leaderboard(submissions: Path, out: Path, check: bool, db: Path | None, verify_sample: int,
                verify_seed: int | None, workers: int) -> None:
    """Validate every submission, verify it by re-running a random sample of its episodes, and regenerate the
    leaderboard (README.md, a self-contained index.html, and verification.json: what was re-run)."""
    import secrets

    from badwam_bench.publishing.publish import publish

    if not check:
        check_output_dir(out, "--out")
        for name in ("README.md", "index.html", "verification.json"):  # all refused before any is written
            check_output_file(out / name, "--out")
    seed = secrets.randbits(63) if verify_seed is None else verify_seed  # unpredictable: a forger cannot aim past it
    subs, errors = publish(submissions, out, db=db, check_only=check, verify_sample=verify_sample, verify_seed=seed,
                            workers=workers)
    if errors:
        for line in errors:
            click.echo(f"error: {line}", err=True)
        sys.exit(2)
    if check:
        click.echo(f"{len(subs)} submissions valid" + (f" and matching {db}" if db else ""))
    else:
        click.echo(f"wrote {out / 'README.md'} and {out / 'index.html'} from {len(subs)} submissions")


def _new_plugin_command(kind: str) -> click.Command:
    """``new-defense`` / ``new-detector`` / ``new-attack``: one command per plugin kind, the same options."""

    @cli.command(name=f"new-{kind}",
                 help=f"Scaffold an installable {kind} plugin NAME (pyproject with its entry point, the class, a test).")
    @click.argument("name")
    @click.option("--out", type=PATH, default=Path("."), show_default=True,
                  help="Folder in which the package folder badwam-NAME is created.")
    def command(name: str, out: Path) -> None:
        from badwam_bench.cli.scaffold import scaffold

        target = scaffold(kind, name, out)
        click.echo(f"wrote {target}: cd {target} && pip install -e '.[test]' && python -m pytest -q")

    return command


new_defense = _new_plugin_command("defense")
new_detector = _new_plugin_command("detector")
new_attack = _new_plugin_command("attack")
cli.add_command(collect)
cli.add_command(train)
cli.add_command(universal)
cli.add_command(train_purifier_command)


def main() -> None:
    """Entry point: user errors become one line on stderr and exit code 2, never a traceback; no process a plugin
    started outlives the command."""
    from badwam_bench.errors import DEBUG_HINT, one_line, raised_by_plugin
    from badwam_bench.running.watchdog import adopt_orphans, descendants, end_descendants

    callers = descendants()  # a caller's own processes when this runs in-process, never the command's to end
    adopt_orphans()
    try:
        cli.main(standalone_mode=False)
    except BadInputError as exc:
        debug = os.environ.get("BADWAM_DEBUG", "") not in ("", "0")
        if debug:
            import traceback

            exc.__suppress_context__ = False  # the plugin's own exception, which the one-line error hides
            traceback.print_exception(exc)
        hint = f" ({DEBUG_HINT})" if raised_by_plugin(exc) and not debug else ""
        click.echo(f"error: {one_line(exc)}{hint}", err=True)
        sys.exit(2)
    except click.exceptions.Abort:
        click.echo("interrupted: finished episodes are saved; rerun the same command to resume", err=True)
        sys.stdout.flush()
        sys.stderr.flush()
        end_descendants(callers)
        # The store is closed and every transaction committed or rolled back by now; exiting without
        # interpreter teardown keeps a renderer that Ctrl-C cut off mid-construction from printing
        # a traceback from its destructor.
        os._exit(130)
    except OSError as exc:  # a path that passed the checks and then failed (a full disk, a vanished folder)
        where = f" {exc.filename}" if exc.filename else ""
        click.echo(f"error: cannot access{where}: {exc.strerror or exc}", err=True)
        sys.exit(2)
    except click.ClickException as exc:
        click.echo(f"error: {exc.format_message()}".replace("\n", " "), err=True)
        sys.exit(exc.exit_code)
    finally:
        end_descendants(callers)
