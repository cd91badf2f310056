"""Forward-only render of several object instances in one depth-sorted pass (numba), for data
generation: no autograd tape, no backward buffers; every map of every instance at once.

Surfels come already in the camera frame (each instance moved by its pose) with per-surfel
colours and an instance index. Along each pixel's depth-ordered pairs (the same pre-pass and
binning as `fast.py`) the kernel composites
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

import numpy as np
import torch
from numba import njit, prange

from sgpose_cli.splat.constants import MEDIAN_T, NEAR_N, T_THRESHOLD
from sgpose_cli.splat.fast import _np, _pair, build_pairs_fast
from sgpose_cli.splat.project import project


@njit(cache=True, parallel=True)
def _forward_instances(start, gids, M, c2d, opac, rgb, inst, W, rgb_out, alpha_out, med_out,
                       share, own_T, own_med, own_on):
    HW = start.shape[0] - 1
    for pix in prange(HW):
        x = float(pix % W)
        y = float(pix // W)
        T = 1.0
        c0 = c1 = c2 = med = 0.0
        joint = True
        for j in range(start[pix], start[pix + 1]):
            k = gids[j]
            i = inst[k]
            if not joint and not own_on[pix, i]:
                continue            # this pair changes no map: skip its geometry
            ok, alpha, z, _, _, _, _, _, _, _, _, _, _ = _pair(M, c2d, opac, k, x, y)
            if joint:
                if T * (1.0 - alpha) < T_THRESHOLD:
                    joint = False
                else:
                    w = alpha * T
                    if T > MEDIAN_T:
                        med = z
                    c0 += w * rgb[k, 0]
                    c1 += w * rgb[k, 1]
                    c2 += w * rgb[k, 2]
                    share[pix, i] += w
                    T *= 1.0 - alpha
            if own_on[pix, i]:
                Ti = own_T[pix, i]
                if Ti * (1.0 - alpha) < T_THRESHOLD:
                    own_on[pix, i] = False
                else:
                    if Ti > MEDIAN_T:
                        own_med[pix, i] = z
                    own_T[pix, i] = Ti * (1.0 - alpha)
        rgb_out[pix, 0] = c0
        rgb_out[pix, 1] = c1
        rgb_out[pix, 2] = c2
        alpha_out[pix] = 1.0 - T
        med_out[pix] = med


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
    start, gids, _ = build_pairs_fast(P, width, height, near)
    HW = width * height
    rgb = np.zeros((HW, 3), np.float32)
    alpha = np.zeros(HW, np.float32)
    med = np.zeros(HW, np.float32)
    share = np.zeros((HW, n_inst), np.float32)
    own_T = np.ones((HW, n_inst), np.float32)
    own_med = np.zeros((HW, n_inst), np.float32)
    own_on = np.ones((HW, n_inst), np.bool_)
    _forward_instances(start, gids, _np(P.M).reshape(-1, 9), _np(P.c2d), _np(P.opacity),
                       _np(P.rgb), np.ascontiguousarray(inst, dtype=np.int32), width, rgb,
                       alpha, med, share, own_T, own_med, own_on)
    return {"rgb": rgb.reshape(height, width, 3), "alpha": alpha.reshape(height, width),
            "depth": med.reshape(height, width), "share": share.reshape(height, width, n_inst),
            "inst_alpha": (1.0 - own_T).reshape(height, width, n_inst),
            "inst_depth": own_med.reshape(height, width, n_inst), "n_pairs": int(start[-1])}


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
