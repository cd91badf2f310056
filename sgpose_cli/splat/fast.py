"""Compiled CPU rasterizer (numba): pre-pass, front-to-back forward, back-to-front backward.

Same semantics and maps as `reference.py` (tests compare both with a literal per-pixel loop).
- Pre-pass: surfels in centre-depth order, each tests the pixels of its opacity-aware AABB and
  keeps pairs with alpha >= 1/255 and depth >= near (parallel over surfels); a stable counting
  sort by pixel then gives every pixel its depth-ordered list, with no comparison sort.
- Forward: one pass per pixel, stopping as the CUDA kernel does before T < 1e-4.
- Backward, hand-written: per pixel, a forward sweep stores T, alpha, depth of each blended pair,
  then a back-to-front sweep applies the chain rule to M, the low-pass centre, opacity, colour and
  normal. Threads own interleaved rows and their own gradient buffer (no atomics, deterministic).
Derivation, with w_i = alpha_i T_i and g_w the loss gradient w.r.t. w_i:
  dL/dalpha_k = g_w_k T_k - (sum_{i>k} g_w_i w_i) / (1 - alpha_k);
  the distortion sum_{i, j<i} w_i w_j (m_i - m_j)^2 = 1/2 sum_{i,j} (...) gives
  d/dw_k = m_k^2 A - 2 m_k M1 + M2 and d/dm_k = 2 w_k (m_k A - M1) with whole-pixel sums A, M1, M2.
"""

from __future__ import annotations

import math
import sys

import numba
import numpy as np
import torch
from numba import njit, prange

from sgpose_cli.splat.constants import (ALPHA_THRESHOLD, FAR_N, MAX_ALPHA, MEDIAN_T, NEAR_N,
                                        T_THRESHOLD)
from sgpose_cli.splat.project import Projected

SPAN_MIN_WIDTH = 8
"""Rects this wide (px) or wider visit only each row's span that can pass the pair test
(`_row_span`); narrower ones every pixel: a span costs about as much as a few pixel tests."""

N_OUT = 11  # C(3), A, D, N(3), distortion, distortion_l1, median depth
N_GRAD = 18  # m_x(3), m_y(3), m_w(3), c2d(2), opacity, rgb(3), normal(3)


@njit(cache=True, inline="always")
def _alpha(o, rho):
    """alpha = min(0.99, o exp(-rho/2)) of a pair with opacity o."""
    alpha = o * np.exp(-0.5 * rho)
    return MAX_ALPHA if alpha > MAX_ALPHA else alpha


@njit(cache=True, inline="always")
def _pair(M, c2d, opac, k, x, y):
    """(ok, alpha, z, u, v, use3d, pz, hu(3), hv(3)) of surfel k at pixel (x, y)."""
    mx0, mx1, mx2 = M[k, 0], M[k, 1], M[k, 2]
    my0, my1, my2 = M[k, 3], M[k, 4], M[k, 5]
    mw0, mw1, mw2 = M[k, 6], M[k, 7], M[k, 8]
    hu0, hu1, hu2 = x * mw0 - mx0, x * mw1 - mx1, x * mw2 - mx2
    hv0, hv1, hv2 = y * mw0 - my0, y * mw1 - my1, y * mw2 - my2
    p0 = hu1 * hv2 - hu2 * hv1
    p1 = hu2 * hv0 - hu0 * hv2
    pz = hu0 * hv1 - hu1 * hv0
    if pz == 0.0:
        return False, 0.0, 0.0, 0.0, 0.0, False, 1.0, hu0, hu1, hu2, hv0, hv1, hv2
    u = p0 / pz
    v = p1 / pz
    rho3d = u * u + v * v
    dx = c2d[k, 0] - x
    dy = c2d[k, 1] - y
    rho2d = 2.0 * (dx * dx + dy * dy)
    use3d = rho3d <= rho2d
    if use3d:
        rho = rho3d
        z = u * mw0 + v * mw1 + mw2
    else:
        rho = rho2d
        z = mw2
    return True, _alpha(opac[k], rho), z, u, v, use3d, pz, hu0, hu1, hu2, hv0, hv1, hv2


