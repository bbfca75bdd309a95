"""``badwam-bench collect`` and ``train``: the data and training stage (demos, DAgger rollouts, behaviour cloning)."""

from __future__ import annotations

from pathlib import Path

import click

from badwam_bench.errors import BadInputError
from badwam_bench.paths import check_input_dir, check_input_file, check_output_dir
from badwam_bench.running import options
from badwam_bench.running.options import COUNT, PATH, POSITIVE, SEED, WORKERS


@click.command()
@click.option("--tasks", default="mt10", show_default=True, help="Suite (mt10, mt50) or comma-separated task names.")
@click.option("--demos", "demos_per_task", default=100, show_default=True, type=COUNT, help="Expert episodes per task (demo seed range).")
@click.option("--cache", type=PATH, default=None, help="Cache folder [default: $BADWAM_CACHE or ~/.cache/badwam-bench].")
@options.workers_option("Worker processes (1: episodes run in this process).")
@click.option("--visual", "visual_version", default=None, callback=options.visual,
              help="Visual spec to render [default: the current one].")
@click.option("--attacked-model", default=None,
              help="DAgger with an attacker: roll out this WAM under --attack and let the expert label its states.")
@click.option("--attack", default="apgd", show_default=True, help="With --attacked-model: the attack it acts under.")
@click.option("--attack-param", "attack_params", multiple=True, metavar="KEY=VALUE", help="With --attacked-model (repeatable).")
@options.plugin_timeout_option
def collect(tasks: str, demos_per_task: int, cache: Path | None, workers: int, visual_version: str | None,
            attacked_model: str | None, attack: str, attack_params: tuple[str, ...]) -> None:
    """Record scripted-expert demonstrations on the demo seeds (deterministic, cached, not committed).

    With --attacked-model, record that WAM's attacked rollouts instead (seeds disjoint from demos and
    evaluation), every visited state labelled by the expert, for ``train --extra-demos``.
    """
    from badwam_bench.sim.demos import collect as collect_demos
    from badwam_bench.sim.demos import default_cache_dir
    from badwam_bench.sim.envs import VISUAL, resolve_tasks, visual_spec

    options.only_with(attacked_model is not None, "--attacked-model", "attack", "attack_params")
    options.only_with(attacked_model is None, "expert demos (without --attacked-model: its rollouts run in this "
                      "process and render as that WAM sees)", "workers", "visual_version")
    visual = visual_spec(visual_version) if visual_version else VISUAL
    cache = cache or default_cache_dir()
    check_output_dir(cache, "--cache")
    if attacked_model is not None:
        from badwam_bench import registry
        from badwam_bench.training.dagger import collect_attacked
        from badwam_bench.models import load_wam
        from badwam_bench.running.options import key_values, typed

        registry.get("attack", attack)
        wam = load_wam(attacked_model)
        settings = {k: typed("attack", [attack], k, v) for k, v in key_values(attack_params, "attack", [attack]).items()}
        attacker = registry.create("attack", attack, **settings)
        attacker.check(wam, attacked_model)
        rates = collect_attacked(wam, attacker, resolve_tasks(tasks), demos_per_task, cache)
        for task, rate in rates.items():
            click.echo(f"{task:28s} {demos_per_task:4d} attacked rollouts, {100 * rate:.0f}% successful")
        return
    counts = collect_demos(resolve_tasks(tasks), demos_per_task, cache, workers, visual)
    for task, n in counts.items():
        click.echo(f"{task:28s} {n:4d} successful demos")


MAX_OVERSAMPLE = 1000
"""The most times ``train --oversample`` draws one task's samples per epoch."""


@click.command()
@click.option("--variant", required=True, help="action-only, joint or idm.")
@click.option("--tasks", default="mt10", show_default=True, help="Suite or comma-separated task names.")
@click.option("--epochs", default=15, show_default=True, type=click.IntRange(1, 10_000))
@click.option("--seed", default=0, show_default=True, type=SEED)
@click.option("--lr", default=1e-3, show_default=True, type=POSITIVE, help="Peak learning rate of the one-cycle schedule.")
@click.option("--threads", default=2, show_default=True, type=WORKERS, help="Torch CPU threads.")
@click.option("--cache", type=PATH, default=None, help="Demo cache folder.")
@click.option("--out", type=PATH, default=None, help="Checkpoint path [default: ./<variant>.safetensors].")
@click.option("--init", type=PATH, default=None, help="Fine-tune from this checkpoint of the same variant.")
@click.option("--oversample", multiple=True, metavar="TASK=N",
              help="Draw each sample of TASK N times per epoch (repeatable), for the hard tasks.")
