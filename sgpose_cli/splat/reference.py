"""Reference rasterizer: a vectorised pure-PyTorch pair list, differentiable by autograd.

Semantics of diff-surfel-rasterization's `renderCUDA` (`cuda_rasterizer/forward.cu`; 2DGS paper,
Sec. 4.1-4.2, eqs. 8-10 and 13):
a surfel reaches the pixels of its 3-sigma AABB; at each, the ray meets the splat plane at (u, v)
(homogeneous plane trick), rho = min(u^2 + v^2, 2 |c2d - x|^2) (low-pass max filter), depth is
the intersection's (the centre's when the low-pass wins), alpha = min(0.99, o exp(-rho / 2));
pairs with alpha < 1/255 or depth < near are skipped; surfels are blended front to back in order
of centre depth and a pixel stops before the pair that would bring T below 1e-4.
It runs unchanged on CUDA tensors; the numba kernels in `fast.py` compute the same maps.
"""

from __future__ import annotations

import math

import torch

from sgpose_cli.splat.constants import (ALPHA_THRESHOLD, FAR_N, MAX_ALPHA, MEDIAN_T, NEAR_N,
                                        T_THRESHOLD)
from sgpose_cli.splat.project import Projected

PAIR_CHUNK = 1 << 20  # candidate pairs evaluated at once in the no-grad pre-pass


def eval_pairs(M: torch.Tensor, c2d: torch.Tensor, opac: torch.Tensor, gid: torch.Tensor,
               px: torch.Tensor, py: torch.Tensor, near: float = NEAR_N):
    """alpha, depth, keep mask and (u, v, 3D-branch flag) of (surfel gid, pixel px, py) pairs."""
    m = M[gid]
    mx, my, mw = m[:, 0], m[:, 1], m[:, 2]
    hu = px.unsqueeze(-1) * mw - mx
    hv = py.unsqueeze(-1) * mw - my
    p = torch.linalg.cross(hu, hv, dim=-1)
    pz_ok = p[:, 2] != 0
    pz = torch.where(pz_ok, p[:, 2], torch.ones_like(p[:, 2]))   # double where: no NaN grads
    u = p[:, 0] / pz
    v = p[:, 1] / pz
    rho3d = u * u + v * v
    c = c2d[gid]
    rho2d = 2.0 * ((c[:, 0] - px) ** 2 + (c[:, 1] - py) ** 2)
    use3d = rho3d <= rho2d
    rho = torch.where(use3d, rho3d, rho2d)
    z = torch.where(use3d, u * mw[:, 0] + v * mw[:, 1] + mw[:, 2], mw[:, 2])
    alpha = torch.clamp(opac[gid] * torch.exp(-0.5 * rho), max=MAX_ALPHA)
    keep = pz_ok & (z >= near) & (alpha >= ALPHA_THRESHOLD)
    return alpha, z, keep


@torch.no_grad()
def build_pairs(P: Projected, width: int, height: int, near: float = NEAR_N
                ) -> tuple[torch.Tensor, torch.Tensor]:
    """(pixel id, surfel id) of every kept pair, sorted by pixel then centre depth."""
    dev = P.M.device
    idx = torch.nonzero(P.valid).squeeze(1)
    r = P.rect[idx]
    nx = (r[:, 2] - r[:, 0] + 1).clamp(min=0)
    ny = (r[:, 3] - r[:, 1] + 1).clamp(min=0)
    cnt = nx * ny
    total = int(cnt.sum())
    pix_parts, gid_parts = [], []
    offsets = torch.cumsum(cnt, 0) - cnt
    M, c2d, o = P.M.detach(), P.c2d.detach(), P.opacity.detach()
    for s in range(0, total, PAIR_CHUNK):
        k = torch.arange(s, min(total, s + PAIR_CHUNK), device=dev)
        which = torch.searchsorted(offsets, k, right=True) - 1
        local = k - offsets[which]
        g = idx[which]
        px = r[which, 0] + local % nx[which]
        py = r[which, 1] + local // nx[which]
        _, _, keep = eval_pairs(M, c2d, o, g, px.to(M.dtype), py.to(M.dtype), near)
        pix_parts.append((py * width + px)[keep])
        gid_parts.append(g[keep])
    if not pix_parts:
        e = torch.zeros(0, dtype=torch.int64, device=dev)
        return e, e
    pix = torch.cat(pix_parts)
    gid = torch.cat(gid_parts)
    rank = torch.empty_like(P.depth, dtype=torch.int64)
    rank[torch.argsort(P.depth.detach(), stable=True)] = torch.arange(len(P.depth), device=dev)
    key = pix * max(1, len(P.depth)) + rank[gid]          # one int64 sort: pixel, then depth
    order = torch.argsort(key)
    return pix[order], gid[order]