@njit(cache=True, inline="always")
def _geom(M, c2d, k, x, y):
    """(u, v, use3d, pz, hu(3), hv(3)) of surfel k at pixel (x, y): `_pair` without alpha."""
    mw0, mw1, mw2 = M[k, 6], M[k, 7], M[k, 8]
    hu0, hu1, hu2 = x * mw0 - M[k, 0], x * mw1 - M[k, 1], x * mw2 - M[k, 2]
    hv0, hv1, hv2 = y * mw0 - M[k, 3], y * mw1 - M[k, 4], y * mw2 - M[k, 5]
    pz = hu0 * hv1 - hu1 * hv0
    u = (hu1 * hv2 - hu2 * hv1) / pz
    v = (hu2 * hv0 - hu0 * hv2) / pz
    dx = c2d[k, 0] - x
    dy = c2d[k, 1] - y
    use3d = u * u + v * v <= 2.0 * (dx * dx + dy * dy)
    return u, v, use3d, pz, hu0, hu1, hu2, hv0, hv1, hv2


@njit(cache=True, inline="always")
def _kept_at(mx0, mx1, mx2, mw0, mw1, mw2, hv0, hv1, hv2, cx, cy, x, y, lim, near, o):
    """(kept, rho, z): the pre-pass's pair test at pixel (x, y) of a surfel with rows m_x, m_w
    of M, its row terms hv = y m_w - m_y, low-pass centre (cx, cy) and opacity o: depth >= near
    and alpha = min(0.99, o exp(-rho/2)) >= 1/255, tested as rho <= lim = 2 ln(255 o) (no exp
    per pair) and exactly at the boundary, where the log form can differ in the last ulp; rho
    and z as `_pair` computes them, so a caller that blends needs no second evaluation."""
    hu0, hu1, hu2 = x * mw0 - mx0, x * mw1 - mx1, x * mw2 - mx2
    pz = hu0 * hv1 - hu1 * hv0
    if pz == 0.0:
        return False, 0.0, 0.0
    u = (hu1 * hv2 - hu2 * hv1) / pz
    v = (hu2 * hv0 - hu0 * hv2) / pz
    rho3d = u * u + v * v
    rho2d = 2.0 * ((cx - x) * (cx - x) + (cy - y) * (cy - y))
    if rho3d <= rho2d:
        rho = rho3d
        z = u * mw0 + v * mw1 + mw2
    else:
        rho = rho2d
        z = mw2
    if not (z >= near and rho <= lim):
        return False, rho, z
    a = o * np.exp(-0.5 * rho) if rho > lim - 1e-6 else 1.0
    return a >= ALPHA_THRESHOLD, rho, z


@njit(cache=True, inline="always")
def _row_span(mx0, mx1, mx2, mw0, mw1, mw2, hv0, hv1, hv2, cx, cy, y, lim, x0, x1):
    """(first, last) pixel columns of row y inside [x0, x1] that may pass `_kept_at` (rho <=
    lim): the union of the ray-splat ellipse's chord and the low-pass circle's, widened by a
    pixel for rounding. Along a row, u and v are ratios of linear functions of x with the
    common denominator pz = c x + d, so rho3d <= lim is the quadratic (a1 x + b1)^2 +
    (a2 x + b2)^2 - lim (c x + d)^2 <= 0; where it does not bound an interval in x (its
    leading term not clearly positive: a surfel seen near edge-on) the whole [x0, x1] is
    kept. Pixels outside the span fail the test, so skipping them changes no output."""
    a1, b1 = mw1 * hv2 - mw2 * hv1, mx2 * hv1 - mx1 * hv2
    a2, b2 = mw2 * hv0 - mw0 * hv2, mx0 * hv2 - mx2 * hv0
    c, d = mw0 * hv1 - mw1 * hv0, mx1 * hv0 - mx0 * hv1
    lo, hi = np.inf, -np.inf
    r2 = 0.5 * lim - (cy - y) * (cy - y)                 # the circle rho2d <= lim on this row
    if r2 >= 0.0:
        h = math.sqrt(r2)
        lo, hi = cx - h, cx + h
    qa = a1 * a1 + a2 * a2 - lim * c * c
    scale = a1 * a1 + a2 * a2 + lim * c * c
    if not qa > 1e-6 * scale:
        return x0, x1
    qb = a1 * b1 + a2 * b2 - lim * c * d
    disc = qb * qb - qa * (b1 * b1 + b2 * b2 - lim * d * d)
    if disc >= 0.0:
        h = math.sqrt(disc)
        lo, hi = min(lo, (-qb - h) / qa), max(hi, (-qb + h) / qa)
    if lo != lo or hi != hi:
        return x0, x1                                    # NaN: no claim
    if lo > hi:
        return x0, x0 - 1                                # neither reaches this row
    first = max(float(x0), math.floor(lo) - 1.0)         # clamped before int(): lo may be huge
    last = min(float(x1), math.ceil(hi) + 1.0)
    return int(first), int(last)


