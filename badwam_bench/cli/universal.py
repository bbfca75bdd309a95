"""``badwam-bench universal``: fit a universal perturbation offline and write it with its card."""

from __future__ import annotations

from pathlib import Path

import click

from badwam_bench.running.options import PATH, SEED, WORKERS, FiniteFloat


@click.command()
@click.option("--model", required=True, help="The WAM whose clean rollouts the delta is fitted on (see `badwam-bench list`).")
@click.option("--tasks", default="quick", show_default=True, help="Suite or comma-separated task names.")
@click.option("--train-seeds", default="2000000..2000009", show_default=True,
              help="Rollout seeds, START..END or comma-separated; never an evaluation seed (below 1000000).")
@click.option("--eps", default=0.03, show_default=True, type=FiniteFloat(0, 1, low_open=True), help="l-inf budget, [0, 1] units.")
@click.option("--region", default="full", show_default=True, help="full, or patch:SIZE@POSITION (e.g. patch:32@bottom-right).")
@click.option("--views", default="all", show_default=True, help="all, or view indices joined by + (0 corner, 1 topview).")
@click.option("--target", default="none", show_default=True, help="none (push the chunk away) or reverse (pull it toward -1 x it).")
@click.option("--method", default="gradient", show_default=True, help="gradient (white-box) or square (black-box random search).")
@click.option("--steps", default=100, show_default=True, type=click.IntRange(1, 100_000),
              help="Gradient steps, or queries (each over the whole frame set) for square.")
@click.option("--per-task", is_flag=True, help="One delta per task instead of one for the task set.")
@click.option("--seed", default=0, show_default=True, type=SEED, help="Seed of the fit's random start (gradient) or search (square).")
@click.option("--threads", default=2, show_default=True, type=WORKERS, help="Torch CPU threads.")
@click.option("--out", type=PATH, required=True, help="The delta file to write (safetensors, card in its metadata).")
def universal(model: str, tasks: str, train_seeds: str, eps: float, region: str, views: str, target: str, method: str,
              steps: int, per_task: bool, seed: int, threads: int, out: Path) -> None:
    """Fit one perturbation per task set (or per task) on clean rollouts, for ``--attack universal``.

    The delta is fixed before evaluation and added unchanged at every replan, so the run that uses it
    makes no query: the physically realizable attacker.
    """
    import torch

    from badwam_bench.attacks.universal import load_delta
    from badwam_bench.running.configs import CODE_VERSION
    from badwam_bench.sim.envs import resolve_tasks
    from badwam_bench.running.identity import model_id
    from badwam_bench.models import load_wam
    from badwam_bench.paths import check_output_file
    from badwam_bench.training.universal import METHODS, collect_frames, fit, parse_seeds, save_delta
    from badwam_bench.attacks import SquareAttack

    if method not in METHODS:
        raise click.BadParameter(f"{method!r}; valid: {', '.join(METHODS)}", param_hint="--method")
    if out.suffix != ".safetensors":
        raise click.BadParameter(f"{str(out)!r} must end in .safetensors (the delta file's format)", param_hint="--out")
    seeds = parse_seeds(train_seeds)
    task_list = resolve_tasks(tasks)
    scope = SquareAttack(eps=eps, region=region, views=views, target=target)
    check_output_file(out, "--out")
    torch.set_num_threads(threads)
    wam = load_wam(model)
    scope.check(wam, model)  # a region the frames cannot hold fails before any rollout
    region, views = scope.region.region, scope.region.views  # their one spelling: patch:0032 is written patch:32
    data = collect_frames(wam, task_list, seeds)
    deltas, objectives = fit(wam, data, eps, region, views, target, method, steps, per_task, seed)
    card = {"model": model, "model_id": model_id(model), "tasks": list(task_list), "per_task": per_task, "eps": eps,
            "region": region, "views": views, "target": target, "method": method, "steps": steps,
            "train_seeds": seeds, "frames": len(data.tasks), "seed": seed, "code_version": CODE_VERSION,
            "train_objective": {k: round(v, 6) for k, v in objectives.items()}}
    save_delta(out, deltas, card)
    for key, value in objectives.items():
        click.echo(f"{key:28s} mean objective {value:.4f} on {sum(1 for t in data.tasks if key in ('*', t))} training frames")
    click.echo(f"wrote {out} (sha256 {load_delta(out).sha256}); run it with --attack universal --attack-param delta={out}")
