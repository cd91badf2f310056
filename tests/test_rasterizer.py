"""Surfel rasterizer: both back ends against the literal per-pixel loop, gradients, analytic cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

import splat_bruteforce as bf
from sgpose_cli.splat.rasterize import normal_from_depth, rasterize_surfels

BACKENDS = ["torch", "numba"]


def random_scene(seed: int, n: int = 24, W: int = 20, H: int = 16, dtype=torch.float64):
    """Surfels with sigmas of 0.6-2.4 px spread over the image, 2 m away, random orientations."""
    g = torch.Generator().manual_seed(seed)
    means = torch.randn(n, 3, generator=g, dtype=dtype) * torch.tensor([0.15, 0.12, 0.1],
                                                                        dtype=dtype)
    quats = torch.randn(n, 4, generator=g, dtype=dtype)
    scales = 0.02 + 0.06 * torch.rand(n, 2, generator=g, dtype=dtype)
    opac = 0.05 + 0.9 * torch.rand(n, generator=g, dtype=dtype)
    rgb = torch.rand(n, 3, generator=g, dtype=dtype)
    K = torch.tensor([[60.0, 0, W / 2 - 0.5], [0, 60.0, H / 2 - 0.5], [0, 0, 1]], dtype=dtype)
    R = torch.eye(3, dtype=dtype)
    t = torch.tensor([0.0, 0.0, 2.0], dtype=dtype)
    return means, quats, scales, opac, rgb, K, R, t, W, H


def brute(scene, bg):
    means, quats, scales, opac, rgb, K, R, t, W, H = scene
    return bf.render(*(x.detach().numpy() for x in (means, quats, scales, opac, rgb, K, R, t)),
                     W, H, bg)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_every_map_equals_bruteforce(backend, seed):
    scene = random_scene(seed)
    bg = np.array([0.2, 0.4, 0.6])
    ref = brute(scene, bg)
    out = rasterize_surfels(*scene, background=torch.tensor(bg), backend=backend)
    assert ref["A"].max() > 0.5 and (ref["A"] > 0).mean() > 0.3   # the scene is not empty
    tol = dict(rtol=0, atol=1e-9)
    np.testing.assert_allclose(out["rgb"].numpy(), ref["C"], **tol)
    np.testing.assert_allclose(out["alpha"].numpy(), ref["A"], **tol)
    np.testing.assert_allclose(out["depth_expected"].numpy(),
                               np.where(ref["A"] > 0, ref["D"] / np.maximum(ref["A"], 1e-300), 0),
                               **tol)
    np.testing.assert_allclose(out["normal"].numpy(), ref["N"], **tol)
    np.testing.assert_allclose(out["distortion"].numpy(), ref["dist"], **tol)
    np.testing.assert_allclose(out["distortion_l1"].numpy(), ref["dist_l1"], **tol)
    np.testing.assert_allclose(out["depth_median"].numpy(), ref["median"], **tol)
    np.testing.assert_allclose(out["depth_alpha"].numpy(), ref["A"] * ref["median"], **tol)
    np.testing.assert_allclose(out["depth_peak"].numpy(), ref["peak"], **tol)
    np.testing.assert_array_equal(out["peak_id"].numpy(), ref["peak_id"])


@pytest.mark.parametrize("backend", BACKENDS)
def test_early_stop_and_opaque_stack(backend):
    """Ten opaque fronto-parallel surfels on one ray: T stops before 1e-4, order by depth."""
    n = 10
    dt = torch.float64
    means = torch.stack([torch.zeros(n), torch.zeros(n), torch.linspace(0.5, 0.05, n)], 1).to(dt)
    quats = torch.tensor([[1.0, 0, 0, 0]] * n, dtype=dt)
    scales = torch.full((n, 2), 0.05, dtype=dt)
    opac = torch.full((n,), 0.95, dtype=dt)
    rgb = torch.rand(n, 3, dtype=dt, generator=torch.Generator().manual_seed(0))
    K = torch.tensor([[50.0, 0, 4], [0, 50.0, 4], [0, 0, 1]], dtype=dt)
    scene = (means, quats, scales, opac, rgb, K, torch.eye(3, dtype=dt),
             torch.tensor([0, 0, 1.0], dtype=dt), 9, 9)
    ref = brute(scene, np.zeros(3))
    out = rasterize_surfels(*scene, backend=backend)
    np.testing.assert_allclose(out["rgb"].numpy(), ref["C"], atol=1e-12)
    # alpha 0.95 -> T = 0.05^k: the 3rd surfel would take T to 1.25e-4, the 4th below 1e-4.
    assert int(out["n_contrib"][4, 4]) == 3
    assert out["alpha"][4, 4].item() == pytest.approx(1 - 0.05 ** 3)
    # Front-most surfel is the last in `means` (depth 1.05): it is the peak.
    assert int(out["peak_id"][4, 4]) == n - 1


def test_fronto_parallel_surfel_closed_form():
    """One surfel facing the camera at depth z: alpha = o exp(-r^2 / (2 s^2)) in pixel units,
    depth = z exactly, normal (0,0,-1)."""
    dt = torch.float64
    f, z, s, o = 100.0, 2.0, 0.06, 0.8
    K = torch.tensor([[f, 0, 10], [0, f, 10], [0, 0, 1]], dtype=dt)
    out = rasterize_surfels(torch.tensor([[0.0, 0, 0]], dtype=dt),
                            torch.tensor([[1.0, 0, 0, 0]], dtype=dt),
                            torch.tensor([[s, s]], dtype=dt), torch.tensor([o], dtype=dt),
                            torch.tensor([[1.0, 1, 1]], dtype=dt), K, torch.eye(3, dtype=dt),
                            torch.tensor([0, 0, z], dtype=dt), 21, 21, backend="torch")
    sig_px = f * s / z                                      # 3 px
    for (x, y) in [(10, 10), (12, 10), (13, 14), (10, 16)]:
        r2 = (x - 10) ** 2 + (y - 10) ** 2
        a = o * math.exp(-0.5 * r2 / sig_px ** 2)
        assert out["alpha"][y, x].item() == pytest.approx(a if a >= 1 / 255 else 0, abs=1e-12)
    m = out["alpha"] > 0
    assert torch.allclose(out["depth_expected"][m], torch.tensor(z, dtype=dt))
    nrm = out["normal"][10, 10] / out["alpha"][10, 10]
    assert torch.allclose(nrm, torch.tensor([0, 0, -1.0], dtype=dt))


def test_aabb_contains_sampled_3sigma_ellipse():
    """The 3-sigma box equals the extent of densely sampled boundary points of the projected
    3-sigma ellipse (perspective: not the centre +- 3 projected sigma)."""
    from sgpose_cli.splat.project import project, quat_to_rotmat
    scene = random_scene(4, n=12, W=400, H=400)
    means, quats, scales, opac, rgb, K, R, t, W, H = scene
    P = project(means, quats, scales, torch.ones_like(opac), rgb, K, R, t, W, H)
    th = torch.linspace(0, 2 * math.pi, 20001, dtype=torch.float64)
    Rk = quat_to_rotmat(quats)
    for k in range(len(means)):
        pts = (means[k] + 3 * scales[k, 0] * torch.cos(th)[:, None] * Rk[k, :, 0]
               + 3 * scales[k, 1] * torch.sin(th)[:, None] * Rk[k, :, 1])
        uvw = (K @ (pts @ R.T + t).T).T
        uv = uvw[:, :2] / uvw[:, 2:]
        lo, hi = uv.min(0).values, uv.max(0).values
        c = P.c2d[k]
        half = torch.maximum((hi - lo) / 2, torch.tensor(3 * 0.707106, dtype=torch.float64))
        assert torch.allclose(c, (hi + lo) / 2, atol=1e-4)
        x0, y0, x1, y1 = P.rect[k].tolist()
        assert x0 == max(0, math.ceil(c[0] - half[0] - 1e-9))
        assert x1 == min(W - 1, math.floor(c[0] + half[0] + 1e-9))
        assert y0 == max(0, math.ceil(c[1] - half[1] - 1e-9))


def test_normal_from_depth_tilted_plane():
    """Analytic plane n.X = d: every interior pixel gets n (pointing to the camera)."""
    dt = torch.float64
    n = torch.tensor([0.3, -0.2, -1.0], dtype=dt)
    n = n / n.norm()
    d = -1.5
    K = torch.tensor([[80.0, 0, 15], [0, 90.0, 12], [0, 0, 1]], dtype=dt)
    ys, xs = torch.meshgrid(torch.arange(25, dtype=dt), torch.arange(31, dtype=dt),
                            indexing="ij")
    ray = torch.stack([(xs - 15) / 80, (ys - 12) / 90, torch.ones_like(xs)], -1)
    depth = d / (ray @ n)
    out = normal_from_depth(depth, K)
    assert torch.allclose(out[1:-1, 1:-1], n.expand(23, 29, 3), atol=1e-9)
    assert torch.all(out[0] == 0) and torch.all(out[:, -1] == 0)


@pytest.mark.parametrize("backend", BACKENDS)
def test_edge_on_surfel_gives_no_nan(backend):
    """A surfel seen exactly edge-on (its plane contains the camera centre)."""
    dt = torch.float64
    q = torch.tensor([[math.cos(math.pi / 4), math.sin(math.pi / 4), 0, 0]], dtype=dt)  # 90 deg x
    means = torch.tensor([[0.0, 0.0, 0.0]], dtype=dt, requires_grad=True)
    quats = q.clone().requires_grad_(True)
    scales = torch.tensor([[0.05, 0.05]], dtype=dt, requires_grad=True)
    opac = torch.tensor([0.9], dtype=dt, requires_grad=True)
    rgb = torch.tensor([[1.0, 0.5, 0.2]], dtype=dt, requires_grad=True)
    K = torch.tensor([[100.0, 0, 8], [0, 100.0, 8], [0, 0, 1]], dtype=dt)
    out = rasterize_surfels(means, quats, scales, opac, rgb, K, torch.eye(3, dtype=dt),
                            torch.tensor([0, 0, 2.0], dtype=dt), 17, 17, backend=backend)
    loss = sum(out[k].sum() for k in ("rgb", "alpha", "depth_expected", "distortion",
                                       "depth_median", "normal"))
    loss.backward()
    for k, v in out.items():
        if torch.is_tensor(v) and v.is_floating_point():
            assert torch.isfinite(v).all(), k
    for p in (means, quats, scales, opac, rgb):
        assert torch.isfinite(p.grad).all()
    assert out["alpha"].max() > 0   # the low-pass filter keeps the edge-on surfel visible


MAP_WEIGHTS = {"rgb": 1.0, "alpha": 0.7, "depth_expected": 0.3, "normal": 0.5, "distortion": 50.0,
               "distortion_l1": 2.0, "depth_median": 0.4, "depth_alpha": 0.2,
               "normal_from_depth": 0.1}


def _loss(out, weights, gen):
    tot = 0.0
    for k, wk in weights.items():
        r = torch.rand(out[k].shape, generator=gen, dtype=out[k].dtype)
        tot = tot + wk * (out[k] * r).sum()
    return tot


def _params(scene):
    means, quats, scales, opac, rgb, *rest = scene
    return [x.clone().requires_grad_(True) for x in (means, quats, scales, opac, rgb)], rest


def test_reference_gradcheck_float64():
    """torch.autograd.gradcheck of every differentiable map on a tiny scene."""
    scene = random_scene(5, n=6, W=9, H=8)
    (means, quats, scales, opac, rgb), rest = _params(scene)
    md = torch.zeros(6, 2, dtype=torch.float64, requires_grad=True)

    def f(means, quats, scales, opac, rgb, md):
        out = rasterize_surfels(means, quats, scales, opac, rgb, *rest, backend="torch",
                                means2d=md)
        return _loss(out, MAP_WEIGHTS, torch.Generator().manual_seed(0))

    assert torch.autograd.gradcheck(f, (means, quats, scales, opac, rgb, md), eps=1e-7,
                                    atol=1e-5, rtol=1e-4)


@pytest.mark.parametrize("seed", [0, 3])
def test_fast_gradients_equal_reference(seed):
    """The hand-written backward equals autograd through the reference, parameter by parameter."""
    scene = random_scene(seed, n=40, W=24, H=20)
    grads = []
    for backend in BACKENDS:
        params, rest = _params(scene)
        md = torch.zeros(40, 2, dtype=torch.float64, requires_grad=True)
        out = rasterize_surfels(*params, *rest, backend=backend, means2d=md,
                                background=torch.tensor([0.1, 0.2, 0.3], dtype=torch.float64))
        _loss(out, MAP_WEIGHTS, torch.Generator().manual_seed(1)).backward()
        grads.append([p.grad.clone() for p in params] + [md.grad.clone()])
    for name, a, b in zip(["means", "quats", "scales", "opacities", "colors", "means2d"], *grads):
        assert torch.count_nonzero(a) > 0, name
        assert torch.allclose(a, b, rtol=1e-7, atol=1e-9), (name, (a - b).abs().max())


def test_sh_colours_and_float32_agree():
    """SH degree 3 colours; float32 maps equal float64 ones to float32 precision."""
    from sgpose_cli.splat.sh import eval_sh
    scene = random_scene(6, n=30, W=24, H=20)
    means, quats, scales, opac, rgb, K, R, t, W, H = scene
    g = torch.Generator().manual_seed(2)
    sh = torch.randn(30, 16, 3, generator=g, dtype=torch.float64) * 0.3
    out64 = rasterize_surfels(means, quats, scales, opac, sh, K, R, t, W, H, sh_degree=3)
    cam = -(R.T @ t)
    d = (means - cam) / (means - cam).norm(dim=-1, keepdim=True)
    ref = rasterize_surfels(means, quats, scales, opac, eval_sh(3, sh, d), K, R, t, W, H)
    assert torch.allclose(out64["rgb"], ref["rgb"], atol=1e-12)
    f32 = [x.float() for x in (means, quats, scales, opac, sh, K, R, t)]
    for backend in BACKENDS:
        out32 = rasterize_surfels(*f32[:5], *f32[5:], W, H, sh_degree=3, backend=backend)
        assert out32["rgb"].dtype == torch.float32
        assert torch.allclose(out32["rgb"].double(), out64["rgb"], atol=2e-4)
        assert torch.allclose(out32["depth_expected"].double(), out64["depth_expected"],
                              atol=2e-4)


def test_render_full_bands_equal_one_render():
    scene = random_scene(7, n=60, W=40, H=33)
    one = rasterize_surfels(*scene)
    from sgpose_cli.splat.rasterize import render_full
    banded = render_full(*scene, band=10)
    for k in ("rgb", "alpha", "depth_expected", "depth_median", "distortion", "peak_id",
              "normal_from_depth"):
        assert torch.allclose(one[k].double(), banded[k].double(), atol=1e-12), k
    assert torch.equal(one["visible"], banded["visible"])


def test_fit_target_image_loss_falls():
    """A few hundred Adam steps fit surfels to a target rendered from other surfels."""
    torch.manual_seed(0)
    tgt_scene = random_scene(8, n=60, W=32, H=32, dtype=torch.float32)
    means_t, quats_t, scales_t, opac_t, rgb_t, K, R, t, W, H = tgt_scene
    views = []
    from sgpose_cli.geometry.rotations import axis_angle_matrix
    for ang in (-0.3, 0.0, 0.3):
        Rv = torch.tensor(axis_angle_matrix(ang, [0, 1, 0]), dtype=torch.float32)
        target = rasterize_surfels(means_t, quats_t, scales_t, opac_t, rgb_t, K, Rv, t, W, H)
        views.append((Rv, target["rgb"].detach()))
    g = torch.Generator().manual_seed(9)
    params = {"means": (means_t + 0.05 * torch.randn(60, 3, generator=g)).requires_grad_(),
              "quats": torch.randn(60, 4, generator=g).requires_grad_(),
              "log_scales": torch.full((60, 2), math.log(0.05)).requires_grad_(),
              "logit_o": torch.zeros(60).requires_grad_(),
              "rgb": torch.full((60, 3), 0.5).requires_grad_()}
    opt = torch.optim.Adam(params.values(), lr=0.01)

    def loss_at(i):
        Rv, target = views[i % 3]
        out = rasterize_surfels(params["means"], params["quats"], params["log_scales"].exp(),
                                torch.sigmoid(params["logit_o"]), params["rgb"], K, Rv, t, W, H)
        return (out["rgb"] - target).abs().mean()

    start = sum(loss_at(i).item() for i in range(3)) / 3
    for it in range(300):
        opt.zero_grad()
        loss = loss_at(it)
        loss.backward()
        opt.step()
    end = sum(loss_at(i).item() for i in range(3)) / 3
    assert end < 0.4 * start, (start, end)


def test_fast_interleaved_renders_keep_their_buffers():
    """Two live numba renders (the pooled work buffers) backpropagate as if each ran alone."""
    scenes = [random_scene(s, n=40, W=24, H=20) for s in (0, 3)]
    alone = []
    for sc in scenes:
        params, rest = _params(sc)
        out = rasterize_surfels(*params, *rest, backend="numba")
        _loss(out, MAP_WEIGHTS, torch.Generator().manual_seed(1)).backward()
        alone.append([p.grad.clone() for p in params])
    live = [_params(sc) for sc in scenes]
    outs = [rasterize_surfels(*p, *r, backend="numba") for p, r in live]   # both graphs alive
    for (params, _), out, ref in zip(reversed(live), reversed(outs), reversed(alone)):
        _loss(out, MAP_WEIGHTS, torch.Generator().manual_seed(1)).backward()
        for a, b in zip(params, ref):
            assert torch.equal(a.grad, b)


@pytest.mark.parametrize("backend", BACKENDS)
def test_visible_flags_the_surfels_with_pairs(backend):
    """visible is True exactly for surfels that reach some pixel: one moved off screen is not."""
    means, quats, scales, opac, rgb, K, R, t, W, H = random_scene(2, n=30, W=24, H=20)
    means = means.clone()
    means[7] += torch.tensor([50.0, 0.0, 0.0], dtype=means.dtype)
    out = rasterize_surfels(means, quats, scales, opac, rgb, K, R, t, W, H, backend=backend)
    assert not bool(out["visible"][7])
    ref = rasterize_surfels(means, quats, scales, opac, rgb, K, R, t, W, H, backend="torch")
    assert torch.equal(out["visible"], ref["visible"]) and int(out["visible"].sum()) > 20
