"""The package's one copy of each geometric convention, checked where former copies disagreed:
the symmetry set against bop_toolkit's composition, ROI and resize intrinsics against warping a
full render (and against the half-pixel-shifted convention), the box converters, the empty-mask
IoU, and the XYZ-crop reader under both numpy spellings and against a pickle that runs code."""

from __future__ import annotations

import pickle

import cv2
import numpy as np
import pytest
import torch

from sgpose_cli.bop import xyz_crop
from sgpose_cli.errors import InvalidInputError
from sgpose_cli.geometry import roi as groi
from sgpose_cli.geometry.camera import (EMPTY_BOX, bbox_from_mask, box_iou_xywh, clip_xywh,
                                        mask_box_xyxy, project_centre, project_pts,
                                        xywh_to_xyxy, xyxy_to_xywh)
from sgpose_cli.geometry.rotations import axis_angle_matrix, geodesic_deg
from sgpose_cli.geometry.symmetry import (TRAIN_SYM_DISC_STEP, symmetry_rotations,
                                          symmetry_transformations)
from sgpose_cli.metrics.masks import mask_iou
from sgpose_cli.splat.rasterize import rasterize_surfels

FLIP_X = axis_angle_matrix(np.pi, np.array([1.0, 0, 0]))


def _can_info() -> dict:
    """A can: continuous about z and a flip about x (top and bottom alike)."""
    T = np.eye(4)
    T[:3, :3] = FLIP_X
    return {"diameter": 100.0,
            "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}],
            "symmetries_discrete": [T.reshape(-1).tolist()]}


def test_symmetry_rotations_compose_the_continuous_and_discrete_sets_as_bop_toolkit():
    info = _can_info()
    Rs = symmetry_rotations(info, TRAIN_SYM_DISC_STEP)
    assert Rs.shape == (2 * 36, 3, 3) and np.allclose(Rs[0], np.eye(3))
    ref = np.stack([s["R"] for s in symmetry_transformations(info, TRAIN_SYM_DISC_STEP)])
    assert np.array_equal(Rs, ref)
    # the composed elements (a turn about z after the flip) are in the set: the former
    # training set (identity, the flip, the 35 turns alone) missed them
    composed = axis_angle_matrix(np.radians(30), np.array([0, 0, 1.0])) @ FLIP_X
    assert geodesic_deg(composed, Rs).min() < 1e-4
    z = np.array([0, 0, 1.0])
    former = np.stack([np.eye(3), FLIP_X] + [axis_angle_matrix(np.radians(a), z)
                                             for a in range(10, 360, 10)])
    assert geodesic_deg(composed, former).min() > 20
    # a group: every product of two elements is an element (up to the 10 deg sampling)
    for a in Rs[::7]:
        for b in Rs[::11]:
            assert geodesic_deg(a @ b, Rs).min() < 1e-4      # acos near 1
    # evaluation's set is the same group, sampled at bop_toolkit's step
    ev = symmetry_rotations(info)
    assert len(ev) == 2 * int(np.ceil(np.pi / 0.01))
    assert max(geodesic_deg(r, ev).min() for r in Rs) < 0.6


def test_discrete_only_symmetries_are_the_identity_and_the_listed_ones():
    T = np.eye(4)
    T[:3, :3] = axis_angle_matrix(np.pi, np.array([0, 0, 1.0]))
    Rs = symmetry_rotations({"symmetries_discrete": [T.reshape(-1).tolist()]},
                            TRAIN_SYM_DISC_STEP)
    assert np.array_equal(Rs, np.stack([np.eye(3), T[:3, :3]]))
    assert np.array_equal(symmetry_rotations({}), np.eye(3)[None])


def _blobs(dtype=torch.float64):
    """A few smooth surfels 1 m in front of the camera, within 40 px of the optical axis
    (sigmas of 3-5 px)."""
    g = torch.Generator().manual_seed(4)
    n = 6
    means = torch.cat([0.025 * torch.randn(n, 2, generator=g, dtype=dtype).clamp(-1.5, 1.5),
                       1.0 + 0.05 * torch.rand(n, 1, generator=g, dtype=dtype)], 1)
    quats = torch.tensor([[1.0, 0, 0, 0]], dtype=dtype).repeat(n, 1)
    scales = 0.006 + 0.004 * torch.rand(n, 2, generator=g, dtype=dtype)
    opac = torch.full((n,), 0.8, dtype=dtype)
    rgb = torch.rand(n, 3, generator=g, dtype=dtype)
    return means, quats, scales, opac, rgb


