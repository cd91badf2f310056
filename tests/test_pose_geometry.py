"""GDR-Net pose parametrisations: 6D rotations, allocentric <-> egocentric, SITE, ROI crops,
farthest points, PnP-RANSAC."""

from __future__ import annotations

import numpy as np
import torch

from sgpose_cli.geometry import roi as groi
from sgpose_cli.geometry.rotations import random_rotation
from sgpose_cli.geometry.sampling import farthest_points
from sgpose_cli.pose import geometry as pg


def _rots(n, seed=0):
    g = np.random.default_rng(seed)
    return torch.as_tensor(np.stack([random_rotation(g) for _ in range(n)]))


def test_rot6d_round_trip_is_orthonormal_and_continuous():
    R = _rots(50)
    assert torch.allclose(pg.rot6d_to_matrix(pg.matrix_to_rot6d(R)), R, atol=1e-12)
    d6 = torch.randn(200, 6, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    M = pg.rot6d_to_matrix(d6)
    eye = torch.eye(3, dtype=torch.float64).expand(200, 3, 3)
    assert torch.allclose(M.transpose(1, 2) @ M, eye, atol=1e-12)
    assert torch.allclose(torch.linalg.det(M), torch.ones(200, dtype=torch.float64))
    # continuity: a small step in the 6D input moves the rotation a little
    step = pg.rot6d_to_matrix(d6 + 1e-6 * torch.randn_like(d6)) - M
    assert step.abs().max() < 1e-4


def test_allocentric_round_trip_and_meaning():
    R = _rots(20, 2)
    g = np.random.default_rng(3)
    t = torch.as_tensor(np.c_[g.uniform(-0.3, 0.3, (20, 2)), g.uniform(0.5, 1.5, 20)])
    allo = pg.ego_to_allo(R, t)
    assert torch.allclose(pg.allo_to_ego(allo, t), R, atol=1e-12)
    # on the optical axis allocentric and egocentric agree
    t0 = torch.tensor([[0.0, 0.0, 1.0]], dtype=torch.float64)
    assert torch.allclose(pg.ego_to_allo(R[:1], t0), R[:1], atol=1e-12)
    # the ray rotation takes the optical axis to the ray
    z = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    Rr = pg.ray_rotation(t)
    assert torch.allclose(Rr @ z, t / t.norm(dim=1, keepdim=True), atol=1e-12)


def test_site_round_trip():
    K = np.array([[572.4, 0, 325.3], [0, 573.6, 242.0], [0, 0, 1]])
    g = np.random.default_rng(4)
    for _ in range(20):
        t = np.array([*g.uniform(-0.2, 0.2, 2), g.uniform(0.5, 1.5)])
        c, wh, r = g.uniform(100, 500, 2), g.uniform(40, 200, 2), g.uniform(0.2, 1.0)
        s = pg.site_encode(t, K, c, wh, r)
        back = pg.site_decode(torch.as_tensor(s[None]), torch.as_tensor(K[None]),
                              torch.as_tensor(c[None]), torch.as_tensor(wh[None]),
                              torch.as_tensor([r]))
        assert np.allclose(back.numpy()[0], t, atol=1e-12)


def test_roi_crop_maps_the_box_centre_to_the_crop_centre():
    c, s = pg.roi_box(np.array([100, 50, 80, 40]), (640, 480), None)
    assert np.allclose(c, [140, 70]) and s == 120
    M = groi.crop_matrix(c, s, 64)
    assert np.allclose(M @ [140, 70, 1], [32, 32]) and np.allclose(M @ [80, 10, 1], [0, 0])
    img = np.zeros((480, 640), np.uint8)
    img[60:80, 130:150] = 1
    roi = groi.crop(img, c, s, 64, nearest=True)
    ys, xs = np.nonzero(roi)
    assert abs(xs.mean() - 32) < 1.5 and abs(ys.mean() - 32) < 1.5
    g = np.random.default_rng(0)
    cs = [pg.roi_box(np.array([100, 50, 80, 40]), (640, 480), g) for _ in range(200)]
    scales = np.array([x[1] for x in cs])
    assert 90 <= scales.min() and scales.max() <= 150 and scales.std() > 5


def test_farthest_points_spread_over_the_cloud():
    g = np.random.default_rng(5)
    pts = g.normal(size=(2000, 3))
    f = farthest_points(pts, 8)
    d = np.linalg.norm(f[:, None] - f[None], axis=-1)[np.triu_indices(8, 1)]
    rnd = pts[:8]
    dr = np.linalg.norm(rnd[:, None] - rnd[None], axis=-1)[np.triu_indices(8, 1)]
    assert d.min() > dr.min() and len({tuple(p) for p in f}) == 8
    # against a brute force: each next point maximises its distance to start + those taken
    few = pts[:300]
    for start, origin in (("centroid", few.mean(0)),
                          ("box_centre", (few.max(0) + few.min(0)) / 2)):
        f = farthest_points(few, 6, start)
        taken = [origin]
        for p in f:
            dist = np.min([np.linalg.norm(few - q, axis=1) for q in taken], 0)
            assert np.isclose(dist.max(), np.min([np.linalg.norm(p - q) for q in taken]))
            taken.append(p)


def test_pnp_ransac_recovers_a_pose_from_noiseless_correspondences():
    K = np.array([[572.4, 0, 325.3], [0, 573.6, 242.0], [0, 0, 1]])
    g = np.random.default_rng(6)
    R = random_rotation(g)
    t = np.array([0.05, -0.03, 0.8])
    X = g.uniform(-0.05, 0.05, (300, 3))
    P = X @ R.T + t
    uv = (P @ K.T)[:, :2] / P[:, 2:3]
    uv[:30] += g.normal(0, 40, (30, 2))          # 10 % outliers
    Rp, tp, n = pg.pnp_ransac(X, uv, K)
    ang = np.degrees(np.arccos(np.clip((np.trace(Rp.T @ R) - 1) / 2, -1, 1)))
    assert n >= 260 and np.linalg.norm(tp - t) * 1000 < 1.0 and ang < 0.1


def test_a_crop_of_the_roi_window_equals_the_crop_of_the_whole_image():
    """The loader crops ROIs from `roi_window`'s part of each image only: bit for bit the
    same ROI as from the whole image, bilinear and nearest, inside, across and outside the
    border; and the XYZ map of a window is that window of the full map."""
    from sgpose_cli.bop import xyz_crop
    rng = np.random.default_rng(0)
    H, W = 120, 160
    img = rng.random((H, W, 3)).astype(np.float32)
    lab = rng.integers(0, 5, (H, W)).astype(np.uint8)
    for _ in range(300):
        c = rng.uniform([-30, -30], [W + 30, H + 30])
        s = float(rng.uniform(8, 200))
        x0, y0, x1, y1 = groi.roi_window(c, s, W, H)
        assert 0 <= x0 < x1 <= W and 0 <= y0 < y1 <= H
        cw = c - np.array([x0, y0], float)
        assert np.array_equal(groi.crop(img[y0:y1, x0:x1], cw, s, 64), groi.crop(img, c, s, 64))
        assert np.array_equal(groi.crop(lab[y0:y1, x0:x1], cw, s, 16, nearest=True),
                              groi.crop(lab, c, s, 16, nearest=True))
    crop = {"xyz_crop": rng.random((30, 40, 3)).astype(np.float16), "xyxy": [50, 20, 89, 49]}
    full = xyz_crop.full_map(crop, H, W)
    for x0, y0, x1, y1 in ((0, 0, W, H), (60, 25, 70, 40), (0, 0, 55, 22), (100, 60, 160, 120),
                           (85, 45, 130, 90)):
        win = xyz_crop.full_map(crop, y1 - y0, x1 - x0, origin=(x0, y0))
        assert np.array_equal(win, full[y0:y1, x0:x1])


def test_roi_bound_holds_every_roi_window_the_zoom_in_draws():
    """The loader keeps `roi_bound`'s window per instance: every augmented ROI's window
    (`roi_box` draws, `roi_window`) lies inside it, at the image borders too."""
    rng = np.random.default_rng(1)
    W, H = 640, 480
    for _ in range(400):
        w, h = rng.uniform(5, 400, 2)
        box = np.array([rng.uniform(-50, W - 5), rng.uniform(-50, H - 5), w, h])
        from sgpose_cli.geometry.camera import clip_xywh
        box = clip_xywh(box, W, H)
        b0, b1, b2, b3 = pg.roi_bound(box, (W, H))
        assert 0 <= b0 < b2 <= W and 0 <= b1 < b3 <= H
        for r in (None, *(rng for _ in range(20))):
            c, s = pg.roi_box(box, (W, H), r)
            x0, y0, x1, y1 = groi.roi_window(c, s, W, H)
            assert b0 <= x0 and b1 <= y0 and x1 <= b2 and y1 <= b3, (box, c, s)


def test_the_chordal_mean_is_the_frobenius_minimiser():
    """rotation_mean: a rotation; symmetric perturbations R0 exp(+-w) average to R0 exactly;
    no nearby rotation has a smaller sum of squared Frobenius distances (brute force)."""
    from sgpose_cli.geometry.rotations import axis_angle_matrix, geodesic_deg, rotation_mean

    g = np.random.default_rng(3)
    R0 = random_rotation(g)
    pairs = []
    for _ in range(4):
        a, ang = g.normal(size=3), g.uniform(0.05, 0.6)
        pairs += [R0 @ axis_angle_matrix(ang, a), R0 @ axis_angle_matrix(-ang, a)]
    np.testing.assert_allclose(rotation_mean(np.stack(pairs)), R0, atol=1e-12)
    Rs = np.stack([R0 @ axis_angle_matrix(g.uniform(0, 0.8), g.normal(size=3))
                   for _ in range(7)])
    M = rotation_mean(Rs)
    np.testing.assert_allclose(M @ M.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(M) > 0
    cost = lambda R: float(((Rs - R) ** 2).sum())          # noqa: E731
    for _ in range(200):
        P = M @ axis_angle_matrix(g.uniform(1e-4, 0.05), g.normal(size=3))
        assert cost(P) > cost(M)
    assert geodesic_deg(M, R0) < 25.0


def test_the_tta_grid_is_the_plain_roi_then_draws_within_the_training_zoom():
    box, im = np.array([100.0, 60.0, 80.0, 40.0]), (640, 480)
    grid = pg.roi_grid(box, im)
    c0, s0 = pg.roi_box(box, im, None)
    assert len(grid) == len(pg.TTA_SHIFTS) ** 2 * len(pg.TTA_SCALES) == 27
    np.testing.assert_array_equal(grid[0][0], c0)
    assert grid[0][1] == s0
    assert len({(float(c[0]), float(c[1]), s) for c, s in grid}) == 27
    for c, s in grid:
        off = (c - c0) / box[2:]
        assert np.all(np.abs(off) <= pg.ZOOM_SHIFT + 1e-12)
        assert abs(s / s0 - 1) <= pg.ZOOM_SCALE + 1e-12
    big = pg.roi_grid(np.array([0.0, 0.0, 600.0, 470.0]), im)   # the side capped at the image's
    assert max(s for _, s in big) == 640.0
