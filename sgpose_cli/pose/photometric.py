"""Photometric statistics of network inputs (ROIs), and the sensor-noise level of the
synthetic ROIs drawn from the real views' ROIs instead of a fixed range.

Measured in the ROI domain, after the zoom that `RoiDataset.sample` applies: a camera's noise
in a crop upsampled 2-5x onto the ROI is a fraction of its noise per image pixel, so a level
measured on whole images would overstate it there. The noise estimate is Immerkaer's (J.
Immerkaer, "Fast noise variance estimation", CVIU 64(2), 1996): the mean absolute response to
the 3x3 Laplacian-difference mask N, times sqrt(pi / 2) / 6, which the image's own structure
barely excites.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

STATS = ("luminance", "contrast", "noise", "r_over_g", "b_over_g")
"""The columns of `roi_stats`: mean and standard deviation of the grey ROI, its noise sigma
(all in [0, 1] intensity units) and the ratios of the mean red and blue to the mean green."""

_IMMERKAER = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)


def noise_sigma(grey: np.ndarray) -> float:
    """Immerkaer's noise sigma of an (H,W) float image (its units), border pixels skipped."""
    import cv2
    r = cv2.filter2D(grey.astype(np.float32), -1, _IMMERKAER)[1:-1, 1:-1]
    return float(np.sqrt(np.pi / 2.0) / 6.0 * np.abs(r).mean())


def roi_stats(roi: np.ndarray) -> np.ndarray:
    """(5,) `STATS` of an (3,S,S) or (S,S,3) float RGB ROI in [0, 1]."""
    x = roi if roi.shape[-1] == 3 else roi.transpose(1, 2, 0)
    grey = x.mean(-1, dtype=np.float32)
    m = x.reshape(-1, 3).mean(0) + 1e-6
    return np.array([grey.mean(), grey.std(), noise_sigma(grey), m[0] / m[1], m[2] / m[1]])


@dataclass
class PhotometricStats:
    """`roi_stats` of plain (unaugmented) real and synthetic ROIs of one export."""

    real: np.ndarray        # (N,5) train_real ROIs
    synthetic: np.ndarray   # (M,5) train_pbr ROIs

    def noise_levels(self) -> np.ndarray:
        """(N,) the noise sigma to add to a synthetic ROI for it to have each real ROI's:
        sqrt(real^2 - synthetic median^2), 0 where the real one is lower."""
        s = float(np.median(self.synthetic[:, 2]))
        return np.sqrt(np.maximum(self.real[:, 2] ** 2 - s * s, 0.0))

    def summary(self) -> dict:
        """Median and 10th / 90th percentiles of each statistic, per source (for reports)."""
        def q(a: np.ndarray) -> dict:
            p = np.percentile(a, [10, 50, 90], axis=0)
            return {k: [round(float(v), 5) for v in p[:, i]] for i, k in enumerate(STATS)}
        return {"real": q(self.real), "synthetic": q(self.synthetic),
                "n_real": len(self.real), "n_synthetic": len(self.synthetic),
                "percentiles": [10, 50, 90]}


def measure(ds_real, ds_syn, n: int = 200, seed: int = 0) -> PhotometricStats:
    """Statistics of up to n plain ROIs of each `RoiDataset` (chosen with seed)."""
    rng = np.random.default_rng([seed, 7])

    def stats(ds) -> np.ndarray:
        idx = np.sort(rng.choice(len(ds), min(n, len(ds)), replace=False))
        return np.array([roi_stats(ds.sample(int(i), None).roi) for i in idx])
    return PhotometricStats(stats(ds_real), stats(ds_syn))
