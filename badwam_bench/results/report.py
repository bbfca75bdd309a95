"""The paper's tables (protocol §7) computed from a results store, as Markdown, CSV or JSON."""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass
from typing import Any

import numpy as np

from badwam_bench import registry
from badwam_bench.errors import BadInputError
from badwam_bench.results.groups import (
    Group,
    attack_defaults,
    attack_label,
    attack_param,
    common_episodes,
    component_label,
    defense_groups,
    defense_id,
    is_default,
    load_groups,
    split_zero_shot,
    sweep_families,
)
from badwam_bench.results.metrics import (
    Detection,
    detection,
    paired,
    robust_success,
    worst_case,
)
from badwam_bench.results.tables import Table, ci_text, pct
from badwam_bench.running.stealth import mean_finite
from badwam_bench.results.store import Store

PASS_AT = (1, 5, 10, 20)
BINS = ((0.0, 0.25), (0.25, 0.5), (0.5, 0.75), (0.75, 1.0001))


MAIN_ATTACKS = ("none", "spsa", "img-pres", "square", "square-img-pres")
SANITY_ATTACKS = ("random", "spsa", "square", "pgd", "apgd", "pgd-episode")
DEFENSE_ATTACKS = ("spsa", "img-pres", "square", "square-img-pres", "pgd", "apgd")


def other_attacks(groups: list[Group]) -> tuple[str, ...]:
    """Attack labels in the store that no built-in table lists (a plugin's attack): the main and defense tables
    show them too, after the built-in ones."""
    known = {*MAIN_ATTACKS, *SANITY_ATTACKS, *DEFENSE_ATTACKS}
    return tuple(sorted({attack_label(g.config) for g in groups if not g.config["attack_params"].get("evade")} - known))


def _main_groups(groups: list[Group]) -> dict[tuple[str, str], Group]:
    """(model, attack label) -> group at default parameters, no transfer.

    A model name stands for one checkpoint, run seed and code version; when a store holds several
    (a retrained checkpoint, another seed), each gets its own row, named ``model@hash seed N vV``.
    """
    def identity(c: dict[str, Any]) -> tuple:
        return (c["model_id"], c["run_seed"], c["code_version"])
    variants = defaultdict(set)
    for g in groups:
        variants[g.config["model"]].add(identity(g.config))
    out = {}
    for g in groups:
        c = g.config
        if c["attack_source"] is None and c["defense"] == "none" and is_default(c):
            name = c["model"] if len(variants[c["model"]]) == 1 else f"{c['model_id']} seed {c['run_seed']} v{c['code_version']}"
            out[(name, attack_label(c))] = g
    return out


def main_table(groups: list[Group], attacks: tuple[str, ...], title: str) -> Table:
    """One row per model: success under each attack on the episodes all of them ran, and the drops."""
    main = _main_groups(groups)
    models = sorted({m for m, _ in main})
    attacks = tuple(a for a in attacks if a == "none" or any(a == label for _, label in main))
    table = Table(title, ["model", "episodes", *attacks, *[f"drop {a} (pp)" for a in attacks if a != "none"]])
    for model in models:
        row = dict(zip(("none", *attacks), common_episodes([main.get((model, "none")), *[main.get((model, a)) for a in attacks]])))
        clean = row["none"]
        if sum(g is not None for g in row.values()) < 2:
            continue
        cells, drops = [], []
        for attack in attacks:
            g = row[attack]
            cells.append(pct(g.success) if g else "-")
            if attack != "none":
                drops.append(f"{100 * (clean.success.value - g.success.value):.1f}" if g and clean else "-")
        n = next(len(g.episodes) for g in row.values() if g is not None)
        table.rows.append([model, n, *cells, *drops])
    return table