@njit(cache=True, inline="always")
def _surfel_terms(M, c2d, opac, k):
    """(lim, m_x(3), m_y(3), m_w(3), cx, cy) of surfel k: the constant terms of its pair test
    (`_kept_at`), read once before its rect's rows (the output arrays may alias M for all the
    compiler knows, so it would load them again at every pixel)."""
    return (2.0 * np.log(opac[k] / ALPHA_THRESHOLD), M[k, 0], M[k, 1], M[k, 2], M[k, 3],
            M[k, 4], M[k, 5], M[k, 6], M[k, 7], M[k, 8], c2d[k, 0], c2d[k, 1])


@njit(cache=True, inline="always")
def _row_cols(mx0, mx1, mx2, my0, my1, my2, mw0, mw1, mw2, cx, cy, y, lim, x0, x1, wide):
    """(hv(3), xa, xb): row y's terms of the pair test and the columns of x0..x1 to test in
    it: its span (`_row_span`) for a wide rect, else all of them."""
    hv0, hv1, hv2 = y * mw0 - my0, y * mw1 - my1, y * mw2 - my2
    if wide:
        x0, x1 = _row_span(mx0, mx1, mx2, mw0, mw1, mw2, hv0, hv1, hv2, cx, cy, y, lim, x0, x1)
    return hv0, hv1, hv2, x0, x1


@njit(cache=True, parallel=True)
def _prepass(M, c2d, opac, rect, order, cand_off, W, near, out_pix, kept):
    """Kept pairs (`_kept_at`) of each surfel (in depth order r) into its candidate slot range
    (the surfel's terms hoisted out of its rect's loops)."""
    for r in prange(order.shape[0]):
        k = order[r]
        base = cand_off[r]
        cnt = 0
        lim, mx0, mx1, mx2, my0, my1, my2, mw0, mw1, mw2, cx, cy = _surfel_terms(M, c2d, opac, k)
        o = opac[k]
        wide = rect[k, 2] - rect[k, 0] + 1 >= SPAN_MIN_WIDTH
        for yi in range(rect[k, 1], rect[k, 3] + 1):
            y = float(yi)
            hv0, hv1, hv2, xa, xb = _row_cols(mx0, mx1, mx2, my0, my1, my2, mw0, mw1, mw2, cx,
                                              cy, y, lim, rect[k, 0], rect[k, 2], wide)
            for xi in range(xa, xb + 1):
                if _kept_at(mx0, mx1, mx2, mw0, mw1, mw2, hv0, hv1, hv2, cx, cy, float(xi), y,
                            lim, near, o)[0]:
                    out_pix[base + cnt] = yi * W + xi
                    cnt += 1
        kept[r] = cnt


@njit(cache=True, parallel=True)
def _bin(out_pix, order, cand_off, kept, counts, offs, start, gids):
    """Stable counting sort of the kept pairs by pixel into start (HW+1) and gids (a surfel id
    per pair); counts and offs are (nc, HW) work arrays.

    The depth-ordered surfels are split into nc contiguous chunks; each chunk counts its pairs
    per pixel, an exclusive scan over (pixel, chunk) gives every chunk its write offsets, and the
    chunks fill in parallel, so each pixel's list keeps the depth order.
    """
    n = order.shape[0]
    nc, HW = counts.shape
    bounds = np.linspace(0, n, nc + 1).astype(np.int64)
    for c in prange(nc):
        counts[c, :] = 0
        for r in range(bounds[c], bounds[c + 1]):
            for j in range(kept[r]):
                counts[c, out_pix[cand_off[r] + j]] += 1
    acc = 0
    for p in range(HW):
        start[p] = acc
        for c in range(nc):
            offs[c, p] = acc
            acc += counts[c, p]
    start[HW] = acc
    for c in prange(nc):
        fill = offs[c]
        for r in range(bounds[c], bounds[c + 1]):
            k = order[r]
            for j in range(kept[r]):
                p = out_pix[cand_off[r] + j]
                gids[fill[p]] = k
                fill[p] += 1


