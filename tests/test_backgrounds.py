"""Backgrounds cut from the user's real views (`backgrounds.RealBackgrounds`): crops never hold
an annotated object's pixels (checked against the views' masks), are seeded, and every image
they come from counts as a training image down to `eval --model`."""

from __future__ import annotations

import json
import shutil

import numpy as np

from sgpose_cli import backgrounds as bgs
from sgpose_cli.bop import io


def test_free_rectangles_avoid_the_boxes_and_are_seeded():
    rng = np.random.default_rng(0)
    for _ in range(50):
        boxes = [[*rng.uniform(0, [150, 110]), *rng.uniform(5, 60, 2)] for _ in range(4)]
        m = bgs.box_mask((120, 160), boxes)
        assert m[int(boxes[0][1]) + 1, int(boxes[0][0]) + 1]     # a box's own pixels
        sat = bgs.summed_area(m)
        for _ in range(10):
            r = bgs.free_rect(sat, rng, 4 / 3)
            if r is None:
                continue
            x0, y0, x1, y1 = r
            assert not m[y0:y1, x0:x1].any() and abs((x1 - x0) / (y1 - y0) - 4 / 3) < 0.1
    sat = bgs.summed_area(bgs.box_mask((120, 160), [[10, 10, 100, 80]]))
    assert bgs.free_rect(sat, np.random.default_rng(3), 1.0) == \
        bgs.free_rect(sat, np.random.default_rng(3), 1.0)
    full = bgs.summed_area(np.ones((120, 160), bool))
    assert bgs.free_rect(full, rng, 1.0) is None


def test_view_crops_hold_no_annotated_pixel(recon_ws):
    from sgpose_cli.pipeline.render_occluded import view_backgrounds
    from sgpose_cli.views.views_file import load_views, views_path
    real = view_backgrounds(recon_ws, [1, 2])
    doc = load_views(views_path(recon_ws, 1))
    ds = io.BopDataset(doc["dataset"])
    keys = {(int(d["scene_id"]), int(r["im_id"])) for o in (1, 2)
            for d in [load_views(views_path(recon_ws, o))] for r in d["selected"]}
    assert {k for _, _, k in real.images} == keys
    rng = np.random.default_rng(1)
    drawn = 0
    for _ in range(150):
        got = real.draw_rect(rng, 4 / 3)
        if got is None:
            continue
        i, (x0, y0, x1, y1) = got
        sc, im = real.images[i][2]
        gt = io.load_scene_gt(ds.scene_dir(doc["split"], sc) / "scene_gt.json")[im]
        for k in range(len(gt)):
            m = io.read_mask(ds.mask_path(doc["split"], sc, im, k, visib=True))
            assert not m[y0:y1, x0:x1].any(), (sc, im, k)
        drawn += 1
    assert drawn > 100
    img, key = real.draw(np.random.default_rng(5), 64, 48)
    assert img.shape == (48, 64, 3) and img.dtype == np.uint8 and key in keys


def test_view_backgrounds_count_as_training_images(run_cli, recon_ws, example_root, tmp_path,
                                                   monkeypatch):
    ws = tmp_path / "ws"
    shutil.copytree(recon_ws, ws, ignore=shutil.ignore_patterns("train_pbr", "xyz_crop", "bop"))
    monkeypatch.setenv("SGPOSE_RENDER_OCCLUDED_VIEW_BG_RATIO", "1.0")
    res = run_cli("-w", ws, "render-occluded", "--obj", "mug,block", "--n", "8",
                  "--backgrounds", "views", "--json")
    assert res.code == 0, res.err
    assert res.json()["units"][0]["view_backgrounds"] >= 3
    src = json.loads((ws / "train_pbr/000000/background_sources.json").read_text())["images"]
    used = {(e["scene_id"], e["im_id"]) for e in src}
    assert len(used) >= 3
    assert run_cli("-w", ws, "export-bop").code == 0
    assert (ws / "bop/example/train_pbr/000000/background_sources.json").is_file()
    monkeypatch.setenv("SGPOSE_TRAIN_POSE_BG_REAL_RATIO", "0.5")     # no train_real: unused
    res = run_cli("-w", ws, "train-pose", "--dataset", ws / "bop/example", "--preset", "tiny")
    assert res.code == 0, res.err
    import torch
    model = torch.load(ws / "pose/example/model.pt", weights_only=True)
    assert used <= {tuple(x) for x in model["real_images"]}
    res = run_cli("-w", ws, "eval", "--dataset", example_root, "--model", ws / "pose/example",
                  "--oracle-boxes", "--json")
    assert res.code == 0, res.err
    assert res.json()["excluded_real_training_images"] > 0


def test_train_pose_crops_backgrounds_from_train_real(example_export, tmp_path):
    from dataclasses import replace

    from sgpose_cli.pose.config import pose_preset
    from sgpose_cli.pose.train import PoseTraining
    cfg = replace(pose_preset("tiny"), iterations=3, bg_prob=1.0, bg_real_ratio=1.0)
    tr = PoseTraining(example_export / "bop/example", tmp_path / "p", cfg, [1, 2])
    assert tr.ds_syn.real_bgs is not None and len(tr.ds_syn.real_bgs.images) >= 1
    a = tr.load_batch(1)
    b = tr.load_batch(1)
    assert np.array_equal(a.roi.numpy(), b.roi.numpy())             # seeded
    tr.train()
    assert len(tr.log) == 3 and all(np.isfinite(r["loss"]) for r in tr.log)
    assert [k for k, _ in replace(cfg, bg_real_ratio=1.5).problems()] == ["bg_real_ratio"]


def test_a_malformed_sources_file_is_exit_3_before_training(run_cli, example_export, tmp_path):
    ws = tmp_path / "ws"
    shutil.copytree(example_export, ws)
    bad = ws / "bop/example/train_pbr/000000/background_sources.json"
    bad.write_text('{"images": [{"scene": 1}]}')
    res = run_cli("-w", ws, "train-pose", "--dataset", ws / "bop/example", "--preset", "tiny")
    assert res.code == 3 and "background_sources.json" in res.err
    assert len(res.err.strip().splitlines()) == 1
    assert not (ws / "pose/example/ckpt").exists()