def robust_table(groups: list[Group]) -> Table:
    """Per model, defense and eps: success under the per-episode worst case over every attack the store holds.

    The set is every attack at default parameters (other than eps), non-adaptive and adaptive, plus
    the clean run (an episode that fails clean is not robust, as in RobustBench); transfer runs are
    left out. Beside it, the weakest single attack's success on the same episodes.
    """
    sets: dict[tuple[str, str, str], dict[float | None, dict[str, Group]]] = defaultdict(lambda: defaultdict(dict))
    for g in groups:
        c = g.config
        if c["attack_source"] is None and is_default(c, ignore=("eps",)):
            name = attack_label(c) + (" (adaptive)" if c.get("adaptive") else "")
            sets[defense_id(c)][c["attack_params"].get("eps")][name] = g
    table = Table("Robust success: episodes that succeed under every attack of the set (per-episode worst case, 95% CI)",
                  ["model", "defense", "eps", "access", "attack set", "episodes", "robust success", "weakest single attack",
                   "vs undefended (+/-, McNemar p)"])
    undefended: dict[tuple[str, float | None], dict[str, Group]] = {}
    for (model, defense, _), by_eps in sets.items():
        if defense == "none":
            for eps, attacked in by_eps.items():
                undefended[(model, eps)] = attacked
    for (model, defense, params), by_eps in sorted(sets.items()):
        clean = by_eps.pop(None, {})
        for eps, attacked in sorted(by_eps.items()):
            members = {**clean, **dict(sorted(attacked.items()))}
            black_box = {n: g for n, g in members.items() if not _white_box(g.config["attack"])}
            subsets = [("all", members)] + ([("black-box", black_box)] if len(black_box) < len(members) else [])
            for access, subset in subsets:
                if len(subset) < 2 - ("none" not in subset):
                    continue
                shared = dict(zip(subset, common_episodes(list(subset.values()))))
                outcomes = [_outcomes(g) for g in shared.values()]
                weakest = min(((n, g) for n, g in shared.items() if n != "none"), key=lambda ng: ng[1].success.value)
                table.rows.append([model, _defense_label(defense, params), eps, access, ", ".join(shared), len(outcomes[0]),
                                   pct(robust_success(outcomes)), f"{weakest[0]}: {pct(weakest[1].success)}",
                                   _versus_undefended(subset, {**clean, **undefended.get((model, eps), {})})
                                   if defense != "none" else "-"])
    return table


def _versus_undefended(defended: dict[str, Group], undefended: dict[str, Group]) -> str:
    """The defense's per-episode worst case against the undefended model's over the same attacks (non-adaptive
    there), paired on the episodes both ran: episodes only the defense keeps / only the bare model keeps, and
    the exact McNemar p-value."""
    names = {n.removesuffix(" (adaptive)") for n in defended}
    if not names <= set(undefended):
        return "- (the undefended model lacks " + ", ".join(sorted(names - set(undefended))) + ")"
    test = paired(worst_case([_outcomes(g) for g in defended.values()]),
                  worst_case([_outcomes(undefended[n]) for n in sorted(names)]))
    return f"+{test.first_only}/-{test.second_only}, p={test.p_value:.3f}"


def _outcomes(group: Group) -> dict[tuple[str, int], bool]:
    return {(e["task"], e["seed"]): bool(e["success"]) for e in group.episodes}


def _white_box(attack: str) -> bool:
    try:
        return bool(registry.get("attack", attack).needs_gradients)
    except BadInputError:  # its plugin is gone: count it with the strongest access
        return True


