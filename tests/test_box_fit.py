"""The translation fitted to a 2D box (`refine/box_fit.py`): exact on points whose box is known,
calibrated on the example's reconstruction views, and only where the box holds the object."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sgpose_cli.bop import io
from sgpose_cli.bop.dataset import load_scene
from sgpose_cli.geometry.camera import bbox_from_mask
from sgpose_cli.geometry.rotations import axis_angle_matrix
from sgpose_cli.refine.box_fit import (box_encloses_object, box_sides, calibrate_box_depth,
                                       fit_translation, projected_sides)
from sgpose_cli.splat.object_gaussian import load_object

K = np.array([[572.4, 0.0, 325.3], [0.0, 573.6, 242.0], [0.0, 0.0, 1.0]])


def test_box_sides_lie_half_a_pixel_beyond_a_masks_pixel_indices():
    m = np.zeros((20, 30), bool)
    m[5:9, 10:17] = True                  # pixels 10..16 cover [9.5, 16.5]
    assert np.allclose(box_sides(bbox_from_mask(m)), [9.5, 4.5, 16.5, 8.5])


def test_the_translation_whose_projection_spans_a_box_is_recovered():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, (2000, 3)) * [0.05, 0.03, 0.04]
    R = axis_angle_matrix(0.6, np.array([0.3, -0.5, 0.2]))
    t = np.array([0.06, -0.04, 0.9])
    x0, y0, x1, y1 = projected_sides(pts, R, t, K)
    box = [x0 + 0.5, y0 + 0.5, x1 - x0 - 1.0, y1 - y0 - 1.0]
    fit = fit_translation(pts, R, t * [1.0, 1.0, 1.08] + [0.004, -0.003, 0.0], K, box)
    assert np.abs(fit - t).max() < 1e-5
    assert np.allclose(projected_sides(pts, R, fit, K), box_sides(box), atol=1e-3)


def test_the_box_is_weighed_against_the_start_by_its_noise():
    """With noise_px the fit trades the box against the start: a precise box wins, a noisy
    one leaves the translation near the start; in between it lies between them."""
    rng = np.random.default_rng(2)
    pts = rng.uniform(-1, 1, (1000, 3)) * [0.05, 0.03, 0.04]
    R, t = axis_angle_matrix(0.5, np.array([0.2, 0.4, -0.3])), np.array([0.02, 0.01, 0.8])
    x0, y0, x1, y1 = projected_sides(pts, R, t, K)
    box = [x0 + 0.5, y0 + 0.5, x1 - x0 - 1.0, y1 - y0 - 1.0]
    start = t * [1.0, 1.0, 1.05]
    z = [fit_translation(pts, R, start, K, box, noise_px=n)[2] for n in (0.0, 0.05, 2.0, 200.0)]
    assert z[0] == pytest.approx(t[2], abs=1e-6) and z[1] == pytest.approx(t[2], rel=1e-3)
    assert t[2] + 0.005 < z[2] < start[2] - 0.005 and z[3] == pytest.approx(start[2], rel=1e-3)


def test_calibrated_box_depth_meets_the_gt_depth_on_example_images(recon_ws, example_root):
    # The fixture's reconstructions are short (500 iterations at 48 px, mask IoU 0.85-0.87):
    # the block's box depth spreads over +-6 %, the mug's within 1.5 %.
    ds = io.BopDataset(example_root)
    scene = load_scene(ds, "test", ds.scene_ids("test")[0], need_info=True)
    errs = []
    for o in (1, 2):
        pts = load_object(recon_ws, o).opaque
        doc = json.loads((recon_ws / "views" / f"obj_{o:06d}" / "views.json").read_text())
        c = calibrate_box_depth(pts, doc)
        assert 0.9 < c < 1.2
        used = {r["im_id"] for r in doc["selected"]}
        for im, insts in scene.gt.items():
            for k, g in enumerate(insts):
                info = scene.gt_info[im][k]
                if im in used or g["obj_id"] != o or info["visib_fract"] < 0.95:
                    continue
                t = g["cam_t_m2c"].ravel() / 1000.0
                fit = c * fit_translation(pts, g["cam_R_m2c"], t * 1.05, scene.camera[im]["cam_K"],
                                          info["bbox_obj"])
                errs.append(abs(fit[2] - t[2]) / t[2])
    assert len(errs) >= 6 and np.median(errs) < 0.025     # from starts 5 % too far


def test_a_box_measures_only_an_unoccluded_object_inside_the_image():
    assert box_encloses_object([100, 80, 60, 50], (640, 480), 0.95, 0.9)
    assert not box_encloses_object([100, 80, 60, 50], (640, 480), 0.8, 0.9)
    assert not box_encloses_object([0, 80, 60, 50], (640, 480), 0.95, 0.9)
    assert not box_encloses_object([600, 80, 39, 50], (640, 480), 0.95, 0.9)


def test_an_unoccluded_estimate_takes_the_box_translation_and_refinement_holds_it():
    """eval --model --box-fit (`box_fit_estimate`): an estimate whose network masks call it
    unoccluded moves to the translation that spans its box, an occluded one keeps its own, and
    refinement's held depth is then the fitted one."""
    from sgpose_cli.pipeline.eval_model import box_fit_estimate, refine_hypotheses
    from sgpose_cli.refine.box_fit import BoxFitter, hull_points

    rng = np.random.default_rng(1)
    pts = rng.uniform(-1, 1, (500, 3)) * [0.04, 0.05, 0.03]
    R, t = axis_angle_matrix(0.4, np.array([0.1, 0.7, -0.2])), np.array([-0.03, 0.02, 0.75])
    x0, y0, x1, y1 = projected_sides(pts, R, t, K)
    box = [x0 + 0.5, y0 + 0.5, x1 - x0 - 1.0, y1 - y0 - 1.0]
    fitter = BoxFitter({1: hull_points(pts)}, {1: 1.0}, 0.8, noise_px=0.0)
    full = np.ones((32, 32))
    for share, fitted in ((1.0, True), (0.6, False)):
        vis = full * share
        f = {"vis": vis, "full": full, "xyz": np.zeros((32, 32, 3)), "uv": np.zeros((32, 32, 2)),
             "R": R, "t": t * 1.1}
        e = {"R": R, "t": t * 1100.0, "roi": f, "time_s": 0.0}
        box_fit_estimate(fitter, e, box, K, 1, (640, 480))
        assert bool(e.get("box_fitted")) is fitted
        np.testing.assert_allclose(e["t"], t * 1000.0 if fitted else t * 1100.0, atol=1e-2)
        hyp = refine_hypotheses(e, K, "patch-pnp", hold_depth=True)
        assert hyp[0][1][2] == pytest.approx(t[2] * (1.0 if fitted else 1.1), abs=1e-5)
