"""``badwam-bench train-purifier``: train the purifier defense's weights over the demo cache."""

from __future__ import annotations

from pathlib import Path

import click

from badwam_bench.running.options import PATH, POSITIVE, SEED, WORKERS, FiniteFloat


@click.command(name="train-purifier")
@click.option("--models", default="joint,idm", show_default=True, help="The frozen WAMs it is trained through.")
@click.option("--tasks", default="mt10", show_default=True, help="Suite or comma-separated task names (their demos).")
@click.option("--epochs", default=5, show_default=True, type=click.IntRange(1, 10_000))
@click.option("--batch-size", default=128, show_default=True, type=click.IntRange(1, 65536))
@click.option("--lr", default=1e-3, show_default=True, type=POSITIVE, help="Peak learning rate of the one-cycle schedule.")
@click.option("--recipe", default="fgsm-rs", show_default=True, help="fgsm-rs or pgd: the inner attack on the action loss.")
@click.option("--train-eps", default=0.03, show_default=True, type=FiniteFloat(0, 0.5, low_open=True),
              help="l-inf radius of the inner attack, [0, 1] units.")
@click.option("--attack-steps", default=None, type=click.IntRange(1, 100), help="pgd only: K inner steps [default: 3].")
@click.option("--fidelity", default=1.0, show_default=True, type=FiniteFloat(0), help="Weight of the clean-fidelity MSE.")
@click.option("--width", default=16, show_default=True, type=click.IntRange(1, 256), help="Channels per convolution.")
@click.option("--depth", default=1, show_default=True, type=click.IntRange(1, 32), help="Hidden convolutions.")
@click.option("--seed", default=0, show_default=True, type=SEED)
@click.option("--threads", default=2, show_default=True, type=WORKERS, help="Torch CPU threads.")
@click.option("--cache", type=PATH, default=None, help="Demo cache folder [default: $BADWAM_CACHE or ~/.cache/badwam-bench].")
@click.option("--out", type=PATH, required=True, help="The weights file (.safetensors); its card is written beside it.")
@click.option("--resume", is_flag=True, help="Continue the stopped run that writes --out from its last finished epoch.")
def train_purifier_command(models: str, tasks: str, epochs: int, batch_size: int, lr: float, recipe: str,
                           train_eps: float, attack_steps: int | None, fidelity: float, width: int, depth: int, seed: int,
                           threads: int, cache: Path | None, out: Path, resume: bool) -> None:
    """Train the purifier adversarially through frozen WAMs; every epoch is checkpointed and --resume continues it."""
    from badwam_bench.running import options
    from badwam_bench.training.adversarial import Recipe
    from badwam_bench.sim.envs import resolve_tasks
    from badwam_bench.errors import BadInputError, choose
    from badwam_bench.purifier import PurifierConfig
    from badwam_bench.training.purifier import RECIPES, train_purifier
    from badwam_bench.training.state import check_outputs

    choose("purifier recipe", recipe, RECIPES)
    if attack_steps is not None and recipe != "pgd":
        raise BadInputError(f"--attack-steps is pgd's number of inner steps; --recipe {recipe} takes one step")
    if out.suffix != ".safetensors":
        raise BadInputError(f"--out must end in .safetensors, got {out}")
    check_outputs(out, "--out")
    names = tuple(options.names(models, "model"))
    card = train_purifier(out, names, resolve_tasks(tasks), epochs, batch_size, lr,
                          Recipe(recipe, train_eps, attack_steps or 3), fidelity, PurifierConfig(width, depth), seed, cache,
                          threads, resume)
    click.echo(f"wrote {out} ({card['parameters']} parameters, kept epoch {card['kept_epoch']}/{epochs}, "
               f"{card['training_seconds']:.0f} s)")