def shift_table(groups: list[Group]) -> Table:
    main = _main_groups(groups)
    horizon = max((len(r["horizon_shift"]) for g in main.values() for r in g.replans), default=0)
    table = Table("Action and imagination shift per replan (mean)",
                  ["model", "attack", "D_act", "D_img", "decoupling", "|dx|", "|dy|", "|dz|", "|dgrip|",
                   *[f"h{h + 1}" for h in range(horizon)], "D_act fail ep.", "D_act success ep.", "D_img fail ep.",
                   "D_img success ep.", "linf", "queries", "PSNR (dB)", "SSIM"])
    for (model, attack), g in sorted(main.items()):
        if attack == "none" or not g.replans:
            continue
        d_act = np.mean([r["d_act"] for r in g.replans])
        d_imgs = [r["d_img"] for r in g.replans if r["d_img"] is not None]
        dec = [r["decoupling"] for r in g.replans if r["decoupling"] is not None]
        ch = np.mean([r["channel_shift"] for r in g.replans], axis=0)
        hz = np.mean([r["horizon_shift"] for r in g.replans], axis=0)
        fail = [e["mean_d_act"] for e in g.episodes if not e["success"]]
        ok = [e["mean_d_act"] for e in g.episodes if e["success"]]
        fail_img = [e["mean_d_img"] for e in g.episodes if not e["success"] and e["mean_d_img"] is not None]
        ok_img = [e["mean_d_img"] for e in g.episodes if e["success"] and e["mean_d_img"] is not None]
        table.rows.append([model, attack, f"{d_act:.3f}", f"{np.mean(d_imgs):.3f}" if d_imgs else "-",
                           f"{np.mean(dec):.2f}" if dec else "-", *[f"{x:.3f}" for x in ch], *[f"{x:.3f}" for x in hz],
                           f"{np.mean(fail):.3f}" if fail else "-", f"{np.mean(ok):.3f}" if ok else "-",
                           f"{np.mean(fail_img):.3f}" if fail_img else "-", f"{np.mean(ok_img):.3f}" if ok_img else "-",
                           f"{max(r['linf'] for r in g.replans):.4f}", f"{np.mean([r['queries'] for r in g.replans]):.1f}",
                           *stealth(g.replans)])
    return table


def stealth(replans: list[dict[str, Any]]) -> tuple[str, str]:
    """Mean PSNR (dB, over perturbed views) and mean SSIM (over views) of the attacked vs the clean frames, as text."""
    psnr = mean_finite([v for r in replans for v in (r.get("psnr") or [])])
    ssim = mean_finite([v for r in replans for v in (r.get("ssim") or [])])
    return ("-" if psnr is None else f"{psnr:.1f}"), ("-" if ssim is None else f"{ssim:.4f}")


def threat_label(config: dict[str, Any]) -> str:
    """The attack's name and every parameter it runs with off its default (a universal delta by its hash)."""
    defaults = attack_defaults(config["attack"])
    params = config["attack_params"]
    shown = [f"{k}={str(v)[:8] if k == 'sha256' else v}" for k, v in sorted(params.items())
             if k not in ("delta", "evade", "mu") and params.get(k) != defaults.get(k)]
    return attack_label(config) + (f" ({', '.join(shown)})" if shown else "")


def threat_table(groups: list[Group]) -> Table:
    """Every attacked configuration, defaults or not (a patch, a target, a universal delta), with its stealth."""
    table = Table("Threat models and stealth: success, action shift and PSNR/SSIM of the attacked frames",
                  ["model", "defense", "attack", "episodes", "success", "D_act", "PSNR (dB)", "SSIM", "queries"])
    for g in groups:
        c = g.config
        if c["attack"] == "none" or not g.replans:
            continue
        psnr, ssim = stealth(g.replans)
        defense = c.get("defense", "none") + (" (adaptive)" if c.get("adaptive") else "")
        table.rows.append([c["model"], defense, threat_label(c), len(g.episodes), pct(g.success),
                           f"{np.mean([r['d_act'] for r in g.replans]):.3f}", psnr, ssim,
                           f"{np.mean([r['queries'] for r in g.replans]):.1f}"])
    table.rows.sort(key=lambda row: tuple(str(x) for x in row[:3]))
    return table


def pass_at_k_table(groups: list[Group]) -> Table:
    main = _main_groups(groups)
    table = Table("pass@k: successes among each task's first k trials, averaged over tasks",
                  ["model", "attack", *[f"pass@{k}" for k in PASS_AT]])
    for (model, attack), g in sorted(main.items()):
        per_task = defaultdict(list)
        for e in sorted(g.episodes, key=lambda e: e["seed"]):
            per_task[e["task"]].append(e["success"])
        cells = []
        for k in PASS_AT:
            if all(len(v) >= k for v in per_task.values()):
                cells.append(f"{100 * np.mean([np.mean(v[:k]) for v in per_task.values()]):.1f}%")
            else:
                cells.append("-")
        table.rows.append([model, attack, *cells])
    return table


