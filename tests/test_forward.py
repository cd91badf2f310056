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


def _grazing_scene(seed: int, n: int = 60, size: int = 96):
    """Large surfels at every tilt, grazing ones included, filling a size x size camera: rects
    tens of pixels wide, where the row spans matter."""
    g = np.random.default_rng(seed)
    means = g.uniform(-0.3, 0.3, (n, 3))
    means[-4:, 2] = -1.1                       # four large ones 0.4 m from the camera, whose
    means = torch.from_numpy(means)            # cutoff ellipse is a hyperbola in the image
    axis = g.normal(size=(n, 3))
    axis[: n // 4, 2] = 1e-3 * g.normal(size=n // 4)       # a quarter nearly edge-on
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    # the quaternion turning z onto each axis (its normal), about z x axis
    half = np.arccos(np.clip(axis[:, 2], -1, 1)) / 2
    turn = np.cross([0.0, 0.0, 1.0], axis)
    turn /= np.maximum(np.linalg.norm(turn, axis=1, keepdims=True), 1e-12)
    quats = torch.from_numpy(np.hstack([np.cos(half)[:, None], np.sin(half)[:, None] * turn]))
    scales = g.uniform(0.02, 0.15, (n, 2))
    scales[-4:] = 0.3
    scales = torch.from_numpy(scales)
    opac = torch.from_numpy(g.uniform(0.05, 1.0, n))
    rgb = torch.from_numpy(g.uniform(size=(n, 3)))
    K = np.array([[1.2 * size, 0, size / 2 - 0.5], [0, 1.2 * size, size / 2 - 0.5], [0, 0, 1]])
    return SurfelArrays.of(means, quats, scales, opac, rgb), K, np.eye(3), np.array([0, 0, 1.5])


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_row_spans_hold_every_kept_pixel(seed):
    """Every pixel of a rect that passes the pair test lies inside its row's `_row_span`, so
    the maps with spans equal those without them bit for bit (and the spans cut pixels)."""
    from sgpose_cli.splat.constants import ALPHA_THRESHOLD, NEAR_N
    from sgpose_cli.splat.fast import _kept_at, _row_span
    s, K, R, t = _grazing_scene(seed)
    P = project_arrays(s, K, R, t, 96, 96)
    M, c2d, rect = P["M"], P["c2d"], P["rect"]
    inside = outside = 0
    for k in np.flatnonzero(P["valid"]):
        lim = 2.0 * np.log(s.opacity[k] / ALPHA_THRESHOLD)
        m = M[k]
        for yi in range(rect[k, 1], rect[k, 3] + 1):
            y = float(yi)
            hv = (y * m[6] - m[3], y * m[7] - m[4], y * m[8] - m[5])
            xa, xb = _row_span(m[0], m[1], m[2], m[6], m[7], m[8], *hv, c2d[k, 0], c2d[k, 1],
                               y, lim, rect[k, 0], rect[k, 2])
            for xi in range(rect[k, 0], rect[k, 2] + 1):
                kept = _kept_at(m[0], m[1], m[2], m[6], m[7], m[8], *hv, c2d[k, 0], c2d[k, 1],
                                float(xi), y, lim, NEAR_N, s.opacity[k])[0]
                if xa <= xi <= xb:
                    inside += kept
                else:
                    assert not kept, (k, yi, xi)
                    outside += 1
    assert inside > 1000 and outside > 0.2 * inside           # the spans do cut pixels
    with_spans = render_forward(s, K, R, t, 96, 96, span_from=1)
    without = render_forward(s, K, R, t, 96, 96, span_from=10 ** 6)
    assert with_spans["alpha"].max() > 0.5
    for k in MAPS:
        np.testing.assert_array_equal(with_spans[k], without[k], err_msg=k)
