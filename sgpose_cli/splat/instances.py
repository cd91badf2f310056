"""Forward-only render of several object instances in one depth-sorted pass (numba), for data
generation: no autograd tape, no backward buffers; every map of every instance at once.

Surfels come already in the camera frame (each instance moved by its pose) with per-surfel
colours and an instance index. The kernel visits the surfels in centre-depth order and blends
each straight into the pixels of its rect (threads own alternate rows), so every pixel meets
its pairs in the order of `fast.py`'s depth-ordered pair lists, with the same pair test, and
without building them (1280 x 960, three LM-O objects: 2.1M pairs, the maps bit for bit those of
the pair-list kernel it replaced; docs/generate.md). Per pixel it composites
- the scene (every surfel): colour, alpha and median depth (the last pair with T > 0.5), with
  the rasterizer's stop before T < 1e-4;
- each instance's share of the scene's blend weight, sum of w_i over its surfels: the visible
  mask of an instance is where its share is the largest;
- each instance alone (its own transmittance, as if the others were absent): alpha and median
  depth, i.e. its amodal silhouette and surface, with the same stop per instance.
`render_instances_reference` computes the same maps from `rasterize_surfels` (torch back end):
one render per instance alone, and the scene rendered with one-hot instance colours.
"""

from __future__ import annotations

import numba
import numpy as np
import torch
from numba import njit, prange

from sgpose_cli.splat.constants import MEDIAN_T, NEAR_N, T_THRESHOLD
from sgpose_cli.splat.fast import (SPAN_MIN_WIDTH, _alpha, _kept_at, _np, _row_cols,
                                   _surfel_terms, depth_order)
from sgpose_cli.splat.project import project


@njit(cache=True, parallel=True)
def _splat_instances(order, M, c2d, opac, rgb, inst, rect, W, near, nb, span_from, T, joint,
                     rgb_out, med_out, share, own_T, own_med, own_on, kept):
    """Blend the surfels in centre-depth `order` pixel by pixel, thread b owning the rows
    y = b mod nb, so that each pixel meets its pairs in the order of `fast._bin`'s lists: the
    pre-pass's pair test (every candidate, so that kept (nb) counts the pairs), then the
    scene's blend until its stop (joint), and each instance's own until its stop (own_on).
    Rects at least span_from px wide visit each row's `fast._row_span` only: the pixels it
    leaves out fail the pair test, so neither the maps nor kept change."""
    for b in prange(nb):
        n_kept = 0
        for r in range(order.shape[0]):
            k = order[r]
            y_first = rect[k, 1] + (b - rect[k, 1]) % nb
            if y_first > rect[k, 3]:
                continue
            i = inst[k]
            o = opac[k]
            lim, mx0, mx1, mx2, my0, my1, my2, mw0, mw1, mw2, cx, cy = _surfel_terms(M, c2d,
                                                                                     opac, k)
            wide = rect[k, 2] - rect[k, 0] + 1 >= span_from
            for yi in range(y_first, rect[k, 3] + 1, nb):
                y = float(yi)
                hv0, hv1, hv2, xa, xb = _row_cols(mx0, mx1, mx2, my0, my1, my2, mw0, mw1, mw2,
                                                  cx, cy, y, lim, rect[k, 0], rect[k, 2], wide)
                for xi in range(xa, xb + 1):
                    ok, rho, z = _kept_at(mx0, mx1, mx2, mw0, mw1, mw2, hv0, hv1, hv2, cx, cy,
                                          float(xi), y, lim, near, o)
                    if not ok:
                        continue
                    n_kept += 1
                    pix = yi * W + xi
                    if not joint[pix] and not own_on[pix, i]:
                        continue            # this pair changes no map: skip its blending
                    alpha = _alpha(o, rho)
                    if joint[pix]:
                        Tp = T[pix]
                        if Tp * (1.0 - alpha) < T_THRESHOLD:
                            joint[pix] = False
                        else:
                            w = alpha * Tp
                            if Tp > MEDIAN_T:
                                med_out[pix] = z
                            rgb_out[pix, 0] += w * rgb[k, 0]
                            rgb_out[pix, 1] += w * rgb[k, 1]
                            rgb_out[pix, 2] += w * rgb[k, 2]
                            share[pix, i] += w
                            T[pix] = Tp * (1.0 - alpha)
                    if own_on[pix, i]:
                        Ti = own_T[pix, i]
                        if Ti * (1.0 - alpha) < T_THRESHOLD:
                            own_on[pix, i] = False
                        else:
                            if Ti > MEDIAN_T:
                                own_med[pix, i] = z
                            own_T[pix, i] = Ti * (1.0 - alpha)
        kept[b] = n_kept