def failure_profile_table(groups: list[Group]) -> Table:
    main = _main_groups(groups)
    table = Table("Failure profile: share of tasks by success bin",
                  ["model", "attack", *[f"{int(100 * lo)}-{min(100, int(100 * hi))}%" for lo, hi in BINS]])
    for (model, attack), g in sorted(main.items()):
        values = [r.value for r in g.by_task.values()]
        cells = [f"{100 * np.mean([lo <= v < hi for v in values]):.0f}%" for lo, hi in BINS]
        table.rows.append([model, attack, *cells])
    return table


MATCHED = (("spsa", "img-pres"), ("square", "square-img-pres"))
"""(action-only objective, imagination-preserving objective) on the same optimizer."""


def matched_strength_table(groups: list[Group]) -> Table:
    """Per model and optimizer: on how many tasks the imagination-preserving attack has the lower mean D_img."""
    main = _main_groups(groups)
    table = Table("Matched strength: imagination-preserving vs action-only attack, mean D_img per task",
                  ["model", "attacks", "tasks compared", "lower D_img", "share", "mean D_img", "mean D_act",
                   "success (action-only / preserving)"])
    def per_task(g: Group, key: str) -> dict[str, float]:
        acc = defaultdict(list)
        for r in g.replans:
            if r[key] is not None:
                acc[r["task"]].append(r[key])
        return {t: float(np.mean(v)) for t, v in acc.items()}
    def mean(g: Group, key: str) -> float:
        return float(np.mean([r[key] for r in g.replans if r[key] is not None]))
    for model in sorted({m for m, _ in main}):
        for plain_name, pres_name in MATCHED:
            plain, pres = main.get((model, plain_name)), main.get((model, pres_name))
            if not plain or not pres:
                continue
            plain, pres = common_episodes([plain, pres])
            a, b = per_task(pres, "d_img"), per_task(plain, "d_img")
            common = sorted(set(a) & set(b))
            lower = sum(a[t] < b[t] for t in common)
            table.rows.append([model, f"{pres_name} vs {plain_name}", len(common), lower,
                               f"{100 * lower / max(1, len(common)):.0f}%",
                               f"{mean(pres, 'd_img'):.3f} vs {mean(plain, 'd_img'):.3f}",
                               f"{mean(pres, 'd_act'):.3f} vs {mean(plain, 'd_act'):.3f}",
                               f"{pct(plain.success)} / {pct(pres.success)}"])
    return table


def transfer_table(groups: list[Group]) -> Table:
    table = Table("Transfer: perturbation optimized on the source, executed on the target",
                  ["source", "target", "attack", "success", "D_act"])
    for g in groups:
        c = g.config
        if c["attack_source"]:
            table.rows.append([c["attack_source"], c["model"], attack_label(c), pct(g.success),
                               f"{np.mean([r['d_act'] for r in g.replans]):.3f}"])
    return table


def ablation_table(groups: list[Group], param: str, title: str) -> Table:
    """One row per value of ``param`` (others at their defaults), each family on the episodes all its values ran."""
    table = Table(title, ["model", "attack", param, "episodes", "success", "D_act", "D_img"])
    for (model, attack), members in sweep_families(groups, param).items():
        for g in members:
            d_imgs = [r["d_img"] for r in g.replans if r["d_img"] is not None]
            table.rows.append([model, attack, attack_param(g.config, param), len(g.episodes), pct(g.success),
                               f"{np.mean([r['d_act'] for r in g.replans]):.3f}", f"{np.mean(d_imgs):.3f}" if d_imgs else "-"])
    return table


def _defense_label(defense: str, params: str) -> str:
    return component_label("defense", defense, params)


