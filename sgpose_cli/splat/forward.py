"""Forward-only render of one object's surfels at many poses (numba, CPU): what render-and-
compare refinement needs, without the autograd tape or PyTorch's per-operation overhead.

The pose-independent part of `project.py` (each surfel's rotation from its quaternion, its
scaled tangent vectors, the opacity-aware cutoff) is computed once per object (`SurfelArrays`);
each render then projects every surfel in one compiled loop (`_project`: the same formulas as
`project.project`, after diff-surfel-rasterization's `compute_transmat` / `compute_aabb`),
evaluates its SH colour along the view ray (`_sh_colours`: `sh.eval_sh`), and blends the
surfels in depth order straight into the maps a comparison reads (`_splat`): no per-pixel pair
lists, no binning, a pixel that has stopped costs one load per later surfel, and a wide rect
is visited only along each row's span where the pair test can pass. The maps
equal `rasterize_surfels`'s (tests compare them with both of its back ends and with the literal
per-pixel loop, in float64).

Why: on the LM-O refinement (about 7,000 surfels, 32-384 px ROIs, 2 cores) the PyTorch
projection took 11 of a render's 27 ms (small tensors, many operations), the pair lists most
of the rest. `_project` and `_sh_colours` run on one thread: for a few thousand surfels a
parallel launch cost more than the loop (in `eval --model --refine` 1.39 against 1.25 s per
instance). Figures: benchmarks/bench_render_forward.py, docs/rasterizer.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
import torch
from numba import njit, prange

from sgpose_cli.splat.constants import (ALPHA_THRESHOLD, FILTER_SIZE, MEDIAN_T, NEAR_N,
                                        SIGMA_CUTOFF, T_THRESHOLD)
from sgpose_cli.splat.fast import (SPAN_MIN_WIDTH, _alpha, _kept_at, _row_cols,
                                   _surfel_terms, depth_order)
from sgpose_cli.splat.project import cutoff_sigmas, quat_to_rotmat
from sgpose_cli.splat.sh import C0, C1, C2, C3


@dataclass
class SurfelArrays:
    """One object's surfels, pose-independent parts (float64, model frame, the caller's units)."""

    means: np.ndarray     # (N,3)
    tu: np.ndarray        # (N,3) first tangent axis times its scale
    tv: np.ndarray        # (N,3) second tangent axis times its scale
    axis: np.ndarray      # (N,3) the surfel's normal axis (flipped toward each camera later)
    opacity: np.ndarray   # (N,)
    cut: np.ndarray       # (N,) opacity-aware cutoff min(3, sqrt(2 ln(255 o))) (sigmas)
    colors: np.ndarray    # (N,B,3) SH coefficients (B = (degree+1)^2), or (N,1,3) RGB
    degree: int           # SH degree; -1 when colors are plain RGB

    @staticmethod
    def of(means: torch.Tensor, quats: torch.Tensor, scales: torch.Tensor,
           opacities: torch.Tensor, colors: torch.Tensor, sh_degree: int | None = None
           ) -> SurfelArrays:
        """The arrays of `rasterize_surfels`'s inputs: colors (N,3) RGB, or SH (N,B,3) with
        sh_degree."""
        f64 = lambda x: np.ascontiguousarray(x.detach().cpu().double().numpy())  # noqa: E731
        Rk = quat_to_rotmat(quats.detach().cpu().double())
        s = scales.detach().cpu().double()
        o = opacities.detach().cpu().double()
        cut = cutoff_sigmas(o)
        cols = colors if sh_degree is not None else colors.reshape(-1, 1, 3)
        if sh_degree is not None and cols.shape[1] != (sh_degree + 1) ** 2:
            # the compiled SH loop does not check bounds: a short array would be read past
            raise ValueError(f"SH degree {sh_degree} needs {(sh_degree + 1) ** 2} coefficients "
                             f"per channel, colors has {cols.shape[1]}")
        return SurfelArrays(f64(means), f64(Rk[:, :, 0] * s[:, 0:1]),
                            f64(Rk[:, :, 1] * s[:, 1:2]), f64(Rk[:, :, 2]), f64(o), f64(cut),
                            f64(cols), -1 if sh_degree is None else int(sh_degree))


@njit(cache=True, inline="always")
def _conic(mx0, mx1, mx2, my0, my1, my2, mw0, mw1, mw2, cutoff):
    """(cx, cy, hx, hy, d): centre and half extents (px) of the projected `cutoff`-sigma circle,
    and the dual conic's d (0: degenerate), as `project._conic_box`."""
    c2 = cutoff * cutoff
    d = c2 * mw0 * mw0 + c2 * mw1 * mw1 - mw2 * mw2
    ds = d if abs(d) > 1e-12 else 1.0
    f0, f2 = c2 / ds, -1.0 / ds
    cx = f0 * mx0 * mw0 + f0 * mx1 * mw1 + f2 * mx2 * mw2
    cy = f0 * my0 * mw0 + f0 * my1 * mw1 + f2 * my2 * mw2
    hx = math.sqrt(max(cx * cx - (f0 * mx0 * mx0 + f0 * mx1 * mx1 + f2 * mx2 * mx2), 1e-4))
    hy = math.sqrt(max(cy * cy - (f0 * my0 * my0 + f0 * my1 * my1 + f2 * my2 * my2), 1e-4))
    return cx, cy, hx, hy, d