@njit(cache=True, parallel=True)
def _forward(start, gids, M, c2d, opac, rgb, nrm, W, near, far, out, n_contrib, med_j,
             peak_k, peak_z, sT, sA, sZ, sums):
    HW = start.shape[0] - 1
    fm = far / (far - near)
    for pix in prange(HW):
        x = float(pix % W)
        y = float(pix // W)
        T = 1.0
        c0 = c1 = c2 = d = n0 = n1 = n2 = m1 = m2 = dist = z1 = d1 = med = 0.0
        wmax = 0.0
        n = 0
        mj = -1
        for j in range(start[pix], start[pix + 1]):
            k = gids[j]
            ok, alpha, z, _, _, _, _, _, _, _, _, _, _ = _pair(M, c2d, opac, k, x, y)
            if T * (1.0 - alpha) < T_THRESHOLD:
                break
            sT[j] = T
            sA[j] = alpha
            sZ[j] = z
            w = alpha * T
            a_ex = 1.0 - T
            m = fm * (1.0 - near / z)
            dist += (m * m * a_ex + m2 - 2.0 * m * m1) * w
            d1 += 2.0 * w * (z * a_ex - z1)
            d += w * z
            m1 += w * m
            m2 += w * m * m
            z1 += w * z
            if T > MEDIAN_T:
                med = z
                mj = j
            if w > wmax:
                wmax = w
                peak_k[pix] = k
                peak_z[pix] = z
            c0 += w * rgb[k, 0]
            c1 += w * rgb[k, 1]
            c2 += w * rgb[k, 2]
            n0 += w * nrm[k, 0]
            n1 += w * nrm[k, 1]
            n2 += w * nrm[k, 2]
            T *= 1.0 - alpha
            n += 1
        out[pix, 0] = c0
        out[pix, 1] = c1
        out[pix, 2] = c2
        out[pix, 3] = 1.0 - T
        out[pix, 4] = d
        out[pix, 5] = n0
        out[pix, 6] = n1
        out[pix, 7] = n2
        out[pix, 8] = dist
        out[pix, 9] = d1
        out[pix, 10] = med
        n_contrib[pix] = n
        med_j[pix] = mj
        sums[pix, 0] = m1
        sums[pix, 1] = m2


@njit(cache=True, parallel=True)
def _backward(start, gids, M, c2d, opac, rgb, nrm, W, H, near, far, n_contrib, med_j, gout,
              acc, sT, sA, sZ, out, sums):
    """Per-thread gradient buffers acc (nb, N, 18); sT, sA, sZ: the forward's per-pair T,
    alpha, depth; out, sums: its per-pixel maps and the sums M1, M2."""
    nb = acc.shape[0]
    fm = far / (far - near)
    for b in prange(nb):
        for yy in range(b, H, nb):
            y = float(yy)
            for xx in range(W):
                pix = yy * W + xx
                n = n_contrib[pix]
                if n == 0:
                    continue
                x = float(xx)
                s0 = start[pix]
                A = out[pix, 3]
                Z = out[pix, 4]
                M1 = sums[pix, 0]
                M2 = sums[pix, 1]
                g = gout[pix]
                gA, gD, gdist, gd1, gmed = g[3], g[4], g[8], g[9], g[10]
                # Exclusive prefix sums A_k, Z_k are recovered going backwards from the totals.
                a_ex = A
                z_ex = Z
                S = 0.0
                for j in range(s0 + n - 1, s0 - 1, -1):
                    k = gids[j]
                    Tk, alpha, z = sT[j], sA[j], sZ[j]
                    w = alpha * Tk
                    a_ex -= w
                    z_ex -= w * z
                    m = fm * (1.0 - near / z)
                    gw = (g[0] * rgb[k, 0] + g[1] * rgb[k, 1] + g[2] * rgb[k, 2] + gA + gD * z
                          + g[5] * nrm[k, 0] + g[6] * nrm[k, 1] + g[7] * nrm[k, 2]
                          + gdist * (m * m * A - 2.0 * m * M1 + M2)
                          + gd1 * 2.0 * (2.0 * z * a_ex - 2.0 * z_ex + Z - z * A))
                    galpha = gw * Tk - S / (1.0 - alpha)
                    S += gw * w
                    dm = fm * near / (z * z)
                    gz = (gD * w + gdist * 2.0 * w * (m * A - M1) * dm
                          + gd1 * 2.0 * w * (2.0 * a_ex - A + w))
                    if j == med_j[pix]:
                        gz += gmed
                    ab = acc[b, k]
                    ab[12] += g[0] * w
                    ab[13] += g[1] * w
                    ab[14] += g[2] * w
                    ab[15] += g[5] * w
                    ab[16] += g[6] * w
                    ab[17] += g[7] * w
                    u, v, use3d, pz, hu0, hu1, hu2, hv0, hv1, hv2 = _geom(M, c2d, k, x, y)
                    if alpha >= MAX_ALPHA:
                        grho = 0.0   # alpha clamped at 0.99: no gradient to opacity or rho
                    else:
                        ab[11] += galpha * alpha / opac[k]      # d alpha / d o = G
                        grho = galpha * (-0.5 * alpha)
                    if use3d:
                        mw0, mw1 = M[k, 6], M[k, 7]
                        gu = grho * 2.0 * u + gz * mw0
                        gv = grho * 2.0 * v + gz * mw1
                        ab[6] += gz * u
                        ab[7] += gz * v
                        ab[8] += gz
                        gp0 = gu / pz
                        gp1 = gv / pz
                        gp2 = -(gu * u + gv * v) / pz
                        # p = hu x hv: dL/dhu = hv x gp, dL/dhv = gp x hu
                        ghu0 = hv1 * gp2 - hv2 * gp1
                        ghu1 = hv2 * gp0 - hv0 * gp2
                        ghu2 = hv0 * gp1 - hv1 * gp0
                        ghv0 = gp1 * hu2 - gp2 * hu1
                        ghv1 = gp2 * hu0 - gp0 * hu2
                        ghv2 = gp0 * hu1 - gp1 * hu0
                        ab[0] -= ghu0
                        ab[1] -= ghu1
                        ab[2] -= ghu2
                        ab[3] -= ghv0
                        ab[4] -= ghv1
                        ab[5] -= ghv2
                        ab[6] += x * ghu0 + y * ghv0
                        ab[7] += x * ghu1 + y * ghv1
                        ab[8] += x * ghu2 + y * ghv2
                    else:
                        ab[9] += grho * 4.0 * (c2d[k, 0] - x)
                        ab[10] += grho * 4.0 * (c2d[k, 1] - y)
                        ab[8] += gz


def _np(t: torch.Tensor) -> np.ndarray:
    return np.ascontiguousarray(t.detach().cpu().numpy())


# Work buffers kept between calls. The pair arrays of a 384 px LM-O crop are 10-50 MB each;
# above glibc's 32 MB mmap limit a fresh one is new pages that the kernel zero-fills on first
# touch: the eggbox pre-pass took 113 ms on fresh buffers, 26 ms on reused ones
# (docs/rasterizer.md).
_POOL: dict[str, np.ndarray] = {}


def _buffer(key: str, n: int, dtype) -> np.ndarray:
    """An uninitialised (n,) array, from the pool when no earlier result still holds it."""
    buf = _POOL.get(key)
    # references to a free buffer: the pool, `buf` and getrefcount's argument; a view handed
    # out earlier (a torch map, a saved autograd context) adds one through its .base
    if buf is None or buf.dtype != dtype or len(buf) < n or sys.getrefcount(buf) > 3:
        buf = np.empty(max(int(1.25 * n), 1024), dtype)   # room to grow
        _POOL[key] = buf
    return buf[:n]


def depth_order(depth: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """int64 indices of the valid surfels by centre depth (N), ties in index order: the order
    every pixel blends its pairs in."""
    idx = np.flatnonzero(valid)
    d = depth[idx]
    # numpy's stable sort of floats is a timsort, 3-4x slower than its introsort; the two
    # differ only in the order of tied depths (cloned surfels share one), put back in
    # index order after it
    o = np.argsort(d)
    _ties_by_index(d[o], o)
    return idx[o].astype(np.int64)


@njit(cache=True, nogil=True)
def _ties_by_index(ds, o):
    """Sort each run of equal values in ds (sorted) by its entries of o, in place."""
    i, n = 0, ds.shape[0]
    while i < n:
        j = i + 1
        while j < n and ds[j] == ds[i]:
            j += 1
        if j - i > 1:
            o[i:j] = np.sort(o[i:j])
        i = j


def build_pairs_fast(P: Projected, width: int, height: int, near: float = NEAR_N
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(start (HW+1), surfel id per pair, visible (N) bool) with each pixel's pairs in
    centre-depth order; visible: the surfel has at least one pair."""
    M = _np(P.M).reshape(-1, 9)
    order = depth_order(_np(P.depth), _np(P.valid))
    rect = _np(P.rect)
    area = ((rect[order, 2] - rect[order, 0] + 1).clip(0)
            * (rect[order, 3] - rect[order, 1] + 1).clip(0))
    cand_off = np.concatenate([[0], np.cumsum(area)]).astype(np.int64)
    out_pix = _buffer("cand_pix", int(cand_off[-1]), np.int32)
    kept = np.zeros(len(order), np.int64)
    _prepass(M, _np(P.c2d), _np(P.opacity), rect, order, cand_off, width, near, out_pix, kept)
    HW = width * height
    nc = max(1, min(numba.get_num_threads(), len(order)))
    counts = _buffer("bin_counts", nc * HW, np.int64).reshape(nc, HW)
    offs = _buffer("bin_offs", nc * HW, np.int64).reshape(nc, HW)
    start = np.empty(HW + 1, np.int64)
    gids = _buffer("gids", int(kept.sum()), np.int32)
    _bin(out_pix, order, cand_off, kept, counts, offs, start, gids)
    visible = np.zeros(M.shape[0], bool)
    visible[order[kept > 0]] = True
    return start, gids, visible


class _Composite(torch.autograd.Function):
    """Per-pixel maps (H*W, 11) from per-surfel M, c2d, opacity, rgb, normal."""

    @staticmethod
    def forward(ctx, M, c2d, opac, rgb, nrm, start, gids, width, height, near, far):
        HW = width * height
        dt = M.detach().numpy().dtype
        arrs = [_np(x) for x in (M.reshape(-1, 9), c2d, opac, rgb, nrm)]
        out = np.zeros((HW, N_OUT), dt)
        n_contrib = np.zeros(HW, np.int64)
        med_j = np.full(HW, -1, np.int64)
        peak_k = np.full(HW, -1, np.int64)
        peak_z = np.zeros(HW, dt)
        K = len(gids)
        # per-pair T, alpha, depth for the backward: written before they are read
        scratch = tuple(_buffer(f"pair_{c}", K, dt) for c in "TAZ")
        sums = np.zeros((HW, 2), dt)
        _forward(start, gids, *arrs, width, near, far, out, n_contrib, med_j, peak_k, peak_z,
                 *scratch, sums)
        ctx.saved = (arrs, start, gids, width, height, near, far, n_contrib, med_j, scratch,
                     out, sums)
        res = (torch.from_numpy(out), torch.from_numpy(n_contrib), torch.from_numpy(peak_k),
               torch.from_numpy(peak_z))
        ctx.mark_non_differentiable(*res[1:])
        return res

    @staticmethod
    def backward(ctx, gout, *_):
        arrs, start, gids, width, height, near, far, n_contrib, med_j, scratch, out, sums = \
            ctx.saved
        N = arrs[0].shape[0]
        dt = arrs[0].dtype
        nb = max(1, min(numba.get_num_threads(), height))
        acc = np.zeros((nb, N, N_GRAD), dt)
        _backward(start, gids, *arrs, width, height, near, far, n_contrib, med_j,
                  _np(gout).astype(dt), acc, *scratch, out, sums)
        g = torch.from_numpy(acc.sum(0))
        return (g[:, :9].reshape(N, 3, 3), g[:, 9:11], g[:, 11], g[:, 12:15], g[:, 15:18],
                None, None, None, None, None, None)


def composite_fast(P: Projected, width: int, height: int, near: float = NEAR_N,
                   far: float = FAR_N) -> dict[str, torch.Tensor]:
    """The maps of `reference.composite`, from the compiled kernels (CPU tensors)."""
    start, gids, visible = build_pairs_fast(P, width, height, near)
    out, n_contrib, peak_k, peak_z = _Composite.apply(P.M, P.c2d, P.opacity, P.rgb, P.normal,
                                                      start, gids, width, height, near, far)
    shp = (height, width)
    return {"C": out[:, 0:3].reshape(*shp, 3), "A": out[:, 3].reshape(shp),
            "D": out[:, 4].reshape(shp), "N": out[:, 5:8].reshape(*shp, 3),
            "distortion": out[:, 8].reshape(shp), "distortion_l1": out[:, 9].reshape(shp),
            "depth_median": out[:, 10].reshape(shp), "depth_peak": peak_z.reshape(shp),
            "peak_id": peak_k.reshape(shp), "n_contrib": n_contrib.reshape(shp),
            "visible": torch.from_numpy(visible), "n_pairs": len(gids)}
