"""Pose errors against hand-computed values, and the batched errors against the reference."""

from __future__ import annotations

import numpy as np
import pytest

from sgpose_cli.geometry.rotations import axis_angle_matrix, random_rotation
from sgpose_cli.geometry.symmetry import stack_symmetries, symmetry_transformations
from sgpose_cli.metrics import pose_error as pe
from sgpose_cli.metrics.pose_error_batch import errors_for_pairs

K = np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])


def _pts(seed=0, n=300):
    return np.random.default_rng(seed).uniform(-50, 50, (n, 3)) * [1.0, 0.6, 0.3]


def test_identity_and_pure_translation():
    p = _pts()
    R, t = np.eye(3), np.array([[0.0], [0], [800]])
    d = np.array([[3.0], [4.0], [0.0]])
    assert pe.add(R, t, R, t, p) == 0 and pe.adi(R, t, R, t, p) == 0
    assert pe.add(R, t + d, R, t, p) == pytest.approx(5.0)
    assert pe.te(t + d, t) == pytest.approx(5.0)
    assert pe.re(R, R) == 0
    assert pe.mssd(R, t + d, R, t, p, [{"R": np.eye(3), "t": np.zeros((3, 1))}]) == \
        pytest.approx(5.0)
    assert 0 < pe.adi(R, t + d, R, t, p) <= 5.0


def test_rotation_error_and_proj_by_hand():
    R30 = axis_angle_matrix(np.radians(30), [1, 0, 0])
    assert pe.re(R30, np.eye(3)) == pytest.approx(30.0)
    # One point at the object origin shifted by 6 mm in x at 600 mm depth: 6 px.
    p = np.zeros((1, 3))
    t = np.array([[0.0], [0], [600]])
    assert pe.proj(np.eye(3), t + [[6.0], [0], [0]], np.eye(3), t, K, p) == pytest.approx(6.0)
    # Two points, manual projection.
    p2 = np.array([[10.0, 0, 0], [0, 20.0, 0]])
    Re = axis_angle_matrix(np.radians(10), [0, 0, 1])
    ue = (K @ (Re @ p2.T + t)).T
    ug = (K @ (p2.T + t)).T
    manual = np.linalg.norm(ue[:, :2] / ue[:, 2:] - ug[:, :2] / ug[:, 2:], axis=1).mean()
    assert pe.proj(Re, t, np.eye(3), t, K, p2) == pytest.approx(manual)


def test_symmetric_object_under_its_symmetry():
    """Points invariant to 180 deg about z: ADI = MSSD = MSPD = 0, ADD > 0."""
    half = _pts(1, 150)
    p = np.concatenate([half, half * [-1, -1, 1]])
    S = np.diag([-1.0, -1.0, 1.0])
    info = {"diameter": 100.0, "symmetries_discrete": [
        np.block([[S, np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]]).ravel().tolist()]}
    syms = symmetry_transformations(info)
    Rg = random_rotation(np.random.default_rng(2))
    tg = np.array([[20.0], [-10], [700]])
    Re = Rg @ S
    assert pe.add(Re, tg, Rg, tg, p) > 10
    assert pe.adi(Re, tg, Rg, tg, p) == pytest.approx(0, abs=1e-9)
    assert pe.mssd(Re, tg, Rg, tg, p, syms) == pytest.approx(0, abs=1e-9)
    assert pe.mspd(Re, tg, Rg, tg, K, p, syms) == pytest.approx(0, abs=1e-9)


def test_batch_equals_reference():
    rng = np.random.default_rng(7)
    p = _pts(3, 400)
    info = {"diameter": 100.0, "symmetries_continuous": [{"axis": [0, 0, 1],
                                                           "offset": [0, 0, 5.0]}]}
    syms = symmetry_transformations(info, 0.2)
    sR, st = stack_symmetries(syms)
    P = 70
    Rg = np.stack([random_rotation(rng) for _ in range(P)])
    tg = rng.uniform([-100, -100, 500], [100, 100, 900], (P, 3))
    Re = np.stack([r @ axis_angle_matrix(rng.normal(0, 0.1), rng.normal(size=3)) for r in Rg])
    te_ = tg + rng.normal(0, 10, (P, 3))
    b = errors_for_pairs(Re, te_, Rg, tg, np.repeat(K[None], P, 0), p, sR, st)
    for i in range(P):
        a = (Re[i], te_[i].reshape(3, 1), Rg[i], tg[i].reshape(3, 1))
        assert b["add"][i] == pytest.approx(pe.add(*a, p), rel=1e-9)
        assert b["adi"][i] == pytest.approx(pe.adi(*a, p), rel=1e-9)
        assert b["proj"][i] == pytest.approx(pe.proj(*a, K, p), rel=1e-9)
        assert b["re"][i] == pytest.approx(pe.re(Re[i], Rg[i]), abs=1e-7)
        assert b["te"][i] == pytest.approx(pe.te(a[1], a[3]), rel=1e-12)
        assert b["mssd"][i] == pytest.approx(pe.mssd(*a, p, syms), rel=1e-9)
        assert b["mspd"][i] == pytest.approx(pe.mspd(*a, K, p, syms), rel=1e-9)


