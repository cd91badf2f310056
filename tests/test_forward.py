"""The compiled forward-only render (`splat.forward`) against `project` and `rasterize_surfels`
(both back ends) and the literal per-pixel loop, map by map, in float64."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch

import splat_bruteforce as bf
from sgpose_cli.splat.forward import SurfelArrays, project_arrays, render_forward
from sgpose_cli.splat.project import project
from sgpose_cli.splat.rasterize import rasterize_surfels
from test_rasterizer import random_scene

MAPS = ("rgb", "alpha", "depth_expected", "depth_median")


def rotated(seed: int, n: int = 40, W: int = 26, H: int = 22):
    """random_scene seen by a turned camera (so that R is not the identity), SH degree 3."""
    means, quats, scales, opac, _, K, _, t, W, H = random_scene(seed, n=n, W=W, H=H)
    R = torch.from_numpy(cv2.Rodrigues(np.array([0.3, -0.2, 0.1]) * (seed + 1))[0])
    g = torch.Generator().manual_seed(seed)
    sh = torch.randn(n, 16, 3, generator=g, dtype=torch.float64) * 0.3
    return means, quats, scales, opac, sh, K, R, t, W, H


def np_(*xs):
    return [x.numpy() for x in xs]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_projection_equals_project(seed):
    """Every per-surfel field of `project` (float64), the integer rects and culling included."""
    means, quats, scales, opac, sh, K, R, t, W, H = rotated(seed)
    means = means.clone()
    means[3, 2] = -3.0                         # behind the camera: culled
    means[5] += torch.tensor([40.0, 0, 0], dtype=means.dtype)   # off screen: culled
    P = project(means, quats, scales, opac, sh, K, R, t, W, H, sh_degree=3)
    Q = project_arrays(SurfelArrays.of(means, quats, scales, opac, sh, 3), *np_(K, R, t), W, H)
    assert not Q["valid"][3] and not Q["valid"][5] and Q["valid"].sum() > 30
    np.testing.assert_array_equal(Q["valid"], P.valid.numpy())
    np.testing.assert_array_equal(Q["rect"], P.rect.numpy())
    for k, ref in (("M", P.M.reshape(-1, 9)), ("c2d", P.c2d), ("normal", P.normal),
                   ("depth", P.depth), ("rgb", P.rgb)):
        v = Q["valid"]
        np.testing.assert_allclose(Q[k][v], ref.numpy()[v], rtol=0, atol=1e-12, err_msg=k)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_maps_equal_bruteforce_and_rasterizer(seed):
    """rgb (over black), alpha, depth_expected and depth_median equal the literal loop's, and
    every returned map equals both back ends of `rasterize_surfels`."""
    means, quats, scales, opac, rgb, K, R, t, W, H = random_scene(seed)
    out = render_forward(SurfelArrays.of(means, quats, scales, opac, rgb), *np_(K, R, t), W, H)
    ref = bf.render(*np_(means, quats, scales, opac, rgb, K, R, t), W, H, np.zeros(3))
    assert ref["A"].max() > 0.5 and (ref["A"] > 0).mean() > 0.3     # the scene is not empty
    tol = dict(rtol=0, atol=1e-9)
    np.testing.assert_allclose(out["rgb"], ref["C"], **tol)
    np.testing.assert_allclose(out["alpha"], ref["A"], **tol)
    np.testing.assert_allclose(out["depth_median"], ref["median"], **tol)
    np.testing.assert_allclose(out["depth_expected"],
                               np.where(ref["A"] > 0, ref["D"] / np.maximum(ref["A"], 1e-300), 0),
                               **tol)
    scene = rotated(seed)
    out = render_forward(SurfelArrays.of(*scene[:5], sh_degree=3), *np_(*scene[5:8]),
                         *scene[8:])
    for backend in ("numba", "torch"):
        r = rasterize_surfels(*scene, sh_degree=3, backend=backend)
        for k in MAPS:
            np.testing.assert_allclose(out[k], r[k].numpy(), rtol=0, atol=1e-12,
                                       err_msg=f"{backend} {k}")


def test_float32_surfels_and_an_edge_on_one():
    """float32 surfels render as `rasterize_surfels` renders them to float32 precision; a
    surfel seen exactly edge-on gives finite maps and stays visible through the low-pass."""
    scene = rotated(4)
    f32 = [x.float() for x in scene[:8]]
    out = render_forward(SurfelArrays.of(*f32[:5], sh_degree=3), *np_(*f32[5:8]), *scene[8:])
    r = rasterize_surfels(*f32, *scene[8:], sh_degree=3)
    for k in ("rgb", "alpha", "depth_expected", "depth_median"):
        np.testing.assert_allclose(out[k], r[k].double().numpy(), rtol=0, atol=2e-4, err_msg=k)
    dt = torch.float64
    q = torch.tensor([[math.cos(math.pi / 4), math.sin(math.pi / 4), 0, 0]], dtype=dt)
    edge = SurfelArrays.of(torch.zeros(1, 3, dtype=dt), q, torch.tensor([[0.05, 0.05]], dtype=dt),
                           torch.tensor([0.9], dtype=dt), torch.tensor([[1.0, 0.5, 0.2]], dtype=dt))
    K = np.array([[100.0, 0, 8], [0, 100.0, 8], [0, 0, 1]])
    out = render_forward(edge, K, np.eye(3), np.array([0, 0, 2.0]), 17, 17)
    assert all(np.isfinite(out[k]).all() for k in MAPS) and out["alpha"].max() > 0


def test_sh_degree_must_match_the_coefficients():
    """A degree whose basis count the colours lack is refused (the compiled loop would read
    past the array)."""
    means, quats, scales, opac, sh, *_ = rotated(0)
    with pytest.raises(ValueError, match="needs 16 coefficients"):
        SurfelArrays.of(means, quats, scales, opac, sh[:, :4], sh_degree=3)
