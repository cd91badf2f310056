"""The forward-only multi-instance pass against the PyTorch rasterizer, map by map."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sgpose_cli.splat.instances import render_instances, render_instances_reference
from test_rasterizer import random_scene


def _scene(seed, n_inst):
    means, quats, scales, opac, rgb, K, R, t, W, H = random_scene(seed, n=60)
    cam = means + t                       # camera frame (R = I)
    inst = np.random.default_rng(seed).integers(0, n_inst, len(means))
    return cam, quats, scales, opac, rgb, inst, K, W, H


@pytest.mark.parametrize("seed,n_inst", [(0, 2), (1, 4), (2, 5)])
def test_every_instance_map_equals_the_reference(seed, n_inst):
    cam, quats, scales, opac, rgb, inst, K, W, H = _scene(seed, n_inst)
    fast = render_instances(cam, quats, scales, opac, rgb, inst, n_inst, K, W, H)
    ref = render_instances_reference(cam, quats, scales, opac, rgb, inst, n_inst, K, W, H)
    for k in ("rgb", "alpha", "depth", "share", "inst_alpha", "inst_depth"):
        assert np.allclose(fast[k], ref[k], atol=2e-5), k
    assert fast["n_pairs"] == ref["n_pairs"] > 0
    # the shares add up to the scene's alpha; each instance alone covers at least its share
    assert np.allclose(fast["share"].sum(-1), fast["alpha"], atol=1e-5)
    assert np.all(fast["inst_alpha"] >= fast["share"] - 1e-5)


def test_a_hidden_instance_keeps_its_amodal_silhouette():
    """An opaque surfel in front of another: the back one has no share of the scene where the
    front one covers it, but its own alpha and depth are those of a render alone."""
    means = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 1.5]], dtype=torch.float64)
    quats = torch.tensor([[1.0, 0, 0, 0]] * 2, dtype=torch.float64)
    scales = torch.tensor([[0.2, 0.2], [0.05, 0.05]], dtype=torch.float64)
    opac = torch.tensor([0.99, 0.99], dtype=torch.float64)
    rgb = torch.tensor([[1.0, 0, 0], [0, 1.0, 0]], dtype=torch.float64)
    K = torch.tensor([[40.0, 0, 15.5], [0, 40.0, 15.5], [0, 0, 1]], dtype=torch.float64)
    out = render_instances(means, quats, scales, opac, rgb, np.array([0, 1]), 2, K, 32, 32)
    c = (16, 16)
    assert out["share"][c][1] < 0.02 and out["inst_alpha"][c][1] > 0.8
    assert abs(out["inst_depth"][c][1] - 1.5) < 1e-6 and abs(out["depth"][c] - 1.0) < 1e-6