def _seg_excl(x: torch.Tensor, first: torch.Tensor) -> torch.Tensor:
    """Segmented exclusive prefix sum (float64 scan: no cancellation over millions of pairs)."""
    s = torch.cumsum(x.double(), 0) - x.double()
    return (s - s[first]).to(x.dtype)


def _median_and_peak(pix: torch.Tensor, gid: torch.Tensor, z: torch.Tensor, w: torch.Tensor,
                     alive: torch.Tensor, T: torch.Tensor, HW: int
                     ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per pixel (HW): median depth (the last pair with T > 0.5; differentiable in z), peak
    depth and peak surfel id (the first max-weight pair; -1 / 0 where none) of sorted pairs."""
    K, dt, dev = len(pix), z.dtype, z.device
    ar = torch.arange(K, device=dev)
    with torch.no_grad():
        med_ok = alive & (T > MEDIAN_T)
        med_idx = torch.full((HW,), -1, dtype=torch.int64, device=dev)
        med_idx.scatter_reduce_(0, pix[med_ok], ar[med_ok], reduce="amax")
        wmax = torch.zeros(HW, dtype=dt, device=dev).scatter_reduce(0, pix, w.detach(), "amax")
        is_peak = alive & (w.detach() == wmax[pix]) & (w.detach() > 0)
        peak_idx = torch.full((HW,), K, dtype=torch.int64, device=dev)
        peak_idx.scatter_reduce_(0, pix[is_peak], ar[is_peak], reduce="amin")
        peak_idx[peak_idx == K] = -1
    has_med = med_idx >= 0
    zero = torch.zeros(HW, dtype=dt, device=dev)
    median = torch.where(has_med, z[med_idx.clamp(min=0)], zero) if K else zero
    has_peak = peak_idx >= 0
    peak_depth = torch.zeros(HW, dtype=dt, device=dev)
    peak_depth[has_peak] = z.detach()[peak_idx[has_peak]]
    peak_id = torch.full((HW,), -1, dtype=torch.int64, device=dev)
    peak_id[has_peak] = gid[peak_idx[has_peak]]
    return median, peak_depth, peak_id


def composite(P: Projected, pix: torch.Tensor, gid: torch.Tensor, width: int, height: int,
              near: float = NEAR_N, far: float = FAR_N) -> dict[str, torch.Tensor]:
    """Blend the sorted pairs: per-pixel colour C (no background), A, D, N, distortions, median,
    peak. Differentiable w.r.t. M, c2d, opacity, rgb and normals."""
    HW = width * height
    dt = P.M.dtype
    dev = P.M.device
    px = (pix % width).to(dt)
    py = (pix // width).to(dt)
    alpha, z, _ = eval_pairs(P.M, P.c2d, P.opacity, gid, px, py, near)
    K = len(pix)
    if K:
        _, counts = torch.unique_consecutive(pix, return_counts=True)
        starts = torch.cumsum(counts, 0) - counts
        first = torch.repeat_interleave(starts, counts)
    else:
        first = torch.zeros(0, dtype=torch.int64, device=dev)
    la = torch.log1p(-alpha)
    log_t = _seg_excl(la, first)
    alive = (log_t.detach() + la.detach() >= math.log(T_THRESHOLD))
    T = torch.exp(log_t)
    w = alpha * T * alive.to(dt)

    def acc(vals: torch.Tensor) -> torch.Tensor:
        out = torch.zeros((HW,) + vals.shape[1:], dtype=dt, device=dev)
        return out.index_add(0, pix, vals)

    A = acc(w)
    C = acc(w.unsqueeze(-1) * P.rgb[gid])
    D = acc(w * z)
    N = acc(w.unsqueeze(-1) * P.normal[gid])
    mz = far / (far - near) * (1.0 - near / z)
    a_ex = _seg_excl(w, first)
    m1 = _seg_excl(w * mz, first)
    m2 = _seg_excl(w * mz * mz, first)
    dist = acc(w * (mz * mz * a_ex + m2 - 2.0 * mz * m1))
    z1 = _seg_excl(w * z, first)
    dist_l1 = acc(2.0 * w * (z * a_ex - z1))
    median, peak_depth, peak_id = _median_and_peak(pix, gid, z, w, alive, T, HW)
    n_contrib = acc(alive.to(dt)).to(torch.int64) if K else torch.zeros(HW, dtype=torch.int64)
    shp = (height, width)
    return {"C": C.reshape(*shp, 3), "A": A.reshape(shp), "D": D.reshape(shp),
            "N": N.reshape(*shp, 3), "distortion": dist.reshape(shp),
            "distortion_l1": dist_l1.reshape(shp), "depth_median": median.reshape(shp),
            "depth_peak": peak_depth.reshape(shp), "peak_id": peak_id.reshape(shp),
            "n_contrib": n_contrib.reshape(shp)}