@njit(cache=True, inline="always")
def _tmin(a, b):
    """torch.minimum: NaN if either is NaN."""
    return a + b if (a != a or b != b) else min(a, b)


@njit(cache=True, inline="always")
def _tmax(a, b):
    """torch.maximum: NaN if either is NaN."""
    return a + b if (a != a or b != b) else max(a, b)


@njit(cache=True, inline="always")
def _rot(R, x, y, z):
    """R (x, y, z)."""
    return (R[0, 0] * x + R[0, 1] * y + R[0, 2] * z, R[1, 0] * x + R[1, 1] * y + R[1, 2] * z,
            R[2, 0] * x + R[2, 1] * y + R[2, 2] * z)


@njit(cache=True, nogil=True)
def _project(means, tu, tv, axis, opac, cut, K, R, t, W, H, near, M, c2d, normal, depth, rect,
             valid):
    """Per surfel k: M (rows m_x, m_y, m_w of K [R tu | R tv | R p + t]), the low-pass centre
    c2d, the normal flipped toward the camera, the centre's depth, the opacity-aware pixel
    rect (inclusive; 0 0 -1 -1 when culled) and validity, as `project.project`."""
    for k in range(means.shape[0]):
        # camera-frame tangents U = R tu, V = R tv, centre c = R p + t, axis n = R axis
        u0, u1, u2 = _rot(R, tu[k, 0], tu[k, 1], tu[k, 2])
        v0, v1, v2 = _rot(R, tv[k, 0], tv[k, 1], tv[k, 2])
        c0, c1, c2 = _rot(R, means[k, 0], means[k, 1], means[k, 2])
        c0, c1, c2 = c0 + t[0], c1 + t[1], c2 + t[2]
        n0, n1, n2 = _rot(R, axis[k, 0], axis[k, 1], axis[k, 2])
        for i in range(3):
            M[k, 3 * i] = K[i, 0] * u0 + K[i, 1] * u1 + K[i, 2] * u2
            M[k, 3 * i + 1] = K[i, 0] * v0 + K[i, 1] * v1 + K[i, 2] * v2
            M[k, 3 * i + 2] = K[i, 0] * c0 + K[i, 1] * c1 + K[i, 2] * c2
        s = -1.0 if c0 * n0 + c1 * n1 + c2 * n2 > 0 else 1.0
        normal[k, 0], normal[k, 1], normal[k, 2] = s * n0, s * n1, s * n2
        depth[k] = c2
        m = M[k]
        cx, cy, hx3, hy3, d = _conic(m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8],
                                     SIGMA_CUTOFF)
        c2d[k, 0] = cx
        c2d[k, 1] = cy
        tx, ty, hx, hy, _ = _conic(m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7], m[8],
                                   cut[k])
        reach = cut[k] * FILTER_SIZE
        r3x = _tmax(hx3, SIGMA_CUTOFF * FILTER_SIZE)
        r3y = _tmax(hy3, SIGMA_CUTOFF * FILTER_SIZE)
        x0 = _tmax(math.ceil(_tmax(_tmin(tx - hx, cx - reach), cx - r3x)), 0.0)
        x1 = _tmin(math.floor(_tmin(_tmax(tx + hx, cx + reach), cx + r3x)), W - 1.0)
        y0 = _tmax(math.ceil(_tmax(_tmin(ty - hy, cy - reach), cy - r3y)), 0.0)
        y1 = _tmin(math.floor(_tmin(_tmax(ty + hy, cy + reach), cy + r3y)), H - 1.0)
        ok = (np.isfinite(x0) and np.isfinite(x1) and np.isfinite(y0) and np.isfinite(y1)
              and c2 > near and abs(d) > 1e-12 and opac[k] >= ALPHA_THRESHOLD
              and x0 <= x1 and y0 <= y1)
        valid[k] = ok
        if ok:
            rect[k, 0], rect[k, 1], rect[k, 2], rect[k, 3] = int(x0), int(y0), int(x1), int(y1)
        else:
            rect[k, 0], rect[k, 1], rect[k, 2], rect[k, 3] = 0, 0, -1, -1


