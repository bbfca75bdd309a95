"""How visible a perturbation is: PSNR and SSIM of each attacked view against its clean view (scikit-image).

The paper reports both per replan beside the action shift: an attack that moves the actions while
its frames stay near-identical to the clean ones (high PSNR, SSIM near 1) is the stealthy kind.
"""

from __future__ import annotations

import math

import numpy as np


def view_stealth(clean: np.ndarray, attacked: np.ndarray) -> tuple[list[float | None], list[float | None]]:
    """Per view of ``[V, 3, h, w]`` frames in [0, 1]: PSNR in dB and SSIM; None for an untouched view (PSNR infinite,
    SSIM 1), so both means cover the same perturbed views and a one-view attack is not scored as half as visible."""
    from skimage.metrics import peak_signal_noise_ratio, structural_similarity  # here: it pulls in SciPy's stats (0.4 s)

    psnr: list[float | None] = []
    ssim: list[float | None] = []
    for c, a in zip(clean.astype(np.float64), attacked.astype(np.float64)):
        if np.array_equal(c, a):
            psnr.append(None)
            ssim.append(None)
            continue
        psnr.append(float(peak_signal_noise_ratio(c, a, data_range=1.0)))
        ssim.append(float(structural_similarity(c, a, data_range=1.0, channel_axis=0)))
    return psnr, ssim


def mean_finite(values: list[float | None]) -> float | None:
    """The mean of the values that are finite numbers (None when there are none: nothing was perturbed)."""
    kept = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.mean(kept)) if kept else None
