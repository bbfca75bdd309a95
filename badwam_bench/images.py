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


def _crop_box(shape: tuple[int, ...], scale: float, rng: np.random.Generator) -> tuple[int, int, int, int]:
    """(y, x, crop height, crop width) of one view's random crop: the draws the forward and backward share."""
    h, w = shape[-2:]
    ch, cw = max(1, round(scale * h)), max(1, round(scale * w))
    return int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1)), ch, cw


def resized_crop(frames: np.ndarray, scale: float, rng: np.random.Generator) -> np.ndarray:
    """Crop each view to ``scale`` of its side at a random position and resize it back (bilinear)."""
    out = []
    for v in frames:
        y, x, ch, cw = _crop_box(v.shape, scale, rng)
        crop = _hwc(v[:, y : y + ch, x : x + cw])
        out.append(_chw(cv2.resize(crop, (v.shape[2], v.shape[1]), interpolation=cv2.INTER_LINEAR)))
    return np.stack(out).astype(np.float32)


def bilinear_matrix(n_in: int, n_out: int) -> np.ndarray:
    """OpenCV's ``INTER_LINEAR`` resize of one axis from ``n_in`` to ``n_out`` samples, as a ``[n_out, n_in]`` matrix.

    Written out because OpenCV has no adjoint of its resize: a white-box attack through
    ``resized_crop`` needs one. Half-pixel centres and edge clamping as in OpenCV.
    """
    src = (np.arange(n_out) + 0.5) * (n_in / n_out) - 0.5
    lo = np.floor(src).astype(int)
    frac = src - lo
    clamped = (lo < 0) | (lo >= n_in - 1)
    frac[clamped] = 0.0
    lo = np.clip(lo, 0, n_in - 1)
    matrix = np.zeros((n_out, n_in))
    np.add.at(matrix, (np.arange(n_out), lo), 1 - frac)
    np.add.at(matrix, (np.arange(n_out), np.minimum(lo + 1, n_in - 1)), frac)
    return matrix


def resized_crop_adjoint(grad: np.ndarray, scale: float, rng: np.random.Generator) -> np.ndarray:
    """The gradient w.r.t. the frames of ``resized_crop`` given ``grad`` w.r.t. its output, at the same crops.

    ``rng`` must replay the forward pass's draws. Crop and bilinear resize are linear, so this is
    their exact transpose: each view's gradient resized back onto its crop, zero elsewhere.
    """
    out = np.zeros_like(grad)
    for g, o in zip(grad, out):
        y, x, ch, cw = _crop_box(g.shape, scale, rng)
        rows, cols = bilinear_matrix(ch, g.shape[1]), bilinear_matrix(cw, g.shape[2])
        o[:, y : y + ch, x : x + cw] = rows.T @ g @ cols  # per channel: [ch,h] @ [h,w] @ [w,cw]
    return out