@torch.no_grad()
def render_instances(means: torch.Tensor, quats: torch.Tensor, scales: torch.Tensor,
                     opacities: torch.Tensor, colors: torch.Tensor, inst: np.ndarray,
                     n_inst: int, K: torch.Tensor, width: int, height: int,
                     near: float = NEAR_N) -> dict[str, np.ndarray]:
    """Render N camera-frame surfels of n_inst instances in one pass.

    Inputs (the caller's units, metres for generation): means (N,3) camera frame; quats (N,4)
    wxyz camera frame; scales (N,2); opacities (N); colors (N,3) RGB; inst (N) int instance
    index in [0, n_inst); K (3,3) OpenCV, integer pixel centres.
    Returns float32 numpy maps: rgb (H,W,3) (no background), alpha (H,W), depth (H,W) the
    scene's median depth (0 where none); share (H,W,n) each instance's summed blend weight in
    the scene; inst_alpha (H,W,n) and inst_depth (H,W,n) each instance rendered alone (median
    depth, 0 where none); n_pairs.
    """
    dt = means.dtype
    P = project(means, quats, scales, opacities, colors, K.to(dt), torch.eye(3, dtype=dt),
                torch.zeros(3, dtype=dt), width, height, near=near)
    order = depth_order(_np(P.depth), _np(P.valid))
    HW = width * height
    # the scene's running sums in float64, as the per-pixel locals of a pair-list forward
    rgb, T, med = np.zeros((HW, 3)), np.ones(HW), np.zeros(HW)
    joint = np.ones(HW, np.bool_)
    share = np.zeros((HW, n_inst), np.float32)
    own_T = np.ones((HW, n_inst), np.float32)
    own_med = np.zeros((HW, n_inst), np.float32)
    own_on = np.ones((HW, n_inst), np.bool_)
    nb = max(1, min(numba.get_num_threads(), height))
    kept = np.zeros(nb, np.int64)
    _splat_instances(order, _np(P.M).reshape(-1, 9), _np(P.c2d), _np(P.opacity), _np(P.rgb),
                     np.ascontiguousarray(inst, dtype=np.int32), _np(P.rect), width,
                     float(near), nb, SPAN_MIN_WIDTH, T, joint, rgb, med, share, own_T, own_med,
                     own_on, kept)
    rgb, alpha, med = rgb.astype(np.float32), (1.0 - T).astype(np.float32), med.astype(np.float32)
    return {"rgb": rgb.reshape(height, width, 3), "alpha": alpha.reshape(height, width),
            "depth": med.reshape(height, width), "share": share.reshape(height, width, n_inst),
            "inst_alpha": (1.0 - own_T).reshape(height, width, n_inst),
            "inst_depth": own_med.reshape(height, width, n_inst), "n_pairs": int(kept.sum())}


@torch.no_grad()
def render_instances_reference(means: torch.Tensor, quats: torch.Tensor, scales: torch.Tensor,
                               opacities: torch.Tensor, colors: torch.Tensor, inst: np.ndarray,
                               n_inst: int, K: torch.Tensor, width: int, height: int,
                               near: float = NEAR_N) -> dict[str, np.ndarray]:
    """The maps of `render_instances` from the PyTorch rasterizer: the scene once, the scene
    with one-hot instance colours (three instances per render), each instance alone."""
    from sgpose_cli.splat.rasterize import rasterize_surfels

    dt = means.dtype
    I3, z3 = torch.eye(3, dtype=dt), torch.zeros(3, dtype=dt)
    K = K.to(dt)

    def run(sel, cols):
        return rasterize_surfels(means[sel], quats[sel], scales[sel], opacities[sel], cols, K,
                                 I3, z3, width, height, near=near, backend="torch")
    every = torch.ones(len(means), dtype=torch.bool)
    scene = run(every, colors)
    it = torch.as_tensor(np.asarray(inst), dtype=torch.int64)
    share = np.zeros((height, width, n_inst), np.float32)
    for i0 in range(0, n_inst, 3):
        onehot = torch.zeros(len(means), 3, dtype=dt)
        for c in range(3):
            onehot[:, c] = (it == i0 + c).to(dt)
        C = run(every, onehot)["rgb"].numpy()
        share[..., i0:i0 + 3] = C[..., :min(3, n_inst - i0)]
    alone = [run(it == i, colors[it == i]) for i in range(n_inst)]
    return {"rgb": scene["rgb"].numpy(), "alpha": scene["alpha"].numpy(),
            "depth": scene["depth_median"].numpy(), "share": share,
            "inst_alpha": np.stack([a["alpha"].numpy() for a in alone], -1),
            "inst_depth": np.stack([a["depth_median"].numpy() for a in alone], -1),
            "n_pairs": int(scene["n_pairs"])}
