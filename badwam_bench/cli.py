"""The ``badwam-bench`` command line: collect demos, train WAMs, run closed-loop evaluations."""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import click

from badwam_bench.errors import BadInputError

warnings.filterwarnings("ignore", module="metaworld")


@click.group()
def cli() -> None:
    """Adversarial robustness of world-action models on Meta-World, in closed loop."""


@cli.command()
@click.option("--tasks", default="mt10", show_default=True, help="Suite (mt10, mt50) or comma-separated task names.")
@click.option("--demos", "demos_per_task", default=100, show_default=True, help="Expert episodes per task (demo seed range).")
@click.option("--cache", type=click.Path(path_type=Path), default=None, help="Cache folder [default: $BADWAM_CACHE or ~/.cache/badwam-bench].")
@click.option("--workers", default=2, show_default=True, help="Worker processes.")
def collect(tasks: str, demos_per_task: int, cache: Path | None, workers: int) -> None:
    """Record scripted-expert demonstrations on the demo seeds (deterministic, cached, not committed)."""
    from badwam_bench.demos import collect as collect_demos
    from badwam_bench.demos import default_cache_dir
    from badwam_bench.envs import resolve_tasks

    if workers < 1:
        raise BadInputError(f"workers must be >= 1, got {workers}")
    counts = collect_demos(resolve_tasks(tasks), demos_per_task, cache or default_cache_dir(), workers)
    for task, n in counts.items():
        click.echo(f"{task:28s} {n:4d} successful demos")


@cli.command()
@click.option("--variant", required=True, help="action-only, joint or idm.")
@click.option("--tasks", default="mt10", show_default=True, help="Suite or comma-separated task names.")
@click.option("--epochs", default=15, show_default=True)
@click.option("--seed", default=0, show_default=True)
@click.option("--lr", default=1e-3, show_default=True, help="Peak learning rate of the one-cycle schedule.")
@click.option("--threads", default=2, show_default=True, help="Torch CPU threads.")
@click.option("--cache", type=click.Path(path_type=Path), default=None, help="Demo cache folder.")
@click.option("--out", type=click.Path(path_type=Path), default=None, help="Checkpoint path [default: ./<variant>.safetensors].")
@click.option("--init", type=click.Path(path_type=Path), default=None, help="Fine-tune from this checkpoint of the same variant.")
def train(variant: str, tasks: str, epochs: int, seed: int, lr: float, threads: int, cache: Path | None,
          out: Path | None, init: Path | None) -> None:
    """Behaviour-clone one WAM variant from the cached demos; writes safetensors + a JSON model card."""
    from badwam_bench.envs import resolve_tasks
    from badwam_bench.errors import choose
    from badwam_bench.models import VARIANTS
    from badwam_bench.train import train_and_save

    choose("WAM variant", variant, VARIANTS)
    if threads < 1 or epochs < 1 or not lr > 0:
        raise BadInputError(f"threads and epochs must be >= 1 and lr > 0, got {threads}, {epochs}, {lr}")
    out = out or Path(f"{variant}.safetensors")
    if out.suffix != ".safetensors":
        raise BadInputError(f"--out must end in .safetensors (the model card goes beside it as .json), got {out}")
    card = train_and_save(variant, out, tasks=resolve_tasks(tasks), epochs=epochs, seed=seed, cache=cache, threads=threads,
                          init=init, lr=lr)
    click.echo(f"wrote {out} ({card['training_seconds']} s of training)")


