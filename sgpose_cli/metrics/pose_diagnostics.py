"""Where a pose network's estimate goes wrong, from one ROI's network outputs and the GT pose
and visible mask (no mesh): the mask, the dense correspondences, the rotation, the centre and
the depth, each on its own."""

from __future__ import annotations

import numpy as np

from sgpose_cli.geometry.camera import project_centre, project_pts
from sgpose_cli.geometry.rotations import geodesic_deg
from sgpose_cli.metrics.masks import mask_iou
from sgpose_cli.pose.geometry import pnp_ransac

DIAGNOSTICS = ("mask_iou", "full_area", "corr_px", "rot_deg", "rot_ransac_deg", "centre_px",
               "depth_mm", "depth_pct")


def sym_rot_err(R: np.ndarray, R_gt: np.ndarray, syms: np.ndarray) -> float:
    """Least rotation error (deg) of R against R_gt S over the symmetries S (S,3,3)."""
    return float(geodesic_deg(R, R_gt @ syms).min())       # broadcasts over the S axis


def roi_diagnostics(f: dict, gt_vis: np.ndarray, K: np.ndarray, R_gt: np.ndarray,
                    t_gt: np.ndarray, syms: np.ndarray, gt_full: np.ndarray | None = None
                    ) -> dict[str, float]:
    """DIAGNOSTICS of one ROI; f: `pose.infer.forward_roi`'s dict (vis (M,M), xyz (M,M,3) m,
    uv (M,M,2) px, R, t m), gt_vis (M,M) bool the GT visible mask in the same ROI, t_gt (3,) m.
    mask_iou of vis > 0.5; full_area the area of the predicted full mask (full > 0.5) over
    gt_full's (M,M bool; nan without it or when it is empty): a silhouette fitted to a mask
    that is a times too large puts the object about sqrt(a) too near; corr_px the median
    distance between each predicted pixel and its predicted model point projected with the GT
    pose, inside both masks; rot_deg (Patch-PnP)
    and rot_ransac_deg (PnP-RANSAC on those correspondences, nan below 6 or without 4 inliers)
    least over the symmetries; centre_px between the projected translations; depth_mm the
    absolute depth error; depth_pct the signed one in % of the GT depth (+: too far), whose
    median over instances is a bias, where depth_mm's mixes bias and spread."""
    pred = f["vis"] > 0.5
    both = pred & gt_vis
    n_full = int(gt_full.sum()) if gt_full is not None else 0
    out = {"mask_iou": mask_iou(pred, gt_vis),
           "full_area": float((f["full"] > 0.5).sum() / n_full) if n_full else float("nan"),
           "corr_px": float("nan"), "rot_deg": sym_rot_err(f["R"], R_gt, syms),
           "rot_ransac_deg": float("nan"),
           "centre_px": float(np.linalg.norm(project_centre(K, f["t"]) - project_centre(K, t_gt))),
           "depth_mm": float(abs(f["t"][2] - t_gt[2]) * 1000.0),
           "depth_pct": float(100.0 * (f["t"][2] - t_gt[2]) / t_gt[2])}
    if both.sum() >= 6:
        xyz, uv = f["xyz"][both], f["uv"][both]
        out["corr_px"] = float(np.median(np.linalg.norm(project_pts(xyz, K, R_gt, t_gt) - uv,
                                                        axis=1)))
        R, _, n = pnp_ransac(xyz, uv, K)
        if n >= 4:
            out["rot_ransac_deg"] = sym_rot_err(R, R_gt, syms)
    return out