def _render(K: np.ndarray, w: int, h: int) -> np.ndarray:
    out = rasterize_surfels(*_blobs(), torch.as_tensor(K), torch.eye(3, dtype=torch.float64),
                            torch.zeros(3, dtype=torch.float64), w, h)
    return torch.cat([out["rgb"], out["alpha"][..., None]], -1).numpy()


K_FULL = np.array([[520.0, 0, 79.5], [0, 520.0, 59.5], [0, 0, 1]])


def _centroid(alpha: np.ndarray) -> np.ndarray:
    ys, xs = np.mgrid[0:alpha.shape[0], 0:alpha.shape[1]]
    return np.array([(xs * alpha).sum(), (ys * alpha).sum()]) / alpha.sum()


def test_roi_K_render_equals_the_crop_of_a_full_render():
    full = _render(K_FULL, 160, 120)
    c, s, out = np.array([80.3, 59.1]), 96.0, 192           # zoom 2, fractional centre
    crop = groi.crop(full.astype(np.float32), c, s, out)
    direct = _render(groi.roi_K(K_FULL, c, s, out), out, out)
    assert np.abs(direct - crop)[4:-4, 4:-4].max() < 0.02
    assert np.abs(_centroid(direct[..., 3]) - _centroid(crop[..., 3])).max() < 0.05
    shifted = groi.roi_K(K_FULL, c, s, out)
    shifted[:2, 2] += 0.5 * out / s - 0.5                   # the half-pixel-centre variant
    moved = _centroid(_render(shifted, out, out)[..., 3]) - _centroid(crop[..., 3])
    assert np.allclose(moved, 0.5 * out / s - 0.5, atol=0.05)   # 0.57 px off


def test_resize_matrix_matches_cv2_resize_of_a_window():
    full = _render(K_FULL, 160, 120)
    x0, y0, side, size = 40, 20, 80, 125                     # upsampled by 1.5625
    win = full[y0:y0 + side, x0:x0 + side].astype(np.float32)
    up = cv2.resize(win, (size, size), interpolation=cv2.INTER_LINEAR)
    K = groi.warp_K(K_FULL, groi.resize_matrix(x0, y0, size / side))
    direct = _render(K, size, size)
    assert np.abs(direct - up)[4:-4, 4:-4].max() < 0.02
    assert np.abs(_centroid(direct[..., 3]) - _centroid(up[..., 3])).max() < 0.05
    # a plain scaling of the window's K (no half-pixel terms) is 0.5 (s - 1) px off
    s = size / side
    naive = groi.warp_K(groi.window_K(K_FULL, x0, y0), [[s, 0, 0], [0, s, 0]])
    moved = _centroid(_render(naive, size, size)[..., 3]) - _centroid(up[..., 3])
    assert np.allclose(moved, -0.5 * (s - 1), atol=0.05)
    Kw = groi.window_K(K_FULL, x0, y0)
    assert np.allclose(_render(Kw, side, side), full[y0:y0 + side, x0:x0 + side], atol=1e-12)
    Kt = groi.window_K(torch.as_tensor(K_FULL), x0, y0)
    assert isinstance(Kt, torch.Tensor) and np.array_equal(Kt.numpy(), Kw)


def test_roi_K_projects_as_the_crop_maps_pixels():
    rng = np.random.default_rng(1)
    pts = rng.uniform(-0.1, 0.1, (20, 3)) + [0, 0, 0.8]
    c, s, out = np.array([300.2, 211.7]), 143.0, 64
    K = np.array([[572.4, 0, 325.3], [0, 573.6, 242.0], [0, 0, 1]])
    uv = project_pts(pts, K, np.eye(3), np.zeros(3))
    M = groi.crop_matrix(c, s, out)
    uv_roi = project_pts(pts, groi.roi_K(K, c, s, out), np.eye(3), np.zeros(3))
    assert np.allclose(uv_roi, uv @ M[:, :2].T + M[:, 2], atol=1e-9)
    assert np.allclose(project_centre(K, pts[0]), uv[0])