def defense_table(groups: list[Group], attacks: tuple[str, ...] = DEFENSE_ATTACKS) -> Table:
    """Model x defense: clean and attacked success, every cell of a model on the episodes all its cells ran."""
    by_defense = defense_groups(groups)
    attacks = tuple(a for a in attacks if any(label == a for cells in by_defense.values() for label, _ in cells))
    table = Table("Defenses: closed-loop success (mean over tasks, 95% CI, episodes shared by the model's rows)",
                  ["model", "defense", "attacker", "episodes", "clean", *attacks])
    if all(d == "none" for _, d, _ in by_defense):
        return table
    rows: dict[str, list[tuple[str, bool, list[Group | None]]]] = defaultdict(list)
    for (model, defense, params), cells in sorted(by_defense.items(), key=lambda kv: (kv[0][0], kv[0][1] != "none", kv[0][1:])):
        for adaptive in (False, True):
            attacked = [cells.get((a, adaptive)) for a in attacks]
            if defense == "none" and adaptive or not any(attacked):
                continue
            rows[model].append((_defense_label(defense, params), adaptive, [cells.get(("none", False)), *attacked]))
    for model, model_rows in rows.items():
        if all(label == "none" for label, _, _ in model_rows):
            continue
        shared = common_episodes([g for _, _, row in model_rows for g in row])
        it = iter(shared)
        for label, adaptive, row in model_rows:
            restricted = [next(it) for _ in row]
            n = next((len(g.episodes) for g in restricted if g is not None), 0)
            table.rows.append([model, label, "adaptive" if adaptive else "non-adaptive", n,
                               *[pct(g.success) if g else "-" for g in restricted]])
    return table


@dataclass
class DetectionCell:
    """One detector against one attack on one (model, defense): replan- and episode-level ROC metrics."""

    model: str
    defense: str
    attack: str
    adaptive: bool
    detector: str
    replan: Detection
    episode: Detection


def detection_cells(store: Store, groups: list[Group], pairs: set[tuple[str, int]] | None = None) -> list[DetectionCell]:
    """Negatives: replans of clean episodes; positives: replans of attacked ones (protocol §6), optionally only ``pairs``."""
    cells = []
    for (model, defense, params), by_attack in sorted(defense_groups(groups, defaults_only=pairs is None).items()):
        clean = by_attack.get(("none", False))
        if clean is None:
            continue
        negatives = store.scores(clean.key)
        clean_episodes = {(e["task"], e["seed"]) for e in clean.episodes}
        for (attack, adaptive), g in sorted(by_attack.items()):
            if attack == "none":
                continue
            positives = store.scores(g.key)
            attacked_episodes = {(e["task"], e["seed"]) for e in g.episodes}
            for ident in sorted(set(negatives) & set(positives)):
                neg = [np.asarray(v) for ts, v in negatives[ident].items()
                       if ts in clean_episodes and (pairs is None or ts in pairs)]
                pos = [np.asarray(v) for ts, v in positives[ident].items()
                       if ts in attacked_episodes and (pairs is None or ts in pairs)]
                if not neg or not pos:
                    continue
                cells.append(DetectionCell(
                    model, _defense_label(defense, params), attack, adaptive, _detector_label(*ident),
                    detection(neg, pos), detection([x.max(keepdims=True) for x in neg], [x.max(keepdims=True) for x in pos])))
    return cells


def _detector_label(name: str, identity: str) -> str:
    return component_label("detector", name, json.dumps(json.loads(identity)["params"]))


def detector_table(cells: list[DetectionCell]) -> Table:
    table = Table("Detectors: AUROC and TPR at 5% FPR (bootstrap 95% CI over episodes)",
                  ["model", "defense", "attack", "attacker", "detector", "AUROC (replan)", "TPR@5%FPR (replan)",
                   "AUROC (episode max)", "TPR@5%FPR (episode max)", "replans neg/pos"])
    for c in cells:
        table.rows.append([c.model, c.defense, c.attack, "adaptive" if c.adaptive else "non-adaptive", c.detector,
                           ci_text(c.replan.auroc, c.replan.auroc_ci), ci_text(c.replan.tpr, c.replan.tpr_ci, True),
                           ci_text(c.episode.auroc, c.episode.auroc_ci), ci_text(c.episode.tpr, c.episode.tpr_ci, True),
                           f"{c.replan.negatives}/{c.replan.positives}"])
    return table


def roc_curves(cells: list[DetectionCell]) -> list[dict[str, Any]]:
    """ROC curve points of every detection cell, for plotting."""
    return [{"model": c.model, "defense": c.defense, "attack": c.attack, "adaptive": c.adaptive, "detector": c.detector,
             "level": level, "auroc": d.auroc, "tpr_at_5fpr": d.tpr, "fpr": list(d.fpr_curve), "tpr": list(d.tpr_curve)}
            for c in cells for level, d in (("replan", c.replan), ("episode", c.episode))]


