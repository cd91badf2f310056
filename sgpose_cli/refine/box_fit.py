"""An estimate's translation fitted to its 2D box: with the rotation held, the (x, y, z) at which
the object Gaussian's projected opaque surfel centres span the box's four sides, as SSD-6D
(Kehl et al., ICCV 2017, Sec. 3.4) takes the translation from a detection box and a rotation.
A box that the visible object fills measures the object's image extent to a pixel, where a
network's depth, read from the look of the crop, spreads over several per cent on real images.
It holds only for an object that the box encloses whole: not occluded (the network's visible
mask holds most of its full mask) and not cut by the image border.

The box is weighed against the network's translation by its expected error. The opaque
centres lie a fraction of a surfel inside the silhouette, so the points are scaled by a factor
calibrated on the object's own reconstruction views (their poses and masks, the annotations
the reconstruction used: CAD-free), as `calibrate.py` does for the silhouette threshold.
Units: metres, pixels, OpenCV camera."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial import ConvexHull, QhullError

from sgpose_cli.bop import io
from sgpose_cli.geometry.camera import bbox_from_mask, project_pts
from sgpose_cli.refine.calibrate import view_pose


def box_sides(box_xywh) -> np.ndarray:
    """(4,) x0, y0, x1, y1 px: the edges of the region a BOP box's pixels cover. BOP's w is
    max - min of the pixel indices (bop_toolkit `misc.calc_2d_bbox`), pixel i covers
    [i - 0.5, i + 0.5], so each side lies half a pixel beyond the box's."""
    x, y, w, h = (float(v) for v in box_xywh)
    return np.array([x - 0.5, y - 0.5, x + w + 0.5, y + h + 0.5])


def projected_sides(points: np.ndarray, R: np.ndarray, t: np.ndarray, K: np.ndarray
                    ) -> np.ndarray:
    """(4,) x0, y0, x1, y1 px of the points (N,3) m projected at pose (R, t m) with K."""
    uv = project_pts(points, K, R, t)
    return np.concatenate([uv.min(0), uv.max(0)])


def fit_translation(points: np.ndarray, R: np.ndarray, t: np.ndarray, K: np.ndarray,
                    box_xywh, noise_px: float = 0.0, prior_px: float = 4.0,
                    prior_depth: float = 0.03) -> np.ndarray:
    """t (3,) m whose projection of the points (N,3) m spans the box's sides, from t (3,) m,
    R (3,3) held: least squares over (x / z, y / z, log z) of the four side residuals (px).
    With noise_px > 0 they are weighed against a prior toward t: the sides / noise_px, the
    projected centre's shift / prior_px and the depth's relative change / prior_depth (the
    rim of a silhouette of radius r moves by r times it, as a side does)."""
    target = box_sides(box_xywh)
    t = np.asarray(t, float).ravel()
    p0 = np.array([t[0] / t[2], t[1] / t[2], np.log(t[2])])
    f = np.array([K[0, 0], K[1, 1]])

    def res(p: np.ndarray) -> np.ndarray:
        r = projected_sides(points, R, np.array([p[0], p[1], 1.0]) * np.exp(p[2]), K) - target
        if noise_px <= 0:
            return r
        prior = np.concatenate([(p[:2] - p0[:2]) * f / prior_px, [(p[2] - p0[2]) / prior_depth]])
        return np.concatenate([r / noise_px, prior])

    s = least_squares(res, p0, x_scale=1e-3, diff_step=1e-4)
    return np.array([s.x[0], s.x[1], 1.0]) * np.exp(s.x[2])


def hull_points(points: np.ndarray) -> np.ndarray:
    """The vertices (K,3) of the points' (N,3) convex hull: a perspective projection maps the
    hull of points in front of the camera onto the hull of their images, so the projected
    box is the same from them, at a fraction of the points (all of them if degenerate)."""
    try:
        return points[ConvexHull(points).vertices]
    except QhullError:
        return points


def calibrate_box_depth(points: np.ndarray, views_doc: dict) -> float:
    """Median over the reconstruction views (views file poses and full masks) of the GT depth
    over the depth `fit_translation` gives at the GT rotation; 1 without usable views."""
    root, ratios = Path(views_doc["dataset"]), []
    for rec in views_doc["selected"]:
        path = root / rec["mask"]
        m = io.read_mask(path) if path.is_file() else None
        if m is None or not m.any():
            continue
        K, R, t = view_pose(rec)
        ratios.append(t[2] / fit_translation(points, R, t, K, bbox_from_mask(m))[2])
    return float(np.median(ratios)) if ratios else 1.0


def box_encloses_object(box_xywh, im_wh: tuple[int, int], visible_share: float,
                        min_share: float, border_px: float = 1.0) -> bool:
    """Whether a box can measure the object: the network's visible mask holds at least
    min_share of its full mask and the box keeps border_px from the image's edges."""
    x, y, w, h = (float(v) for v in box_xywh)
    inside = x >= border_px and y >= border_px and x + w <= im_wh[0] - 1 - border_px and \
        y + h <= im_wh[1] - 1 - border_px
    return inside and visible_share >= min_share


MAX_DEPTH_CHANGE = 0.3
"""Largest relative depth change a box fit may make; beyond it the estimate is kept."""


@dataclass
class BoxFitter:
    """What fitting estimates to their boxes needs: each object's opaque surfel centres (N,3)
    m and calibrated depth scale, the visible share below which a box is not used, and the
    box's expected error and the network's priors of `fit_translation` (px, px, relative)."""

    points: dict[int, np.ndarray]
    depth_scale: dict[int, float]
    min_visible: float = 0.8
    noise_px: float = 0.5
    prior_px: float = 4.0
    prior_depth: float = 0.03

    def fit(self, obj_id: int, R: np.ndarray, t: np.ndarray, K: np.ndarray, box_xywh
            ) -> np.ndarray | None:
        """t (3,) m of object obj_id at rotation R fitted to the box from t (3,) m, weighed
        against t (`fit_translation`), the points scaled by the calibration; None where the
        fit fails or moves the depth by more than MAX_DEPTH_CHANGE (a box that cannot be the
        object's)."""
        # the points scaled by c about the model origin: the pure fit's t is then c times the
        # unscaled one exactly (the scene scaled about the camera centre projects the same)
        fit = fit_translation(self.depth_scale[obj_id] * self.points[obj_id], R, t, K, box_xywh,
                              self.noise_px, self.prior_px, self.prior_depth)
        z0 = float(np.asarray(t, float).ravel()[2])
        if not np.isfinite(fit).all() or abs(fit[2] / z0 - 1.0) > MAX_DEPTH_CHANGE:
            return None
        return fit