def test_box_converters_and_the_empty_sentinel():
    m = np.zeros((30, 40), bool)
    assert mask_box_xyxy(m) == EMPTY_BOX and bbox_from_mask(m) == EMPTY_BOX
    m[5:9, 12:20] = True
    assert mask_box_xyxy(m) == [12, 5, 19, 8]
    assert bbox_from_mask(m) == [12, 5, 7, 3]              # bop_toolkit: w = max - min
    assert bbox_from_mask(m, (-100, 10)) == [-88, 15, 7, 3]   # a window beyond the border
    assert xywh_to_xyxy(xyxy_to_xywh([12, 5, 19, 8])) == [12, 5, 19, 8]
    assert xyxy_to_xywh(EMPTY_BOX) == EMPTY_BOX and xywh_to_xyxy(EMPTY_BOX) == EMPTY_BOX
    assert np.array_equal(clip_xywh([-5, 10, 30, 400], 40, 30), [0, 10, 25, 19])
    assert box_iou_xywh([0, 0, 10, 10], [5, 0, 10, 10]) == pytest.approx(50 / 150)


def test_mask_iou_of_two_empty_masks_is_one_everywhere_it_is_used():
    from sgpose_cli.metrics.pose_diagnostics import roi_diagnostics

    e = np.zeros((8, 8), bool)
    a = e.copy()
    a[2:4, 2:6] = True
    assert mask_iou(e, e) == 1.0 and mask_iou(a, e) == 0.0 and mask_iou(a, a) == 1.0
    assert mask_iou(a, e, ignore=a) == 1.0                 # only ignored pixels differ
    f = {"vis": np.zeros((8, 8)), "full": np.zeros((8, 8)), "xyz": np.zeros((8, 8, 3)),
         "uv": np.zeros((8, 8, 2)),
         "R": np.eye(3), "t": np.array([0, 0, 1.0])}
    d = roi_diagnostics(f, e, K_FULL, np.eye(3), np.array([0, 0, 1.0]), np.eye(3)[None])
    assert d["mask_iou"] == 1.0


def test_xyz_crop_reads_both_numpy_spellings_and_refuses_code(tmp_path):
    xyz = np.random.default_rng(0).normal(size=(12, 10, 3)).astype(np.float32)
    mask = np.zeros((12, 10), bool)
    mask[3:7, 2:5] = True
    xyz_crop.write(tmp_path / "a.pkl", xyz, mask)
    crop = xyz_crop.load(tmp_path / "a.pkl")
    assert crop["xyxy"] == [2, 3, 4, 6] and crop["xyz_crop"].dtype == np.float16
    full = xyz_crop.full_map(crop, 12, 10)
    assert np.array_equal(full[mask], xyz[mask].astype(np.float16).astype(np.float32))
    assert not full[~mask].any()
    # protocol 0 names its globals as text lines: write either numpy's spelling
    raw = pickle.dumps(xyz_crop.encode(xyz, mask), protocol=0)
    for core in (b"numpy.core", b"numpy._core"):
        p = tmp_path / f"{core.decode()}.pkl"
        p.write_bytes(raw.replace(b"numpy._core", b"numpy.core").replace(b"numpy.core", core))
        assert core + b".multiarray" in p.read_bytes()
        assert np.array_equal(xyz_crop.load(p)["xyz_crop"], crop["xyz_crop"])

    class Evil:
        def __reduce__(self):
            return (print, ("ran",))
    (tmp_path / "evil.pkl").write_bytes(pickle.dumps({"xyz_crop": Evil(), "xyxy": [0] * 4}))
    with pytest.raises(InvalidInputError, match="refused builtins.print"):
        xyz_crop.load(tmp_path / "evil.pkl")
    with pytest.raises(InvalidInputError, match="missing"):
        xyz_crop.load(tmp_path / "none.pkl")