def _exact_roi(R_gt, t_gt, m=16):
    """forward_roi-like outputs that are exact: pixels of a 16x16 ROI, the model points seen
    there on a tilted plane through the object, the GT pose."""
    us, vs = np.meshgrid(np.linspace(280, 360, m), np.linspace(200, 280, m))
    uv = np.stack([us, vs], -1)
    rays = np.concatenate([uv, np.ones((m, m, 1))], -1) @ np.linalg.inv(K).T
    depth = t_gt[2] + 0.05 * (rays[..., 0] - rays[..., 0].mean())     # m, a tilted plane
    P = rays * (depth / rays[..., 2])[..., None]
    xyz = (P - t_gt) @ R_gt                                             # camera -> model
    return {"vis": np.ones((m, m)), "full": np.ones((m, m)), "xyz": xyz, "uv": uv,
            "R": R_gt.copy(), "t": t_gt.copy()}


def test_roi_diagnostics_against_known_errors():
    from sgpose_cli.metrics.pose_diagnostics import roi_diagnostics
    R_gt = axis_angle_matrix(0.7, [1.0, 2.0, 0.5])
    t_gt = np.array([0.02, -0.01, 0.8])
    syms = np.stack([np.eye(3), axis_angle_matrix(np.pi, [0, 0, 1.0])])
    f = _exact_roi(R_gt, t_gt)
    gt = np.ones((16, 16), bool)
    d = roi_diagnostics(f, gt, K, R_gt, t_gt, syms[:1])
    assert d["mask_iou"] == 1.0 and d["corr_px"] < 1e-9 and d["rot_deg"] < 1e-6
    assert d["rot_ransac_deg"] < 0.01 and d["centre_px"] < 1e-9 and d["depth_mm"] < 1e-9
    assert np.isnan(d["full_area"])                                     # no GT full mask
    half = np.zeros((16, 16), bool)
    half[:, :8] = True
    assert roi_diagnostics(f, gt, K, R_gt, t_gt, syms[:1], half)["full_area"] == 2.0
    f2 = dict(f, uv=f["uv"] + [3.0, 4.0], t=t_gt + [0.0, 0.0, 0.02],
              R=R_gt @ axis_angle_matrix(np.radians(30), [0, 1.0, 0]))
    f2["vis"] = f["vis"].copy()
    f2["vis"][:, 8:] = 0                                                # half the GT mask
    d = roi_diagnostics(f2, gt, K, R_gt, t_gt, syms[:1])
    assert d["mask_iou"] == pytest.approx(0.5) and d["corr_px"] == pytest.approx(5.0)
    assert d["rot_deg"] == pytest.approx(30.0) and d["depth_mm"] == pytest.approx(20.0)
    assert d["depth_pct"] == pytest.approx(2.5)                         # 20 mm too far at 0.8 m
    nearer = roi_diagnostics(dict(f, t=t_gt - [0.0, 0.0, 0.04]), gt, K, R_gt, t_gt, syms[:1])
    assert nearer["depth_pct"] == pytest.approx(-5.0) and nearer["depth_mm"] == pytest.approx(40)
    o = K @ t_gt
    o2 = K @ (t_gt + [0, 0, 0.02])
    assert d["centre_px"] == pytest.approx(np.linalg.norm(o[:2] / o[2] - o2[:2] / o2[2]))
    flipped = dict(f, R=R_gt @ syms[1])          # the symmetric twin is no error
    assert roi_diagnostics(flipped, gt, K, R_gt, t_gt, syms[:1])["rot_deg"] == \
        pytest.approx(180.0)
    assert roi_diagnostics(flipped, gt, K, R_gt, t_gt, syms)["rot_deg"] < 1e-6
