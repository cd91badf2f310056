"""RGB-D refinement: GDRNPP's median-depth translation step, then trimmed point-to-plane ICP of
the masked depth points (without masks, those inside the current pose's silhouette) against
the object Gaussian's opaque surfel centres and normals (nearest neighbours from scipy's
cKDTree, built once per object in the model frame)."""

from __future__ import annotations

import time

import cv2
import numpy as np

from sgpose_cli.geometry import roi as groi
from sgpose_cli.geometry.camera import backproject_pixels
from sgpose_cli.refine.config import RefineConfig
from sgpose_cli.refine.render import SurfelTensors, render_roi
from sgpose_cli.refine.rgb import Observation, Refined, roi_frame


def observed_points(obs: Observation, mask: np.ndarray) -> np.ndarray:
    """(P,3) camera-frame points (m) of the masked pixels with depth."""
    ys, xs = np.nonzero(mask & (obs.depth > 0))
    return backproject_pixels(xs, ys, obs.depth[ys, xs], obs.K, np.eye(3), np.zeros(3))


def depth_mask(s: SurfelTensors, obs: Observation, R: np.ndarray, t: np.ndarray,
               cfg: RefineConfig) -> np.ndarray:
    """Where to read the object's depth: the visible mask, else the full mask, else the pose's
    own rendered silhouette (H,W bool)."""
    for m in (obs.visib, obs.full):
        if m is not None:
            return m > 0.5
    fr = roi_frame(s, obs, R, t, 1.0, cfg)
    a = render_roi(s, R, t, fr.K, fr.size)["alpha"].astype(np.float32)
    h, w = obs.depth.shape
    return cv2.warpAffine(a, groi.crop_matrix(fr.center, fr.scale, fr.size), (w, h),
                          flags=cv2.WARP_INVERSE_MAP | cv2.INTER_LINEAR) > 0.5


def median_depth_step(s: SurfelTensors, obs: Observation, R: np.ndarray, t: np.ndarray,
                      mask: np.ndarray, cfg: RefineConfig) -> np.ndarray:
    """t moved along its ray by the median of observed minus rendered depth over the masked
    pixels where both exist (GDRNPP `process_depth_refine`); t unchanged without any."""
    fr = roi_frame(s, obs, R, t, 1.0, cfg)
    rd = render_roi(s, R, t, fr.K, fr.size)["depth"]
    od = groi.crop(np.where(mask, obs.depth, 0).astype(np.float32), fr.center, fr.scale,
                   fr.size, nearest=True)
    both = (rd > 0) & (od > 0)
    if both.sum() < 10:
        return t
    dz = float(np.median(od[both] - rd[both]))
    return t * (t[2] + dz) / t[2]


def icp_gate_mm(k: int, cfg: RefineConfig) -> float:
    """The correspondence gate (mm) of ICP iteration k: `icp_start_dist_mm`, narrowed linearly
    to `icp_max_dist_mm` over the first half of the iterations. A start 60 mm off has few true
    correspondences within 20 mm; a wide gate throughout lets background in."""
    half = max(cfg.icp_iterations / 2.0, 1.0)
    wide = max(cfg.icp_start_dist_mm, cfg.icp_max_dist_mm)
    return max(cfg.icp_max_dist_mm, wide + (cfg.icp_max_dist_mm - wide) * k / half)


def point_to_plane_step(x: np.ndarray, n: np.ndarray, p: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, float]:
    """(dR, dt, size): the least-squares motion x -> dR x + dt (camera frame, m) that brings
    the points x (N,3) onto the planes through p (N,3) with normals n (N,3), linearised in the
    angle of a turn about the points' centroid c; size: the largest of its angle (rad) and
    shift (m). About c, not the camera origin a metre away: there a turn of a few degrees
    carries the object by millimetres that the linearised step does not model (on the
    export's synthetic cat from 10 deg / 30 mm with GT masks, ICP alone 0.87 > 0.97 correct)."""
    c = x.mean(0)
    A = np.concatenate([np.cross(x - c, n), n], 1)
    b = ((p - x) * n).sum(1)
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    dR, _ = cv2.Rodrigues(sol[:3])
    return dR, c - dR @ c + sol[3:], float(np.abs(sol).max())


def refine_icp(s: SurfelTensors, obs: Observation, R: np.ndarray, t: np.ndarray,
               cfg: RefineConfig) -> Refined:
    """R, t (m) moved onto the depth of the masked pixels (without masks: of the current pose's
    silhouette): the median-depth step, then `icp_iterations` of trimmed point-to-plane ICP
    (`point_to_plane_step`); cost: the kept correspondences' RMS distance (m)."""
    t0 = time.perf_counter()
    mask = depth_mask(s, obs, R, t, cfg)
    P = observed_points(obs, mask)
    if len(P) < 10:
        return Refined(R, t, float("nan"), 0, time.perf_counter() - t0)
    t = median_depth_step(s, obs, R, t, mask, cfg)
    tree, cost = s.tree, float("nan")
    follow = not obs.masked
    for k in range(cfg.icp_iterations):
        if follow and k > 0:
            # without masks the points are those inside the current pose's silhouette (one
            # render an iteration): the start's, off by the start's error, holds background
            # and misses object (the export's synthetic cat from 10 deg / 30 mm, ICP alone:
            # 0.77 > 0.87 correct)
            P = observed_points(obs, depth_mask(s, obs, R, t, cfg))
            if len(P) < 10:
                break
        q = (P - t) @ R                               # observed points in the model frame
        d, idx = tree.query(q)
        keep = d < icp_gate_mm(k, cfg) / 1000.0
        if keep.sum() < 10:
            break
        lim = np.quantile(d[keep], cfg.icp_trim)
        keep &= d <= lim
        x = s.opaque[idx[keep]] @ R.T + t             # camera frame
        n = s.normals[idx[keep]] @ R.T
        p = P[keep]
        dR, dt, size = point_to_plane_step(x, n, p)
        R, t = dR @ R, dR @ t + dt
        cost = float(np.sqrt(np.mean(((p - x) * n).sum(1) ** 2)))
        if size < 1e-6:
            break
    return Refined(R, t, cost, 1, time.perf_counter() - t0)
