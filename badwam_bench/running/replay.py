"""``badwam-bench replay``: re-run one stored episode and write it as a video an attack can be seen in.

The episode is run exactly as ``badwam-bench run`` runs it (same configuration, seeds and records),
and each replan becomes one video frame: the clean view, the attacked view, the perturbation
amplified to the full colour range, the imagined future (clean and attacked), and the step, D_act,
D_img and detector scores as text. OpenCV writes the MP4 and, with ``--gif``, the GIF
(``cv2.imwriteanimation``), so no further dependency is needed.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from badwam_bench.errors import BadInputError
from badwam_bench.paths import replacing
from badwam_bench.running.configs import RunConfig
from badwam_bench.running.runner import EpisodeResult, Replan, run_episodes
from badwam_bench.running.execution import build_pipeline, validate

SCALE = 3
"""By default each 64-pixel view is drawn 3x larger (nearest neighbour), so the perturbation's pixels stay visible."""
FPS = 4


def _image(chw: torch.Tensor, scale: int) -> np.ndarray:
    """[3, h, w] in [0, 1] -> BGR uint8, enlarged ``scale`` times."""
    rgb = (chw.clamp(0, 1).permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
    return cv2.resize(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)


def _side_by_side(views: torch.Tensor) -> torch.Tensor:
    """[V, 3, h, w] -> [3, h, V*w]."""
    return torch.cat(list(views), dim=2)


def _labelled(image: np.ndarray, text: str) -> np.ndarray:
    bar = np.full((18, image.shape[1], 3), 255, np.uint8)
    cv2.putText(bar, text, (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
    return np.vstack([bar, image])


def _pad(image: np.ndarray, width: int) -> np.ndarray:
    return np.hstack([image, np.full((image.shape[0], width - image.shape[1], 3), 255, np.uint8)]) if image.shape[1] < width else image


def tile(replan: Replan, eps: float, lines: list[str], scale: int = SCALE) -> np.ndarray:
    """One video frame: clean | attacked | amplified perturbation; the imagined futures (dreams) clean and attacked; the text, full width."""
    delta = replan.attacked - replan.clean
    amplified = 0.5 + delta / (2 * eps) if eps > 0 else torch.full_like(delta, 0.5)
    top = [_labelled(_image(_side_by_side(replan.clean), scale), "clean"),
           _labelled(_image(_side_by_side(replan.attacked), scale), "attacked"),
           _labelled(_image(_side_by_side(amplified), scale), f"delta x{0.5 / eps:.0f}" if eps > 0 else "no delta")]
    futures = [_labelled(_image(future[0], scale), name) for name, future in
               (("dream", replan.clean_future), ("dream att.", replan.future)) if future is not None]
    width = max(sum(t.shape[1] for t in top), sum(f.shape[1] for f in futures), 330)
    text = np.full((8 + 16 * len(lines), width, 3), 255, np.uint8)
    for k, line in enumerate(lines):
        cv2.putText(text, line, (6, 16 + 16 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1, cv2.LINE_AA)
    rows = [_pad(np.hstack(top), width)] + ([_pad(np.hstack(futures), width)] if futures else []) + [text]
    return np.vstack(rows)


def _lines(replan: Replan, config: RunConfig) -> list[str]:
    r = replan.record
    lines = [f"{config.model} / {config.defense} / {config.attack}" + (" (adaptive)" if config.adaptive else ""),
             f"{replan.task} seed {replan.seed}  replan {r['replan']}  step {r['step']}",
             f"D_act {r['d_act']:.3f}" + ("" if r["d_img"] is None else f"   D_img {r['d_img']:.3f}"),
             f"l-inf {r['linf']:.4f}  queries {r['queries']}",
             "PSNR " + " / ".join("-" if v is None else f"{v:.1f} dB" for v in r["psnr"])
             + "   SSIM " + " / ".join("-" if v is None else f"{v:.4f}" for v in r["ssim"])]
    lines += [f"{name}: {score:.4g}" for (name, _), score in sorted(r["scores"].items())]
    return lines


@dataclass
class Replay:
    """What a replay wrote: the episode's result (as the store would hold it) and the video's frame count."""

    result: EpisodeResult
    frames: int
    path: Path


def replay(config: RunConfig, task: str, seed: int, out: Path, gif: bool = False, scale: int = SCALE) -> Replay:
    """Re-run (task, seed) under ``config`` and write one video frame per replan to ``out`` (MP4, or GIF)."""
    validate(config)
    config.plugins.attack.check_tasks((task,))
    executed, attacked = build_pipeline(config)
    eps = float(dict(config.attack_params).get("eps", 0.0))
    images: list[np.ndarray] = []
    result = run_episodes(executed, [(task, seed)], config.plugins.attack, attacked, config.run_seed, list(config.plugins.detectors),
                          on_replan=lambda r: images.append(tile(r, eps, _lines(r, config), scale)),
                          max_steps=config.max_steps)[0]
    height = max(i.shape[0] for i in images)
    width = max(i.shape[1] for i in images)
    images = [cv2.copyMakeBorder(i, 0, height - i.shape[0], 0, width - i.shape[1], cv2.BORDER_CONSTANT, value=(255, 255, 255))
              for i in images]
    with replacing(out) as tmp:
        if gif:
            animation = cv2.Animation()
            animation.frames, animation.durations = images, [int(1000 / FPS)] * len(images)
            ok = cv2.imwriteanimation(str(tmp), animation)
        else:
            writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), FPS, (width, height))
            ok = writer.isOpened()
            for image in images:
                writer.write(image)
            writer.release()
        if not ok or not tmp.exists():
            raise BadInputError(f"OpenCV could not write {out} ({'GIF' if gif else 'MP4, codec mp4v'})")
    return Replay(result, len(images), out)

