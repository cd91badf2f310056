"""Reconstruction scores: point-cloud accuracy / completeness against a GT mesh (scoring only),
and held-out image metrics (PSNR, SSIM inside the mask; mask IoU is `metrics.masks`).

acc@tau: share of reconstructed points (surfel centres with opacity >= 0.5, model frame, mm)
whose distance to the GT surface is below tau. comp@5: share of GT surface samples within 5 mm
of a reconstructed point. The surface distance is the distance to the nearest of a dense,
uniform sample of the GT surface (16 samples per mm^2, so about 0.25 mm spacing, plus the
vertices), which overestimates the true point-to-triangle distance by at most that spacing.

Seen surface (optional, `cams`): a GT surface sample is seen when some given view sees it (it
projects into that view's visible mask with its depth within SEEN_TOL_MM of the GT depth map
there). acc_seen@tau / acc_unseen@tau split the reconstructed points by whether their nearest GT
sample is seen: what the views constrain, and what only the silhouettes do.
"""

from __future__ import annotations

from typing import Sequence, Tuple

import numpy as np

from sgpose_cli.geometry.camera import nearest_pixels

# (K, R, t mm, visible mask, GT depth mm) of one view; see seen_samples
SeenCamera = Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]

SAMPLES_PER_MM2 = 16.0
MAX_SAMPLES = 3_000_000
SEEN_TOL_MM = 2.0


def surface_samples(pts: np.ndarray, faces: np.ndarray, seed: int = 0,
                    per_mm2: float = SAMPLES_PER_MM2) -> np.ndarray:
    """Uniform area-weighted samples of a triangle mesh (mm), vertices included."""
    tri = pts[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    n = int(min(MAX_SAMPLES, max(10000, area.sum() * per_mm2)))
    rng = np.random.default_rng(seed)
    f = rng.choice(len(faces), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    b = np.stack([1 - s, s * (1 - r2), s * r2], 1)
    return np.concatenate([np.einsum("nk,nkc->nc", b, tri[f]), pts])


def seen_samples(samples: np.ndarray, cams: Sequence[SeenCamera],
                 tol_mm: float = SEEN_TOL_MM) -> np.ndarray:
    """(n,) bool: which surface samples (model frame, mm) some camera sees. A camera is
    (K (3,3), R (3,3), t (3) mm, visible mask (h,w) bool, GT depth (h,w) mm, 0 = no surface);
    a sample is seen where it projects (integer pixel centres) into the mask with its z within
    tol_mm of the GT depth."""
    seen = np.zeros(len(samples), bool)
    for K, R, t, mask, depth in cams:
        h, w = mask.shape
        ok, u, v, z = nearest_pixels(samples, K, R, t, w, h)
        i = np.flatnonzero(ok)
        d = depth[v[i], u[i]]
        seen[i[mask[v[i], u[i]] & (d > 0) & (np.abs(d - z[i]) < tol_mm)]] = True
    return seen


def point_cloud_scores(rec_pts: np.ndarray, gt_pts: np.ndarray, gt_faces: np.ndarray,
                       taus=(1.0, 3.0, 5.0), comp_tau: float = 5.0,
                       cams: Sequence[SeenCamera] | None = None) -> dict[str, float]:
    """acc@tau for each tau, comp@comp_tau and the median distance (mm); with `cams` (see
    seen_samples) also the seen share of the GT surface and of the points, and acc split into
    points nearest a seen / an unseen part of the surface."""
    return point_clouds_scores({"": rec_pts}, gt_pts, gt_faces, taus, comp_tau, cams)[""]


def point_clouds_scores(clouds: dict[str, np.ndarray], gt_pts: np.ndarray, gt_faces: np.ndarray,
                        taus=(1.0, 3.0, 5.0), comp_tau: float = 5.0,
                        cams: Sequence[SeenCamera] | None = None) -> dict[str, dict[str, float]]:
    """point_cloud_scores of several point clouds against one GT surface, which is sampled (and
    tested for being seen) once for all of them."""
    from scipy.spatial import cKDTree

    samples = surface_samples(gt_pts, gt_faces)
    tree = cKDTree(samples)
    seen = seen_samples(samples, cams) if cams is not None else None
    scores = {}
    for name, rec_pts in clouds.items():
        if len(rec_pts) == 0:
            scores[name] = {**{f"acc@{t:g}mm": 0.0 for t in taus}, f"comp@{comp_tau:g}mm": 0.0,
                            "median_mm": float("inf"), "n_points": 0}
            continue
        d, near = tree.query(rec_pts, k=1, workers=-1)
        back, _ = cKDTree(rec_pts).query(samples, k=1, workers=-1)
        out = {f"acc@{t:g}mm": float(np.mean(d < t)) for t in taus}
        out[f"comp@{comp_tau:g}mm"] = float(np.mean(back < comp_tau))
        out["median_mm"] = float(np.median(d))
        out["n_points"] = int(len(rec_pts))
        if seen is not None:
            on_seen = seen[near]
            out["seen_surface"] = float(seen.mean())
            out["seen_points"] = float(on_seen.mean())
            for part, sel in (("seen", on_seen), ("unseen", ~on_seen)):
                for t in taus:   # nan where no point is on that part
                    out[f"acc_{part}@{t:g}mm"] = (float(np.mean(d[sel] < t)) if sel.any()
                                                  else float("nan"))
        scores[name] = out
    return scores
