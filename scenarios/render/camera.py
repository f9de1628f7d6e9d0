"""A camera that follows the ego: one vectorised pass gives every frame's view window."""
from __future__ import annotations

import numpy as np


def _ffill(a: np.ndarray) -> np.ndarray:
    """Forward- then back-fill NaNs along axis 0, so frames without an ego keep the last view."""
    a = np.asarray(a, float)
    ok = np.isfinite(a)
    if not ok.any():
        return np.zeros_like(a)
    idx = np.where(ok, np.arange(len(a)), 0)
    np.maximum.accumulate(idx, out=idx)
    out = a[idx]
    out[: np.argmax(ok)] = a[np.argmax(ok)]
    return out


def _smooth(a: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average with edge padding (keeps the camera from twitching with the heading)."""
    if window <= 1 or len(a) < 2:
        return a
    pad = window // 2
    padded = np.pad(a, (pad, window - 1 - pad), mode="edge")
    return np.convolve(padded, np.ones(window) / window, mode="valid")


def follow(x: np.ndarray, y: np.ndarray, heading: np.ndarray, width_m: float, aspect: float,
           lookahead_m: float = 20.0, smooth_steps: int = 11) -> np.ndarray:
    """[T, 4] (xmin, xmax, ymin, ymax) per frame: a width_m x width_m*aspect window, north up, centred
    `lookahead_m` ahead of the ego along its (smoothed) heading. aspect = axes height / axes width."""
    x, y = _ffill(x), _ffill(y)
    h = _smooth(np.unwrap(_ffill(heading)), smooth_steps)
    cx, cy = x + lookahead_m * np.cos(h), y + lookahead_m * np.sin(h)
    hw, hh = 0.5 * width_m, 0.5 * width_m * aspect
    return np.stack([cx - hw, cx + hw, cy - hh, cy + hh], axis=-1)