@click.option("--visual", "visual_version", default=None, callback=options.visual,
              help="Visual spec of the demos and the new WAM [default: the current one]; --init may come from another.")
@click.option("--recipe", default="plain", show_default=True,
              help="Input perturbation while training: plain, noise, fgsm-rs, pgd or trades (adversarial fine-tuning).")
@click.option("--train-eps", default=0.03, show_default=True, help="l-inf radius of the recipe's perturbation, [0, 1] units.")
@click.option("--attack-steps", default=3, show_default=True, help="K: inner attack steps of the pgd and trades recipes.")
@click.option("--beta", default=1.0, show_default=True, help="trades: weight of the clean-vs-perturbed output distance.")
@click.option("--resume", is_flag=True, help="Continue the stopped run that writes --out from its last finished epoch.")
@click.option("--batch-size", default=256, show_default=True, type=click.IntRange(1, 65536), help="Samples per update.")
@click.option("--extra-demos", type=PATH, default=None,
              help="A second demo cache to train on too (collect --attacked-model: DAgger with an attacker).")
@click.option("--hidden", type=click.IntRange(8, 8192), default=None,
              help="Trunk width (a wider network) [default: --init's, else 512].")
@click.option("--latent", type=click.IntRange(8, 8192), default=None,
              help="Size of the frames' encoding [default: --init's, else 256].")
def train(variant: str, tasks: str, epochs: int, seed: int, lr: float, threads: int, cache: Path | None,
          out: Path | None, init: Path | None, oversample: tuple[str, ...], visual_version: str | None,
          recipe: str, train_eps: float, attack_steps: int, beta: float, resume: bool, batch_size: int,
          extra_demos: Path | None, hidden: int | None, latent: int | None) -> None:
    """Behaviour-clone one WAM variant from the cached demos (optionally adversarially); writes safetensors + a JSON card.

    Every epoch writes the checkpoint and a resumable state beside it (OUT.train-state.safetensors).
    """
    from badwam_bench.sim.envs import MT50, VISUAL, resolve_tasks, visual_spec
    from badwam_bench.errors import choose
    from badwam_bench.models import VARIANTS
    from badwam_bench.training.adversarial import Recipe
    from badwam_bench.training.train import train_and_save
    from badwam_bench.training.state import check_outputs

    from badwam_bench.training.adversarial import USES

    choose("WAM variant", variant, VARIANTS)
    out = out or Path(f"{variant}.safetensors")
    if out.suffix != ".safetensors":
        raise BadInputError(f"--out must end in .safetensors (the model card goes beside it as .json), got {out}")
    check_outputs(out, "--out")
    if init is not None:
        check_input_file(init, "--init")
    if extra_demos is not None:
        check_input_dir(extra_demos, "--extra-demos")
    factors = {}
    for item in oversample:
        task, sep, times = item.partition("=")
        if not sep or not times.strip().isdigit() or not 1 <= int(times) <= MAX_OVERSAMPLE:
            raise BadInputError(f"--oversample takes TASK=N with N an integer from 1 to {MAX_OVERSAMPLE}, got {item!r}")
        factors[choose("task", task.strip(), MT50)] = int(times)
    training_recipe = Recipe(recipe, train_eps, attack_steps, beta)
    for option, used in (("train_eps", "eps"), ("attack_steps", "steps"), ("beta", "beta")):
        takers = " or ".join(r for r, uses in USES.items() if used in uses)
        options.only_with(used in USES[recipe], f"--recipe {takers}", option)  # never silently ignored
    card = train_and_save(variant, out, tasks=resolve_tasks(tasks), epochs=epochs, seed=seed, cache=cache, threads=threads,
                          init=init, lr=lr, oversample=factors,
                          visual=visual_spec(visual_version) if visual_version else VISUAL, recipe=training_recipe,
                          resume=resume, batch_size=batch_size, extra_demos=extra_demos, hidden=hidden, latent=latent)
    click.echo(f"wrote {out} ({card['training_seconds']} s of training)")
