"""Blend weights per surfel and per (pixel, surfel) pair against the rendered maps."""

from __future__ import annotations

import numpy as np
import torch

from sgpose_cli.recon.prune import surfels_to_prune
from sgpose_cli.splat.rasterize import rasterize_surfels
from sgpose_cli.splat.weights import pixel_contributions, surfel_weights
from test_rasterizer import random_scene


def _f32(scene):
    return [x.float() if torch.is_tensor(x) else x for x in scene]


def test_pair_weights_add_up_to_alpha_and_to_the_surfel_weights():
    """Per pixel, the pairs' weights sum to the rendered alpha; per surfel, to surfel_weights
    (autograd's d(sum of colour)/d(colour)); pairs come front to back with ranks 0, 1, ..."""
    means, quats, scales, opac, rgb, K, R, t, W, H = _f32(random_scene(3, n=40))
    out = rasterize_surfels(means, quats, scales, opac, rgb, K, R, t, W, H)
    pairs = pixel_contributions(means, quats, scales, opac, K, R, t, W, H,
                                np.ones((H, W), bool))
    per_pix = np.bincount(pairs["pix"], pairs["weight"], minlength=W * H).reshape(H, W)
    assert np.allclose(per_pix, out["alpha"].numpy(), atol=1e-5)
    per_surfel = np.bincount(pairs["gid"], pairs["weight"], minlength=len(means))
    sw = surfel_weights(means, quats, scales, opac, K, R, t, W, H).numpy()
    assert np.allclose(per_surfel, sw, atol=1e-4) and sw.sum() > 1.0
    first = pairs["rank"] == 0
    assert len(np.unique(pairs["pix"][first])) == first.sum() == len(np.unique(pairs["pix"]))
    one = np.zeros((H, W), bool)
    one[H // 2, W // 2] = True
    sub = pixel_contributions(means, quats, scales, opac, K, R, t, W, H, one)
    assert set(sub["pix"]) <= {H // 2 * W + W // 2}
    assert np.array_equal(sub["gid"], pairs["gid"][pairs["pix"] == H // 2 * W + W // 2])


def test_front_mode_prunes_through_the_peak_only():
    """Two fronto-parallel surfels on one axis: with the back one the peak, 'front' prunes both
    (both exceed the exponent threshold at the centre pixel); with the front one the peak, only
    it; 'peak' takes the peak alone; a pixel whose peak is no listed pair prunes nothing."""
    means = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 1.2]])
    quats = torch.tensor([[1.0, 0, 0, 0]] * 2)
    scales = torch.full((2, 2), 0.05)
    K = torch.tensor([[50.0, 0, 7.0], [0, 50.0, 7.0], [0, 0, 1]])
    R, t, W, H = torch.eye(3), torch.zeros(3), 15, 15
    pix = np.zeros((H, W), bool)
    pix[7, 7] = True
    for opac, want_front in ((torch.tensor([0.2, 0.9]), [0, 1]), (torch.tensor([0.9, 0.2]), [0])):
        out = rasterize_surfels(means, quats, scales, opac, torch.ones(2, 3), K, R, t, W, H)
        peak = out["peak_id"].numpy()
        pairs = pixel_contributions(means, quats, scales, opac, K, R, t, W, H, pix)
        assert surfels_to_prune(peak, pix, pairs, -4.0, "front").tolist() == want_front
        assert surfels_to_prune(peak, pix, None, -4.0, "peak").tolist() == [want_front[-1]]
        assert surfels_to_prune(np.full_like(peak, 5), pix, pairs, -4.0, "front").size == 0
