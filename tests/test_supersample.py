"""Supersampled scene renders (`generate/supersample.py`): the pooling is exact, and a
supersampled render shows an object at its size where a native-resolution one is a pixel wider
on each side (the rasterizer's low-pass)."""

from __future__ import annotations

import numpy as np
import torch

from sgpose_cli.generate.supersample import pool_depth, supersampled
from sgpose_cli.geometry.camera import project_cam
from sgpose_cli.geometry.roi import block_mean, upsample_K
from sgpose_cli.splat.instances import render_instances, render_instances_reference


def _square(side_m: float = 0.1, z: float = 1.0, n: int = 81, offset=(0.0, 0.0)):
    """Camera-frame surfels tiling a fronto-parallel square (side_m at depth z m), opaque."""
    g = np.linspace(-side_m / 2, side_m / 2, n)
    xy = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2) + np.asarray(offset)
    k = len(xy)
    sigma = side_m / (n - 1) * 0.6
    f32 = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)  # noqa: E731
    return (f32(np.c_[xy, np.full(k, z)]), f32(np.tile([1.0, 0, 0, 0], (k, 1))),
            f32(np.full((k, 2), sigma)), f32(np.full(k, 0.99)), f32(np.full((k, 3), 0.5)),
            np.zeros(k, np.int32), sigma)


def test_block_mean_and_depth_pool_are_block_means():
    rng = np.random.default_rng(0)
    a = rng.random((6, 8, 3)).astype(np.float32)
    assert np.allclose(block_mean(a, 2)[1, 2], a[2:4, 4:6].mean((0, 1)), atol=1e-6)
    assert block_mean(a, 2).dtype == np.float32
    assert block_mean(a.astype(np.float64), 2).dtype == np.float64
    d = np.array([[1.0, 0.0], [3.0, 2.0]], np.float32)
    w = np.array([[1.0, 1.0], [0.5, 0.5]], np.float32)
    # the empty sub-pixel has no weight: (1 * 1 + 0.5 * 3 + 0.5 * 2) / 2
    assert np.isclose(pool_depth(d, w, 2)[0, 0], 3.5 / 2.0)
    assert pool_depth(np.zeros((2, 2), np.float32), w, 2)[0, 0] == 0


def test_upsample_K_keeps_pixel_centres():
    K = np.array([[500.0, 0, 320.0], [0, 500.0, 240.0], [0, 0, 1]])
    p = np.array([[0.02, -0.01, 0.8]])
    u = project_cam(p, K)[0]
    for f in (2, 3, 4):
        uf = project_cam(p, upsample_K(K, f))[0]
        assert np.allclose(uf, f * u + 0.5 * (f - 1))            # block of pixel u's centre
        assert torch.allclose(upsample_K(torch.as_tensor(K), f), torch.as_tensor(upsample_K(K, f)))


def test_a_supersampled_render_has_the_objects_size():
    """A 0.1 m square at 1 m seen at f = 400 px: a camera samples the pixel centres inside its
    alpha-0.5 outline (the outer surfels reach 1.17 sigma past their centres there)."""
    means, quats, scales, opac, cols, inst, sigma = _square()
    K = torch.tensor([[400.0, 0, 31.5], [0, 400.0, 31.5], [0, 0, 1]])
    half = 400 * (0.05 + 1.17 * sigma)
    edge = np.sum(np.abs(np.arange(64) - 31.5) < half)          # pixel centres inside
    side = {}
    for f in (1, 2, 4):
        out = supersampled(f)(means, quats, scales, opac, cols, inst, 1, K, 64, 64)
        side[f] = np.sqrt((out["alpha"] > 0.5).sum())
        assert out["alpha"].shape == (64, 64) and out["inst_alpha"].shape == (64, 64, 1)
        assert np.allclose(out["depth"][out["alpha"] > 0.5], 1.0, atol=1e-4)
    assert side[1] - edge >= 1.5, (side, edge)                  # a pixel on each side
    assert abs(side[4] - edge) <= 0.5, (side, edge)
    assert edge - 0.5 <= side[2] <= side[1], side       # half a pixel of rim left at 2x


def test_supersampling_wraps_the_fast_and_the_reference_pass_alike():
    means, quats, scales, opac, cols, inst, _ = _square(n=21)
    m2, q2, s2, o2, c2, i2, _ = _square(side_m=0.05, z=0.8, n=11, offset=(0.03, 0.0))
    cat = [torch.cat([a, b]) for a, b in ((means, m2), (quats, q2), (scales, s2), (opac, o2),
                                          (cols, c2))]
    inst = np.r_[inst, np.ones(len(i2), np.int32)]
    K = torch.tensor([[400.0, 0, 23.5], [0, 400.0, 23.5], [0, 0, 1]])
    fast = supersampled(2)(*cat, inst, 2, K, 48, 48)
    ref = supersampled(2, render_instances_reference)(*cat, inst, 2, K, 48, 48)
    for k in ("rgb", "alpha", "depth", "share", "inst_alpha", "inst_depth"):
        assert np.allclose(fast[k], ref[k], atol=2e-4), k
    assert supersampled(1) is render_instances
