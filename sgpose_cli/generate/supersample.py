"""Supersampled scene renders: the multi-instance pass at f x the resolution, area-averaged to
the image's pixels, so that synthetic images and masks show each object at the size a camera
sees it.

Why: the rasterizer low-passes every surfel (a Gaussian of sqrt(2)/2 px about its centre, the
2DGS filter), which widens a render's rim by about one pixel of the render. An object Gaussian
trained on upsampled crops (LM-O: 384 px crops of objects 72-279 px wide) has sharp edges at
that resolution; rendered at the image's, the LM-O ape and cat come out 5-7 % larger (linear,
alpha > 0.5, on their own views) than their masks. A pose network trained on such images learns
that an object of a given size in the image is 5-7 % nearer than it is. At 2x the excess is
about 2 %, at 4x 1 % (docs/notes/generate-measurements.md).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from sgpose_cli.geometry.roi import block_mean, upsample_K
from sgpose_cli.splat.instances import render_instances


def pool_depth(depth: np.ndarray, weight: np.ndarray, f: int) -> np.ndarray:
    """Weighted mean of the sub-pixels' depth (0 = none), weighted by their alpha: (H, W, ...),
    0 where no sub-pixel has depth."""
    wgt = np.where(depth > 0, weight, np.float32(0.0))
    num, den = block_mean(wgt * depth, f), block_mean(wgt, f)
    return np.where(den > 0, num / np.maximum(den, 1e-12), np.float32(0.0)).astype(np.float32)


def supersampled(f: int, renderer: Callable = render_instances) -> Callable:
    """A renderer with `render_instances`' arguments and maps that renders at f x the width
    and height and pools: rgb, alpha, share and inst_alpha area-averaged, depth and inst_depth
    alpha-weighted means. f = 1 returns `renderer` itself."""
    if f == 1:
        return renderer

    def render(means, quats, scales, opacities, colors, inst, n_inst, K, width, height,
               **kw) -> dict:
        out = renderer(means, quats, scales, opacities, colors, inst, n_inst,
                       upsample_K(K, f), width * f, height * f, **kw)
        res = {k: block_mean(out[k], f) for k in ("rgb", "alpha", "share", "inst_alpha")}
        res["depth"] = pool_depth(out["depth"], out["alpha"], f)
        res["inst_depth"] = pool_depth(out["inst_depth"], out["inst_alpha"], f)
        res["n_pairs"] = out["n_pairs"]
        return res
    return render
