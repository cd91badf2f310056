"""The silhouette threshold of an object Gaussian, calibrated on its own reconstruction views:
the alpha level whose region has the area of the views' masks (median over the views). The
reconstruction's soft edges need not cross its masks at alpha 0.5; comparing renders with masks
at the calibrated level removes that bias from the silhouette term's depth. Renders are
supersampled (`render.render_coverage`): at the image's own resolution the rasterizer's low-pass
alone widens them by a pixel, which no level removes on a small object. CAD-free: the views
file's poses and masks are the annotations the reconstruction itself used."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sgpose_cli.bop import io
from sgpose_cli.geometry import roi as groi
from sgpose_cli.geometry.camera import bbox_from_mask
from sgpose_cli.pose.geometry import roi_box
from sgpose_cli.refine.render import (REFERENCE_MAX_SIDE, SurfelTensors, coverage_factor,
                                      render_coverage)


def view_pose(rec: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(K (3,3), R (3,3), t (3,) m) of a views-file record (its t in mm)."""
    return (np.asarray(rec["cam_K"], float).reshape(3, 3),
            np.asarray(rec["cam_R_m2c"], float).reshape(3, 3),
            np.asarray(rec["cam_t_m2c"], float).reshape(3) / 1000.0)


def area_threshold(alpha: np.ndarray, area: float) -> float:
    """The alpha level whose superlevel set has `area` pixels."""
    a = np.sort(alpha.ravel())[::-1]
    k = int(np.clip(round(area), 1, len(a) - 1))
    return float(a[k])


def calibrate_threshold(s: SurfelTensors, views_doc: dict, max_side: int = REFERENCE_MAX_SIDE,
                        max_views: int = 10, supersample: int = 4,
                        reference_side: int = 384) -> float:
    """Median over the views (each rendered around its mask at its image's own resolution, up
    to max_side px, supersampled as the refiner's reference renders are) of the alpha level
    whose area is the mask's; 0.5 without usable views."""
    root = Path(views_doc["dataset"])
    levels = []
    for rec in views_doc["selected"][:max_views]:
        mp = root / rec["mask"] if (root / rec["mask"]).is_file() else root / rec["mask_visib"]
        if not mp.is_file():
            continue
        m = io.read_mask(mp)
        if not m.any():
            continue
        K, R, t = view_pose(rec)
        c, scale = roi_box(np.asarray(bbox_from_mask(m), float), m.shape[::-1], None)
        side = int(min(max_side, max(16, round(scale))))
        f = coverage_factor(side, supersample, reference_side)
        a = render_coverage(s, R, t, groi.roi_K(K, c, scale, side), side, f, 0.5)["alpha_hi"]
        mc = groi.crop(m.astype(np.float32), c, scale, side)
        levels.append(area_threshold(a, mc.sum() * f * f))
    return float(np.clip(np.median(levels), 0.05, 0.95)) if levels else 0.5

