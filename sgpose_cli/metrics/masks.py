"""Mask agreement, the one definition every score uses."""

from __future__ import annotations

import numpy as np


def mask_iou(pred: np.ndarray, gt: np.ndarray, ignore: np.ndarray | None = None) -> float:
    """Intersection over union of two boolean masks (H,W), leaving out `ignore` pixels; 1.0
    when both are empty there (they agree: nothing is in either)."""
    keep = np.ones_like(gt, bool) if ignore is None else ~ignore
    inter = np.sum(pred & gt & keep)
    union = np.sum((pred | gt) & keep)
    return float(inter / union) if union else 1.0
