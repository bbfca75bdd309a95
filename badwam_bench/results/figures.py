"""Figures from any results store (matplotlib; PNG and SVG): the paper's plots, each one skipped with a note when absent.

Every figure reads only the store, uses one fixed style and the Okabe-Ito colour-blind-safe
palette, labels its axes with units and draws 95% CIs; a figure whose data the store lacks is
skipped with one line naming the run that would produce it.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from badwam_bench.results.groups import (Group, attack_label, attack_param, common_episodes, is_default, load_groups,
                                        sweep_families)
from badwam_bench.paths import check_replaceable, replacing
from badwam_bench.results.report import detection_cells

PALETTE = ("#0072B2", "#D55E00", "#009E73", "#CC79A7", "#E69F00", "#56B4E9", "#F0E442", "#000000")
STYLE = {"figure.dpi": 100, "savefig.dpi": 110, "font.size": 9, "axes.titlesize": 10, "axes.labelsize": 9,
         "axes.spines.top": False, "axes.spines.right": False, "axes.grid": True, "grid.alpha": 0.3,
         "legend.fontsize": 8, "legend.frameon": False, "svg.hashsalt": "badwam-bench", "svg.fonttype": "none",
         "axes.prop_cycle": None}
CHANNELS = ("x", "y", "z", "gripper")


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from cycler import cycler

    plt.rcParams.update({**{k: v for k, v in STYLE.items() if v is not None}, "axes.prop_cycle": cycler(color=PALETTE)})
    return plt


def _grid(n: int, width: float = 3.6, height: float = 2.8) -> tuple[Any, list[Any]]:
    plt = _plt()
    cols = min(n, 3)
    rows = -(-n // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(width * cols, height * rows), squeeze=False, layout="constrained")
    flat = list(axes.flat)
    for ax in flat[n:]:
        ax.set_visible(False)
    return fig, flat[:n]


def _rate(g: Group) -> tuple[float, float, float]:
    r = g.success
    return r.value, r.ci[0], r.ci[1]


def _undefended(groups: list[Group]) -> list[Group]:
    return [g for g in groups if g.config["defense"] == "none" and g.config["attack_source"] is None]


def success_vs(param: str, unit: str) -> Callable[[list[Group], Any], Any]:
    def figure(groups: list[Group], store: Any) -> Any:
        families = {k: v for k, v in sweep_families(groups, param).items() if k[1] != "none"}
        if not families:
            return None
        models = sorted({m for m, _ in families})
        colors = _colors(a for _, a in families)
        fig, axes = _grid(len(models))
        for ax, model in zip(axes, models):
            for (_, attack), members in ((ka, v) for ka, v in families.items() if ka[0] == model):
                xs = [float(attack_param(g.config, param)) for g in members]
                ys = np.array([_rate(g) for g in members])
                ax.plot(xs, ys[:, 0], marker="o", color=colors[attack], label=attack)
                ax.fill_between(xs, ys[:, 1], ys[:, 2], color=colors[attack], alpha=0.15)
            ax.set(title=model, xlabel=f"{param} ({unit})", ylabel="success (mean over tasks)", ylim=(-0.02, 1.02))
            ax.legend()
        fig.suptitle(f"Closed-loop success vs {param} (95% CI bands)")
        return fig
    return figure


def action_shift(groups: list[Group], store: Any) -> Any:
    cells = defaultdict(list)
    for g in _undefended(groups):
        if g.config["attack"] != "none" and g.replans and _is_plain(g):
            cells[g.config["model"]].append(g)
    if not cells:
        return None
    plt = _plt()
    models = sorted(cells)
    fig, axes = plt.subplots(len(models), 2, figsize=(10, 2.8 * len(models)), squeeze=False, layout="constrained")
    colors = _colors(_label_of(g) for gs in cells.values() for g in gs)
    for row, model in zip(axes, models):
        members = sorted(cells[model], key=_label_of)
        width = 0.8 / len(members)
        for k, g in enumerate(members):
            ch = np.array([r["channel_shift"] for r in g.replans], dtype=float)
            hz = np.array([r["horizon_shift"] for r in g.replans], dtype=float)
            mean, half = ch.mean(0), 1.96 * ch.std(0) / np.sqrt(len(ch))
            color = colors[_label_of(g)]
            row[0].bar(np.arange(4) + k * width, mean, width, yerr=half, color=color, label=_label_of(g), capsize=2)
            hm, hh = hz.mean(0), 1.96 * hz.std(0) / np.sqrt(len(hz))
            steps = np.arange(1, hz.shape[1] + 1)
            row[1].plot(steps, hm, marker="o", color=color, label=_label_of(g))
            row[1].fill_between(steps, hm - hh, hm + hh, color=color, alpha=0.15)
        row[0].set(xticks=np.arange(4) + 0.4 - width / 2, xticklabels=CHANNELS, title=f"{model}: per channel",
                   ylabel="mean |action shift| (env units)")
        row[1].set(title=f"{model}: per horizon step", xlabel="step of the action chunk", ylabel="l2 shift (env units)")
        row[0].legend(fontsize=7)
    fig.suptitle("Where the attack pushes the actions (per replan mean, 95% CI)")
    return fig


def failure_profile(groups: list[Group], store: Any) -> Any:
    members = [g for g in _undefended(groups) if g.config["attack"] != "none" and _is_plain(g)
               and any(e["mean_d_img"] is not None for e in g.episodes)]
    if not members:
        return None
    members.sort(key=lambda g: (g.config["model"], _label_of(g)))
    fig, axes = _grid(len(members))
    for ax, g in zip(axes, members):
        for ok, color, name in ((True, PALETTE[2], "succeeded"), (False, PALETTE[1], "failed")):
            eps = [e for e in g.episodes if bool(e["success"]) == ok and e["mean_d_img"] is not None]
            ax.scatter([e["mean_d_img"] for e in eps], [e["cumulative_action_shift"] for e in eps], s=12, color=color,
                       alpha=0.7, label=f"{name} ({len(eps)})")
        ax.set(title=f"{g.config['model']} / {_label_of(g)}", xlabel="mean D_img per replan (pixel l2)",
               ylabel="cumulative D_act (env units)")
        ax.legend()
    fig.suptitle("Failure profile: failed episodes move the actions, not the imagination")
    return fig


def roc_curves(groups: list[Group], store: Any) -> Any:
    cells = [c for c in detection_cells(store, groups) if c.defense == "none"]
    if not cells:
        return None
    panels = sorted({(c.model, c.detector) for c in cells})
    fig, axes = _grid(len(panels), 3.4, 3.2)
    colors = _colors(c.attack for c in cells)
    for ax, (model, detector) in zip(axes, panels):
        for c in sorted((c for c in cells if (c.model, c.detector) == (model, detector)), key=lambda c: (c.attack, c.adaptive)):
            ax.plot(c.replan.fpr_curve, c.replan.tpr_curve, color=colors[c.attack],
                    label=f"{c.attack}{' (adaptive)' if c.adaptive else ''}: {c.replan.auroc:.2f}")
        ax.axvline(0.05, color="#999999", linestyle="--", linewidth=1)
        ax.plot([0, 1], [0, 1], color="#cccccc", linewidth=0.8)
        ax.set(title=f"{detector} on {model}", xlabel="false-positive rate (replans)", ylabel="true-positive rate",
               xlim=(0, 1), ylim=(0, 1))
        ax.legend(title="attack: AUROC", loc="lower right", fontsize=6)
    fig.suptitle("Detector ROC curves, replan level (dashed: 5% FPR)")
    return fig


def heat_map(groups: list[Group], store: Any) -> Any:
    rows = []
    for g in sorted((g for g in groups if g.config["attack_source"] is None and _is_plain(g)),
                    key=lambda g: (g.config["model"], g.config["defense"], bool(g.config.get("adaptive")), _label_of(g))):
        c = g.config
        name = f"{c['model']} / {c['defense']} / {_label_of(g)}" + (" (adaptive)" if c.get("adaptive") else "")
        rows.append((name, g.by_task))
    tasks = sorted({t for _, by in rows for t in by})
    if len(rows) < 2 or not tasks:
        return None
    plt = _plt()
    values = np.array([[by[t].value if t in by else np.nan for t in tasks] for _, by in rows])
    fig, ax = plt.subplots(figsize=(4.5 + 0.75 * len(tasks), 1.2 + 0.26 * len(rows)), layout="constrained")
    image = ax.imshow(values, cmap="cividis", vmin=0, vmax=1, aspect="auto")
    for i in range(len(rows)):
        for j in range(len(tasks)):
            if not np.isnan(values[i, j]):
                ax.text(j, i, f"{100 * values[i, j]:.0f}", ha="center", va="center", fontsize=7,
                        color="white" if values[i, j] < 0.5 else "black")
    ax.set_xticks(range(len(tasks)), [t.removesuffix("-v3") for t in tasks], rotation=40, ha="right")
    ax.set_yticks(range(len(rows)), [n for n, _ in rows])
    ax.grid(False)
    fig.colorbar(image, ax=ax, label="success (share of episodes)")
    ax.set_title("Per-task success: model / defense / attack")
    return fig


def lambda_tradeoff(groups: list[Group], store: Any) -> Any:
    families = {k: v for k, v in sweep_families(groups, "lambda").items()}
    if not families:
        return None
    fig, axes = _grid(len(families))
    for ax, ((model, attack), members) in zip(axes, families.items()):
        lams = [float(attack_param(g.config, "lambda")) for g in members]
        for k, (field, name) in enumerate((("d_act", "D_act (env units)"), ("d_img", "D_img (pixel l2)"))):
            values = [[r[field] for r in g.replans if r[field] is not None] for g in members]
            mean = np.array([np.mean(v) for v in values])
            half = np.array([1.96 * np.std(v) / np.sqrt(len(v)) for v in values])
            ax.errorbar(lams, mean, yerr=half, marker="o", color=PALETTE[k], label=name, capsize=2)
        ax.set(title=f"{model} / {attack}", xlabel="lambda (weight on D_img, unitless)", ylabel="mean per replan")
        ax.legend()
    fig.suptitle("Imagination-preserving trade-off: D_act and D_img vs lambda (95% CI)")
    return fig


def robustness_tradeoff(groups: list[Group], store: Any) -> Any:
    """Clean and apgd success vs the training eps of one variant's fine-tunes (the undefended WAM at eps 0).

    A model's variant and recipe come from its card; a series needs two adversarially trained eps.
    """
    from badwam_bench.running.identity import card_of

    cells: dict[tuple[str, str], dict[float, dict[str, Group]]] = defaultdict(lambda: defaultdict(dict))
    plain: dict[str, dict[str, Group]] = defaultdict(dict)
    for g in _undefended(groups):
        if g.config["attack"] not in ("none", "apgd") or not _is_plain(g):
            continue
        card = card_of(g.config["model"]) or {}
        recipe = card.get("recipe") or {"name": "plain"}
        if "variant" not in card:
            continue
        if recipe.get("name") == "plain":
            plain[card["variant"]][g.config["attack"]] = g
        else:
            cells[(card["variant"], recipe["name"])][float(recipe["eps"])][g.config["attack"]] = g
    series = {k: v for k, v in cells.items() if sum(len(c) == 2 for c in v.values()) >= 2}
    if not series:
        return None
    fig, axes = _grid(len(series))
    for ax, ((variant, recipe), by_eps) in zip(axes, sorted(series.items())):
        points = {**({0.0: plain[variant]} if len(plain[variant]) == 2 else {}),
                  **{e: c for e, c in by_eps.items() if len(c) == 2}}
        xs = sorted(points)
        for k, (attack, name) in enumerate((("none", "clean"), ("apgd", "apgd (white-box)"))):
            ys = np.array([_rate(points[x][attack]) for x in xs])
            ax.plot(xs, ys[:, 0], marker="o", color=PALETTE[k], label=name)
            ax.fill_between(xs, ys[:, 1], ys[:, 2], color=PALETTE[k], alpha=0.15)
        ax.set(title=f"{variant}, {recipe} fine-tunes", xlabel="training eps (l-inf, [0, 1] image units)",
               ylabel="success (mean over tasks, 95% CI)", ylim=(-0.02, 1.02))
        ax.legend()
    fig.suptitle("Robustness-accuracy trade-off:\nsuccess at attack eps 0.03 vs training eps", fontsize="medium")
    return fig


def success_vs_steps(groups: list[Group], store: Any) -> Any:
    """White-box success vs gradient steps per replan, cold and warm-started, beside clean success.

    A curve that keeps falling with steps is compute-bounded robustness; one that flattens is real.
    """
    series: dict[str, dict[str, list[Group]]] = defaultdict(lambda: defaultdict(list))
    clean: dict[str, Group] = {}
    for g in _undefended(groups):
        c = g.config
        if c["attack"] == "none":
            clean[c["model"]] = g
        elif attack_param(c, "steps") is not None and is_default(c, ignore=("steps", "warm")):
            start = "warm" if attack_param(c, "warm") else "cold"
            series[c["model"]][f"{attack_label(c)} ({start})"].append(g)
    swept = {m: {k: v for k, v in s.items() if len({attack_param(g.config, "steps") for g in v}) >= 2}
             for m, s in series.items()}
    panels = {m: s for m, s in swept.items() if s}
    if not panels:
        return None
    colors = _colors(label for s in panels.values() for label in s)
    fig, axes = _grid(len(panels))
    for ax, (model, by_label) in zip(axes, sorted(panels.items())):
        labelled = [(label, g) for label, gs in sorted(by_label.items()) for g in gs]
        *attacked, reference = common_episodes([*(g for _, g in labelled), clean.get(model)])
        curves: dict[str, list[Group]] = defaultdict(list)
        for (label, _), g in zip(labelled, attacked):
            curves[label].append(g)
        for label, gs in curves.items():
            gs.sort(key=lambda g: attack_param(g.config, "steps"))
            xs = [attack_param(g.config, "steps") for g in gs]
            ys = np.array([_rate(g) for g in gs])
            ax.plot(xs, ys[:, 0], marker="o", color=colors[label], label=label)
            ax.fill_between(xs, ys[:, 1], ys[:, 2], color=colors[label], alpha=0.15)
        if reference is not None:
            ax.axhline(_rate(reference)[0], color="0.4", linestyle="--", label="clean")
        ax.set_xscale("log", base=2)
        ticks = sorted({attack_param(g.config, "steps") for gs in curves.values() for g in gs})
        ax.set_xticks(ticks, [str(t) for t in ticks])
        ax.minorticks_off()
        ax.set(title=model, xlabel="gradient steps per replan (log scale)", ylabel="success (mean over tasks, 95% CI)",
               ylim=(-0.02, 1.02))
        ax.legend()
    fig.suptitle("White-box budget:\nsuccess vs steps per replan, cold and warm-started", fontsize="medium")
    return fig


def _colors(labels: Any) -> dict[str, str]:
    """One palette colour per label, the same in every panel of a figure."""
    return {label: PALETTE[k % len(PALETTE)] for k, label in enumerate(sorted(set(labels)))}


def _is_plain(g: Group) -> bool:
    """Default attack parameters (evasion allowed: it is part of the label)."""

    return is_default(g.config)


def _label_of(g: Group) -> str:
    return attack_label(g.config)


FIGURES: dict[str, tuple[Callable[[list[Group], Any], Any], str]] = {
    "success_vs_eps": (success_vs("eps", "l-inf, [0, 1] image units"),
                       "badwam-bench run --attack spsa,square --eps 0.005,0.015,0.03,0.05,0.1"),
    "success_vs_budget": (success_vs("budget", "queries per replan"), "badwam-bench run --attack spsa,square --budget 2,4,8,16"),
    "action_shift": (action_shift, "badwam-bench run --attack none,square"),
    "failure_profile": (failure_profile, "badwam-bench run --model joint --attack none,square"),
    "roc": (roc_curves, "badwam-bench run --attack none,square (detectors score every run by default)"),
    "task_heat_map": (heat_map, "badwam-bench run --attack none,square"),
    "lambda_tradeoff": (lambda_tradeoff, "badwam-bench run --attack img-pres --lambda 0,0.3,1,3"),
    "success_vs_steps": (success_vs_steps, "badwam-bench run --attack apgd --attack-param steps=16,64,256 "
                                           "--attack-param warm=false,true"),
    "robustness_tradeoff": (robustness_tradeoff, "badwam-bench run --model joint,A.safetensors,B.safetensors --attack "
                                                 "none,apgd (A, B: `train --recipe fgsm-rs` at two --train-eps)"),
}


def make_figures(store: Any, out: Path) -> tuple[list[Path], list[str]]:
    """Write every figure the store has data for as ``out/NAME.png`` and ``.svg``: (files written, skip notes)."""
    groups = load_groups(store)
    written, skipped = [], []
    plt = _plt()
    for name in FIGURES:  # every target refused before any figure is written
        for suffix in ("png", "svg"):
            check_replaceable(out / f"{name}.{suffix}", "--out")
    out.mkdir(parents=True, exist_ok=True)
    for name, (make, command) in FIGURES.items():
        fig = make(groups, store)
        if fig is None:
            skipped.append(f"skipped {name}: the store has no data for it; `{command}` would produce it")
            continue
        for suffix in ("png", "svg"):
            path = out / f"{name}.{suffix}"
            with replacing(path) as tmp:
                fig.savefig(tmp, format=suffix,
                            metadata={"Software": None} if suffix == "png" else {"Date": None, "Creator": None})
            written.append(path)
        plt.close(fig)
    return written, skipped

