"""Online floater pruning from alpha-blended vs peak depth (paper: "Geometric-consistency Guided
Online Pruning"; SparseGS `train.py` prune_floaters).

Per given view, over pixels with alpha > 0.5 where both depths exist:
  diff = (d_a - d_peak) / (d_a + max(min d_a, mean d_a - 3 std d_a)),
with d_a = d^alpha / A (the surface depth of the paper's alpha-blended depth). diff > 0 means the
dominant surfel sits in front of the surface: the candidate region is diff above its
`percentile` (SparseGS: 80-98 from a dip test; a fixed percentile here). Pruned: the peak
surfel of each candidate pixel (default), or SparseGS's rule: the surfels from the first
contributor through the peak whose exponent -rho/2 > power_thresh (-4, i.e. G > e^-4).

Interior pruning (this project's, not the paper's; docs/reconstruct.md "Interior pruning"):
surfels whose centre lies behind the model's own rendered surface (median depth) in every given
view that sees it over the object, by more than a tolerance.
"""

from __future__ import annotations

import numpy as np

from sgpose_cli.geometry.camera import nearest_pixels


def floater_pixels(depth_alpha: np.ndarray, alpha: np.ndarray, depth_peak: np.ndarray,
                   percentile: float) -> np.ndarray:
    """Boolean map of the pruning candidate region of one view."""
    valid = (alpha > 0.5) & (depth_alpha > 0) & (depth_peak > 0)
    out = np.zeros_like(valid)
    if valid.sum() < 10:
        return out
    da = depth_alpha[valid] / alpha[valid]
    off = max(da.min(), da.mean() - 3 * da.std())
    diff = (da - depth_peak[valid]) / (da + off)
    pos = diff[diff > 0]
    if len(pos) == 0:
        return out
    thr = np.percentile(pos, percentile)
    sel = np.zeros(valid.sum(), bool)
    sel[diff > thr] = True
    out[valid] = sel
    return out


def surfels_to_prune(peak_id: np.ndarray, pixels: np.ndarray,
                     pairs: dict[str, np.ndarray] | None = None, power_thresh: float = -4.0,
                     mode: str = "peak") -> np.ndarray:
    """Surfels to remove: the peak surfel of each candidate pixel ("peak", the paper's reading:
    the peak's opacity guides the pruning), or every surfel from the first contributor through
    the peak whose exponent exceeds `power_thresh` ("front", SparseGS; `pairs` are the
    candidate pixels' `splat.weights.pixel_contributions`)."""
    if mode == "peak":
        ids = peak_id.reshape(-1)[pixels.reshape(-1)]
        return np.unique(ids[ids >= 0])
    if pairs is None or not len(pairs["gid"]):
        return np.zeros(0, np.int64)
    pix, gid, rank = pairs["pix"], pairs["gid"], pairs["rank"]
    peak_rank = np.full(peak_id.size, np.iinfo(np.int64).max)
    hit = gid == peak_id.reshape(-1)[pix]
    np.minimum.at(peak_rank, pix[hit], rank[hit])     # the first pair that is the peak
    peak_rank[peak_rank == np.iinfo(np.int64).max] = -1   # pixels without it keep nothing
    upto = rank <= peak_rank[pix]
    return np.unique(gid[upto & (pairs["power"] > power_thresh)])


def interior_clearance(means: np.ndarray, cams: list[tuple[np.ndarray, np.ndarray, np.ndarray,
                                                            np.ndarray, np.ndarray]]
                       ) -> np.ndarray:
    """(N,) how far (m) each centre lies behind the rendered surface in the given view where it
    lies least behind it, over the views where it projects onto the rendered object; -inf where
    it projects onto it in none. A camera is (K, R, t (m), alpha (h,w), median depth (h,w)); the
    rendered object is alpha > 0.5, its surface the median depth (integer pixel centres)."""
    out = np.full(len(means), np.inf)
    over_any = np.zeros(len(means), bool)
    for K, R, t, alpha, dmed in cams:
        h, w = alpha.shape
        ok, u, v, z = nearest_pixels(means, K, R, t, w, h)
        i = np.flatnonzero(ok)
        i = i[alpha[v[i], u[i]] > 0.5]
        over_any[i] = True
        out[i] = np.minimum(out[i], z[i] - dmed[v[i], u[i]])
    out[~over_any] = -np.inf
    return out


def interior_surfels(clearance: np.ndarray, tol: float, max_share: float = 1.0) -> np.ndarray:
    """(N,) bool: centres more than `tol` (m) behind the rendered surface in every view that
    sees them over the object (interior_clearance); at most max_share of them, deepest first."""
    doomed = clearance > tol
    cap = int(max_share * len(clearance))
    if doomed.sum() > cap:
        order = np.argsort(-clearance, kind="stable")[:cap]
        doomed = np.zeros_like(doomed)
        doomed[order] = True
    return doomed
