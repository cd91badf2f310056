"""Colour posteriors: where no mask is given, a soft foreground map of the image from colour
histograms, the region term of PWP3D (Prisacariu & Reid, "PWP3D: Real-time segmentation and
tracking of 3D objects", IJCV 2012) and RBOT (Tjaden et al., "A region-based Gauss-Newton
approach to real-time monocular multiple object tracking", TPAMI 2019).

The foreground histogram comes from the object Gaussian's own rendered colours (fitted to
real photographs of the object, and independent of the pose's error: the image inside the
start's silhouette holds background where the start is off), the background one from a ring
of the image around the ROI, outside the square where the object can be. Per pixel,
P(object | colour) = p_f / (p_f + p_b) with both densities normalised (equal priors), so a
pixel whose colour is as common on the object as around it reads 0.5 and moves no boundary.
A given soft mask (our network's) is fused with the posterior by `fuse`.
"""

from __future__ import annotations

import numpy as np

from sgpose_cli.geometry import roi as groi


def _bin_index(rgb: np.ndarray, bins: int) -> np.ndarray:
    """The histogram cell of each RGB colour in [0, 1] (..., 3) -> (...,) int."""
    q = np.clip((rgb * bins).astype(np.int64), 0, bins - 1)
    return (q[..., 0] * bins + q[..., 1]) * bins + q[..., 2]


def histogram(rgb: np.ndarray, weights: np.ndarray, bins: int) -> np.ndarray:
    """A colour density (bins^3,) summing to 1 of the colours rgb (N,3) in [0, 1] with
    weights (N,); uniform where the weights sum to nothing."""
    h = np.bincount(_bin_index(rgb, bins), weights=weights, minlength=bins ** 3)
    total = h.sum()
    return h / total if total > 0 else np.full(bins ** 3, 1.0 / bins ** 3)


def posterior(image: np.ndarray, fg: np.ndarray, bg: np.ndarray, bins: int,
              floor: float = 0.1) -> np.ndarray:
    """P(object | colour) (H,W) of an RGB image (H,W,3) in [0, 1] from the densities fg and bg
    (bins^3,); `floor` (a share of the uniform density) added to both keeps unseen colours
    near 0.5 rather than at a confident 0 or 1."""
    u = floor / bins ** 3
    idx = _bin_index(image, bins)
    pf, pb = fg[idx] + u, bg[idx] + u
    return pf / (pf + pb)


def background_ring(image: np.ndarray, center: np.ndarray, scale: float, outer: float,
                    size: int) -> tuple[np.ndarray, np.ndarray]:
    """(colours (N,3), weights (N,)) of the image in the ring between the ROI square
    (centre, scale px) and the concentric square `outer` times as wide, sampled on a size x
    size grid; pixels outside the image weigh 0."""
    crop = groi.crop(np.ascontiguousarray(image, np.float32), center, outer * scale, size)
    inside = groi.crop(np.ones(image.shape[:2], np.float32), center, outer * scale, size,
                       nearest=True)
    c = (np.arange(size) + 0.5) / size - 0.5                 # in units of the outer side
    ring = np.maximum(np.abs(c)[:, None], np.abs(c)[None, :]) > 0.5 / outer
    w = (ring * inside).ravel().astype(np.float64)
    return crop.reshape(-1, 3).astype(np.float64), w


def render_colours(rgb: np.ndarray, alpha: np.ndarray, min_alpha: float = 0.9
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(colours (N,3), weights (N,)) of a render's opaque pixels: the premultiplied rgb
    (H,W,3) divided by alpha (H,W) where alpha > min_alpha."""
    m = alpha.ravel() > min_alpha
    a = np.maximum(alpha.ravel()[m], 1e-6)
    return np.clip(rgb.reshape(-1, 3)[m] / a[:, None], 0.0, 1.0), np.ones(int(m.sum()))


def fuse(mask: np.ndarray, post: np.ndarray, eps: float = 1e-3) -> np.ndarray:
    """The fused probability (H,W) of a soft mask (H,W) in [0, 1] and a colour posterior (H,W),
    as two independent pieces of evidence with equal priors: odds(out) = odds(mask) *
    odds(post), so a posterior of 0.5 leaves the mask as it is, and a mask of 0.5 takes the
    posterior. The mask is clipped to [eps, 1 - eps] so that a confident colour can overrule
    it (a sigmoid's 0 or 1 would be final); the posterior has its own floor (`posterior`)."""
    m = np.clip(mask, eps, 1.0 - eps)
    return (m * post / (m * post + (1.0 - m) * (1.0 - post))).astype(np.float32)
