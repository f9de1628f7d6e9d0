"""A camera that follows the ego: one vectorised pass gives every frame's view window."""
from __future__ import annotations

import numpy as np

LOOKAHEAD_FRACTION = 0.4  # at most this share of the half window between the ego and the view centre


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
    `lookahead_m` ahead of the ego along its (smoothed) heading, each component capped at LOOKAHEAD_FRACTION
    of the half window (a wide, flat window must not push a northbound ego out of the picture).
    aspect = axes height / axes width."""
    x, y = _ffill(x), _ffill(y)
    h = _smooth(np.unwrap(_ffill(heading)), smooth_steps)
    hw, hh = 0.5 * width_m, 0.5 * width_m * aspect
    cx = x + np.clip(lookahead_m * np.cos(h), -LOOKAHEAD_FRACTION * hw, LOOKAHEAD_FRACTION * hw)
    cy = y + np.clip(lookahead_m * np.sin(h), -LOOKAHEAD_FRACTION * hh, LOOKAHEAD_FRACTION * hh)
    return np.stack([cx - hw, cx + hw, cy - hh, cy + hh], axis=-1)