@njit(cache=True, nogil=True)
def _sh_colours(degree, sh, means, cam, out):
    """rgb = max(SH(dir) + 0.5, 0) along the unit ray from the camera centre to each surfel
    (`sh.eval_sh`); degree -1: sh holds plain RGB."""
    for k in range(means.shape[0]):
        if degree < 0:
            for ch in range(3):
                out[k, ch] = sh[k, 0, ch]
            continue
        x, y, z = means[k, 0] - cam[0], means[k, 1] - cam[1], means[k, 2] - cam[2]
        nr = max(math.sqrt(x * x + y * y + z * z), 1e-12)
        x, y, z = x / nr, y / nr, z / nr
        xx, yy, zz, xy, yz, xz = x * x, y * y, z * z, x * y, y * z, x * z
        for ch in range(3):
            v = C0 * sh[k, 0, ch]
            if degree >= 1:
                v = v - C1 * y * sh[k, 1, ch] + C1 * z * sh[k, 2, ch] - C1 * x * sh[k, 3, ch]
            if degree >= 2:
                v = (v + C2[0] * xy * sh[k, 4, ch] + C2[1] * yz * sh[k, 5, ch]
                     + C2[2] * (2 * zz - xx - yy) * sh[k, 6, ch] + C2[3] * xz * sh[k, 7, ch]
                     + C2[4] * (xx - yy) * sh[k, 8, ch])
            if degree >= 3:
                v = (v + C3[0] * y * (3 * xx - yy) * sh[k, 9, ch] + C3[1] * xy * z * sh[k, 10, ch]
                     + C3[2] * y * (4 * zz - xx - yy) * sh[k, 11, ch]
                     + C3[3] * z * (2 * zz - 3 * xx - 3 * yy) * sh[k, 12, ch]
                     + C3[4] * x * (4 * zz - xx - yy) * sh[k, 13, ch]
                     + C3[5] * z * (xx - yy) * sh[k, 14, ch]
                     + C3[6] * x * (xx - 3 * yy) * sh[k, 15, ch])
            out[k, ch] = max(v + 0.5, 0.0)