def _floats(text: str, name: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise BadInputError(f"--{name} must be a number or comma-separated numbers, got {text!r}") from None


def _ints(text: str, name: str) -> list[int]:
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise BadInputError(f"--{name} must be an integer or comma-separated integers, got {text!r}") from None


def _names(text: str) -> list[str]:
    return [x.strip() for x in text.split(",") if x.strip()]


@cli.command()
@click.option("--model", "models", default="joint", show_default=True,
              help="Comma-separated WAMs (action-only, joint, idm) or .safetensors paths.")
@click.option("--attack", "attacks", default="none,spsa,img-pres,pgd", show_default=True,
              help="Comma-separated attacks; 'none' is the clean run. See `badwam-bench list`.")
@click.option("--attack-source", default=None, help="Transfer: optimize on this WAM, execute on --model.")
@click.option("--defense", default="none", show_default=True, help="Defense wrapping the executed WAM.")
@click.option("--tasks", default="quick", show_default=True, help="Suite (quick, mt10, mt50) or comma-separated tasks.")
@click.option("--episodes", default=5, show_default=True, help="Evaluation episodes per task.")
@click.option("--eps", default="0.03", show_default=True, help="l-inf budget in [0,1] units (comma list = sweep).")
@click.option("--budget", default="16", show_default=True, help="SPSA queries per replan, even >= 2 (comma list = sweep).")
@click.option("--lambda", "lambdas", default=None, help="img-pres weight on D_img (comma list = sweep) [default: calibrated].")
@click.option("--pgd-scope", default="replan", show_default=True, help="pgd: re-optimize every replan, or once per episode.")
@click.option("--seed", default=0, show_default=True, help="Run seed: episode seeds are seed*10000 + e.")
@click.option("--workers", default=2, show_default=True, help="Worker processes.")
@click.option("--batch-size", default=10, show_default=True, help="Episodes per lockstep batch (one job of a worker).")
@click.option("--db", type=click.Path(path_type=Path), default=None, help="Results store [default: results/badwam.sqlite].")
def run(models: str, attacks: str, attack_source: str | None, defense: str, tasks: str, episodes: int, eps: str,
        budget: str, lambdas: str | None, pgd_scope: str, seed: int, workers: int, batch_size: int, db: Path | None) -> None:
    """Closed-loop runs of every model x attack (x parameter sweep); results go to the store, tables to stdout.

    With no options: the quick profile (joint WAM, 5 tasks x 5 episodes, clean vs spsa, img-pres and pgd).
    Rerunning a command skips the episodes already in the store.
    """
    from badwam_bench import registry
    from badwam_bench.envs import resolve_tasks
    from badwam_bench.errors import choose
    from badwam_bench.report import render, run_tables
    from badwam_bench.runner import RunConfig, evaluation_seeds, execute
    from badwam_bench.store import Store, check_writable, default_db_path

    task_list = resolve_tasks(tasks)
    evaluation_seeds(seed, episodes)
    choose("defense", defense, ["none"])
    if workers < 1 or batch_size < 1:
        raise BadInputError(f"workers and batch size must be >= 1, got {workers} and {batch_size}")
    sweeps = {"eps": _floats(eps, "eps"), "budget": _ints(budget, "budget"), "lam": _floats(lambdas, "lambda") if lambdas else [None],
              "scope": [pgd_scope]}
    configs = []
    for model in _names(models):
        for attack in _names(attacks):
            for combo in _cross(sweeps):
                params = registry.create("attack", attack, **combo).params()
                config = RunConfig(model, attack, tuple(sorted(params.items())), attack_source if attack != "none" else None, seed)
                if config not in configs:
                    configs.append(config)
    db = db or default_db_path()
    check_writable(db)
    from badwam_bench.errors import IncompatibleError
    from badwam_bench.runner import validate

    runnable = []
    for config in configs:
        try:
            validate(config)
            runnable.append(config)
        except IncompatibleError as exc:
            if len(_names(models)) == 1 and len(_names(attacks)) == 1:
                raise
            click.echo(f"note: skipping {config.model} x {config.attack}: {str(exc).split(';')[0]}", err=True)
    configs = runnable
    if not configs:
        raise BadInputError("nothing to run: no valid model x attack combination was given")
    pairs = [(t, s) for s in evaluation_seeds(seed, episodes) for t in task_list]
    with Store(db) as store:
        before = sum(len(store.done(c.key()) & set(pairs)) for c in configs)
        execute(configs, task_list, episodes, workers, store, batch_size=batch_size)
        click.echo(render(run_tables(store, configs, pairs), "markdown"))
    ran = len(configs) * len(pairs) - before
    click.echo(f"{ran} episodes run, {before} already in {db} (`badwam-bench report --db {db}` for all tables)", err=True)


def _cross(sweeps: dict[str, list]) -> list[dict]:
    combos = [{}]
    for name, values in sweeps.items():
        combos = [{**c, name: v} for c in combos for v in values]
    return combos


@cli.command()
@click.option("--db", type=click.Path(path_type=Path), default=None, help="Results store [default: results/badwam.sqlite].")
@click.option("--format", "fmt", default="markdown", show_default=True, help="markdown, csv or json.")
def report(db: Path | None, fmt: str) -> None:
    """Print the paper's tables (main, sanity, pass@k, failure profile, shifts, transfer, ablations) from a store."""
    from badwam_bench.errors import choose
    from badwam_bench.report import FORMATS, build_tables, per_task_table, render
    from badwam_bench.store import Store, default_db_path

    choose("format", fmt, FORMATS)
    with Store(db or default_db_path(), readonly=True) as store:
        click.echo(render(build_tables(store) + [per_task_table(store)], fmt))


def main() -> None:
    """Entry point: user errors become one line on stderr and exit code 2, never a traceback."""
    try:
        cli.main(standalone_mode=False)
    except BadInputError as exc:
        click.echo(f"error: {exc}", err=True)
        sys.exit(2)
    except click.exceptions.Abort:
        click.echo("interrupted: finished episodes are saved; rerun the same command to resume", err=True)
        sys.exit(130)
    except click.ClickException as exc:
        click.echo(f"error: {exc.format_message()}".replace("\n", " "), err=True)
        sys.exit(exc.exit_code)
