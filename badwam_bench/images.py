"""Image operations shared by defenses and detectors, on ``[V, 3, h, w]`` float32 frames in [0, 1] (OpenCV)."""

from __future__ import annotations

import math

import cv2
import numpy as np


def _hwc(view: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(view.transpose(1, 2, 0))


def _chw(image: np.ndarray) -> np.ndarray:
    return image.transpose(2, 0, 1)


def gaussian_blur(frames: np.ndarray, sigma: float) -> np.ndarray:
    """Blur every view with a Gaussian of ``sigma`` pixels (kernel 2*ceil(3 sigma)+1, reflected borders)."""
    k = 2 * math.ceil(3 * sigma) + 1
    return np.stack([_chw(cv2.GaussianBlur(_hwc(v), (k, k), sigma)) for v in frames]).astype(np.float32)


def jpeg(frames: np.ndarray, quality: int) -> np.ndarray:
    """JPEG-encode and decode every view at ``quality`` (1-100), as a camera pipeline would."""
    out = []
    for v in frames:
        image = np.round(_hwc(v) * 255).clip(0, 255).astype(np.uint8)
        ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
        if not ok:
            raise RuntimeError("OpenCV failed to JPEG-encode a frame")
        out.append(_chw(cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)))
    return np.stack(out).astype(np.float32) / 255.0


def resized_crop(frames: np.ndarray, scale: float, rng: np.random.Generator) -> np.ndarray:
    """Crop each view to ``scale`` of its side at a random position and resize it back (bilinear)."""
    out = []
    for v in frames:
        h, w = v.shape[1:]
        ch, cw = max(1, round(scale * h)), max(1, round(scale * w))
        y, x = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
        crop = _hwc(v[:, y : y + ch, x : x + cw])
        out.append(_chw(cv2.resize(crop, (w, h), interpolation=cv2.INTER_LINEAR)))
    return np.stack(out).astype(np.float32)