@njit(cache=True, parallel=True, nogil=True)
def _splat(order, M, c2d, opac, rgb, rect, W, near, nb, span_from, T, out):
    """Blend the surfels in centre-depth `order` into T (H*W) and out (H*W, 5: premultiplied
    colour, alpha-weighted depth, median depth), pixel by pixel in that order: thread b owns
    the rows y = b mod nb and visits every surfel's rect there, so each pixel sees its pairs in
    the order `fast._bin` would list them, with the pre-pass's pair test and the forward's stop
    before T < 1e-4 (T set to -T: the pixel takes no more pairs). Same arithmetic as
    `fast._prepass` + `fast._forward`, without the pair lists that a backward pass needs;
    rects at least span_from px wide visit each row's `_row_span` only (at 384 px about
    half of a rect's pixels lie outside it)."""
    for b in prange(nb):
        for r in range(order.shape[0]):
            k = order[r]
            y_first = rect[k, 1] + (b - rect[k, 1]) % nb
            if y_first > rect[k, 3]:
                continue
            o = opac[k]
            lim, mx0, mx1, mx2, my0, my1, my2, mw0, mw1, mw2, cx, cy = _surfel_terms(M, c2d,
                                                                                     opac, k)
            c0, c1, c2 = rgb[k, 0], rgb[k, 1], rgb[k, 2]
            wide = rect[k, 2] - rect[k, 0] + 1 >= span_from
            for yi in range(y_first, rect[k, 3] + 1, nb):
                y = float(yi)
                hv0, hv1, hv2, xa, xb = _row_cols(mx0, mx1, mx2, my0, my1, my2, mw0, mw1, mw2,
                                                  cx, cy, y, lim, rect[k, 0], rect[k, 2], wide)
                for xi in range(xa, xb + 1):
                    pix = yi * W + xi
                    Tp = T[pix]
                    if Tp < 0.0:
                        continue                        # stopped
                    ok, rho, z = _kept_at(mx0, mx1, mx2, mw0, mw1, mw2, hv0, hv1, hv2, cx, cy,
                                          float(xi), y, lim, near, o)
                    if not ok:
                        continue
                    alpha = _alpha(o, rho)
                    if Tp * (1.0 - alpha) < T_THRESHOLD:
                        T[pix] = -Tp
                        continue
                    w = alpha * Tp
                    out[pix, 3] += w * z
                    if Tp > MEDIAN_T:
                        out[pix, 4] = z
                    out[pix, 0] += w * c0
                    out[pix, 1] += w * c1
                    out[pix, 2] += w * c2
                    T[pix] = Tp * (1.0 - alpha)


def project_arrays(s: SurfelArrays, K: np.ndarray, R: np.ndarray, t: np.ndarray, width: int,
                   height: int, near: float = NEAR_N) -> dict[str, np.ndarray]:
    """Every surfel projected into one camera (K (3,3) OpenCV, integer pixel centres; world-to-
    camera R (3,3), t (3)): M (N,9), c2d (N,2), normal (N,3), depth (N), rect (N,4) int64,
    valid (N) bool, rgb (N,3), as the fields of `project.Projected`."""
    N = len(s.means)
    K, R = (np.ascontiguousarray(a, np.float64) for a in (K, R))
    t = np.ascontiguousarray(t, np.float64).reshape(3)
    out = {"M": np.empty((N, 9)), "c2d": np.empty((N, 2)), "normal": np.empty((N, 3)),
           "depth": np.empty(N), "rect": np.empty((N, 4), np.int64), "valid": np.empty(N, bool)}
    _project(s.means, s.tu, s.tv, s.axis, s.opacity, s.cut, K, R, t, float(width),
             float(height), float(near), out["M"], out["c2d"], out["normal"], out["depth"],
             out["rect"], out["valid"])
    out["rgb"] = np.empty((N, 3))
    _sh_colours(s.degree, s.colors, s.means, -(R.T @ t), out["rgb"])
    return out


def render_forward(s: SurfelArrays, K: np.ndarray, R: np.ndarray, t: np.ndarray, width: int,
                   height: int, near: float = NEAR_N, span_from: int = SPAN_MIN_WIDTH
                   ) -> dict[str, np.ndarray]:
    """The object at pose (R, t) seen by camera K (3,3), width x height px: float64 maps rgb
    (H,W,3) premultiplied over black, alpha (H,W), depth_expected (H,W; D/A, 0 where A = 0)
    and depth_median (H,W; 0 where none), as `rasterize_surfels` gives them. span_from: rects
    at least this wide (px) visit only each row's span that can pass the pair test
    (`fast._row_span`); the maps are the same for any value, only the time differs."""
    P = project_arrays(s, K, R, t, width, height, near)
    order = depth_order(P["depth"], P["valid"])
    HW = width * height
    T, out = np.ones(HW), np.zeros((HW, 5))
    nb = max(1, min(numba.get_num_threads(), height))
    _splat(order, P["M"], P["c2d"], s.opacity, P["rgb"], P["rect"], width, float(near), nb,
           span_from, T, out)
    A = 1.0 - np.abs(T)
    with np.errstate(divide="ignore", invalid="ignore"):
        dexp = np.where(A > 0, out[:, 3] / np.where(A > 0, A, 1.0), 0.0)
    shp = (height, width)
    return {"rgb": out[:, 0:3].reshape(*shp, 3), "alpha": A.reshape(shp),
            "depth_expected": dexp.reshape(shp), "depth_median": out[:, 4].reshape(shp)}