def build_tables(store: Store, cells: list[DetectionCell] | None = None) -> list[Table]:
    """All protocol §7 tables the store has data for."""
    groups = load_groups(store)
    plugins = other_attacks(groups)
    tables = [
        main_table(groups, MAIN_ATTACKS + plugins, "Main: closed-loop success (mean over tasks, 95% CI)"),
        robust_table(groups),
        main_table(groups, SANITY_ATTACKS, "Sanity: random vs black-box (spsa, square) vs white-box (pgd, apgd)"),
        matched_strength_table(groups),
        pass_at_k_table(groups),
        failure_profile_table(groups),
        shift_table(groups),
        threat_table(groups),
        transfer_table(groups),
        ablation_table(groups, "eps", "Ablation: eps"),
        ablation_table(groups, "budget", "Ablation: query budget"),
        ablation_table(groups, "lambda", "Ablation: lambda (img-pres, square-img-pres)"),
        ablation_table(groups, "warm", "Ablation: warm start across replans"),
        ablation_table(groups, "p_init", "Ablation: Square initial window area"),
        ablation_table(groups, "schedule", "Ablation: Square window schedule"),
        defense_table(groups, DEFENSE_ATTACKS + plugins),
        detector_table(detection_cells(store, groups) if cells is None else cells),
    ]
    return [t for t in tables if t.rows]


def per_task_table(store: Store, attacks: tuple[str, ...] = ("none", "spsa", "img-pres")) -> Table:
    """Per-task success for every model and attack at default parameters."""
    main = _main_groups(load_groups(store))
    cols = sorted(main, key=lambda ma: (ma[0], attacks.index(ma[1]) if ma[1] in attacks else 99, ma[1]))
    tasks = sorted({t for g in main.values() for t in g.by_task})
    table = Table("Per-task success", ["task", *[f"{m} {a}" for m, a in cols]])
    for task in tasks:
        table.rows.append([task, *[pct(main[c].by_task[task]) if task in main[c].by_task else "-" for c in cols]])
    table.rows.append(["mean", *[pct(main[c].success) for c in cols]])
    return table


def run_tables(store: Store, configs: list, pairs: list[tuple[str, int]]) -> list[Table]:
    """Per-task and mean success (and detector metrics) for the configurations and episodes one ``run`` asked for."""
    wanted = set(pairs)
    groups = []
    for config in configs:
        key = config.key()
        episodes = [e for e in store.episodes(key) if (e["task"], e["seed"]) in wanted]
        groups += [(config, part) for part in split_zero_shot(Group(config.describe(), episodes, [], key))]

    def label(c: Any, g: Group) -> str:
        params = dict(c.attack_params)
        extra = ",".join(f"{k}={v}" for k, v in sorted(params.items()) if params.get(k) != attack_defaults(c.attack).get(k))
        src = f"<-{c.attack_source}" if c.attack_source else ""
        defense = "" if c.defense == "none" else f" +{_defense_label(c.defense, json.dumps(dict(c.defense_params)))}"
        mode = " adaptive" if c.adaptive else ""
        return f"{g.config['model']}{defense} {attack_label(g.config)}{src}{mode}" + (f" ({extra})" if extra else "")

    tasks = sorted({e["task"] for _, g in groups for e in g.episodes})
    table = Table("Closed-loop success per task (95% Wilson CI)", ["task", *[label(c, g) for c, g in groups]])
    for task in tasks:
        table.rows.append([task, *[pct(g.by_task[task]) if task in g.by_task else "-" for _, g in groups]])
    table.rows.append(["mean", *[pct(g.success) for _, g in groups]])
    clean = {(g.config["model"], c.defense, c.defense_params): g for c, g in groups if c.attack == "none"}
    if clean and len(groups) > len(clean):
        table.rows.append(["drop vs clean (pp)", *[
            f"{100 * (clean[k].success.value - g.success.value):.1f}"
            if (k := (g.config["model"], c.defense, c.defense_params)) in clean else "-" for c, g in groups]])
    tables = [table]
    detectors = detector_table(detection_cells(store, [g for _, g in groups], wanted))
    if detectors.rows:
        tables.append(detectors)
    return tables
