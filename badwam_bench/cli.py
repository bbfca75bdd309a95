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
@click.option("--threads", default=2, show_default=True, help="Torch CPU threads.")
@click.option("--cache", type=click.Path(path_type=Path), default=None, help="Demo cache folder.")
@click.option("--out", type=click.Path(path_type=Path), default=None, help="Checkpoint path [default: ./<variant>.safetensors].")
def train(variant: str, tasks: str, epochs: int, seed: int, threads: int, cache: Path | None, out: Path | None) -> None:
    """Behaviour-clone one WAM variant from the cached demos; writes safetensors + a JSON model card."""
    from badwam_bench.envs import resolve_tasks
    from badwam_bench.errors import choose
    from badwam_bench.models import VARIANTS
    from badwam_bench.train import train_and_save

    choose("WAM variant", variant, VARIANTS)
    out = out or Path(f"{variant}.safetensors")
    card = train_and_save(variant, out, tasks=resolve_tasks(tasks), epochs=epochs, seed=seed, cache=cache, threads=threads)
    click.echo(f"wrote {out} ({card['training_seconds']} s of training)")


@cli.command()
@click.option("--model", "models", default="action-only,joint,idm", show_default=True,
              help="Comma-separated shipped WAM names or .safetensors paths.")
@click.option("--tasks", default="mt10", show_default=True, help="Suite (mt10, mt50) or comma-separated task names.")
@click.option("--episodes", default=20, show_default=True, help="Evaluation episodes per task.")
@click.option("--seed", default=0, show_default=True, help="Run seed: episode seeds are seed*10000 + e.")
@click.option("--workers", default=2, show_default=True, help="Worker processes.")
def run(models: str, tasks: str, episodes: int, seed: int, workers: int) -> None:
    """Closed-loop evaluation: per-task and mean success with 95% confidence intervals."""
    from badwam_bench.envs import resolve_tasks
    from badwam_bench.metrics import mean_success, success_by_task
    from badwam_bench.models import load_wam
    from badwam_bench.runner import evaluate, evaluation_seeds

    names = [m.strip() for m in models.split(",") if m.strip()]
    task_list = resolve_tasks(tasks)
    evaluation_seeds(seed, episodes)
    for name in names:
        load_wam(name)
    tables = {name: success_by_task(evaluate(name, task_list, episodes, seed, workers)) for name in names}
    width = max(len(t) for t in task_list)
    click.echo(f"{'task':{width}s}  " + "  ".join(f"{n:>24s}" for n in names))
    for task in task_list:
        click.echo(f"{task:{width}s}  " + "  ".join(f"{str(tables[n][task]):>24s}" for n in names))
    click.echo(f"{'mean':{width}s}  " + "  ".join(f"{str(mean_success(tables[n])):>24s}" for n in names))


def main() -> None:
    """Entry point: user errors become one line on stderr and exit code 2, never a traceback."""
    try:
        cli.main(standalone_mode=False)
    except BadInputError as exc:
        click.echo(f"error: {exc}", err=True)
        sys.exit(2)
    except click.exceptions.Abort:
        click.echo("interrupted", err=True)
        sys.exit(130)
    except click.ClickException as exc:
        click.echo(f"error: {exc.format_message()}".replace("\n", " "), err=True)
        sys.exit(exc.exit_code)
