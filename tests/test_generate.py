"""render-occluded and export-bop on short reconstructions of the example objects: masks,
depth and XYZ against their definitions, the written tree against the BOP loader and the
export's checks, resume after an interruption, determinism, bad inputs."""

from __future__ import annotations

import json
import pickle
import shutil

import numpy as np
import pytest

from sgpose_cli.bop import io
from sgpose_cli.pipeline.render_occluded import STAGES


def _copy(recon_ws, tmp_path):
    ws = tmp_path / "ws"
    shutil.copytree(recon_ws, ws, ignore=shutil.ignore_patterns("train_pbr", "xyz_crop", "bop"))
    return ws


def _render(run_cli, ws, *extra):
    res = run_cli("-w", ws, "render-occluded", "--obj", "mug,block", "--n", "6",
                  "--chunk-size", "4", *extra)
    assert res.code == 0, res.err
    return res


def test_masks_depth_and_xyz_follow_their_definitions(run_cli, recon_ws, tmp_path):
    ws = _copy(recon_ws, tmp_path)
    _render(run_cli, ws, "--distractors", "0", "--image-format", "png")
    chunks = sorted((ws / "train_pbr").iterdir())
    assert [c.name for c in chunks] == ["000000", "000001"]
    overlapping = 0
    for c in chunks:
        gt = io.load_scene_gt(c / "scene_gt.json")
        cams = io.load_scene_camera(c / "scene_camera.json")
        info = io.load_scene_gt_info(c / "scene_gt_info.json")
        for im, insts in gt.items():
            depth = io.read_image(c / "depth" / f"{im:06d}.png")
            vis = [io.read_mask(c / "mask_visib" / f"{im:06d}_{k:06d}.png") for k in range(2)]
            full = [io.read_mask(c / "mask" / f"{im:06d}_{k:06d}.png") for k in range(2)]
            assert not (vis[0] & vis[1]).any()                       # disjoint
            assert np.array_equal(vis[0] | vis[1], depth > 0)        # union = scene alpha > .5
            overlapping += int((full[0] & full[1]).any())
            for k, g in enumerate(insts):
                assert not (vis[k] & ~full[k]).any()
                assert info[im][k]["px_count_visib"] == int(vis[k].sum())
                crop = pickle.loads((ws / "xyz_crop/train_pbr" / c.name /
                                     f"{im:06d}_{k:06d}-xyz.pkl").read_bytes())
                assert crop["xyz_crop"].dtype == np.float16
                x1, y1, x2, y2 = crop["xyxy"]
                ys, xs = np.nonzero(full[k])
                assert (x1, y1, x2, y2) == (xs.min(), ys.min(), xs.max(), ys.max())
                X = crop["xyz_crop"].astype(np.float64) * 1000.0        # model frame, mm
                on = full[k][y1:y2 + 1, x1:x2 + 1] & (np.abs(X).sum(-1) > 0)
                yy, xx = np.nonzero(on)
                P = X[yy, xx] @ g["cam_R_m2c"].T + g["cam_t_m2c"].reshape(3)
                uv = (P @ cams[im]["cam_K"].T)[:, :2] / P[:, 2:3]
                assert np.abs(uv - np.stack([xx + x1, yy + y1], 1)).max() < 0.5
                # where this instance is visible, its own depth is the scene's depth
                vz = vis[k][y1:y2 + 1, x1:x2 + 1] & on
                d_scene = depth[y1:y2 + 1, x1:x2 + 1][vz] * cams[im]["depth_scale"]
                assert np.median(np.abs(P[vz[on]][:, 2] - d_scene)) < 1.0
    assert overlapping > 0                      # the tabletop layout does occlude


def test_distractors_occlude_without_annotation(run_cli, recon_ws, tmp_path):
    ws = _copy(recon_ws, tmp_path)
    _render(run_cli, ws, "--distractors", "2")
    c = ws / "train_pbr/000000"
    gt = io.load_scene_gt(c / "scene_gt.json")
    hidden = 0
    for im, insts in gt.items():
        assert [g["obj_id"] for g in insts] == [1, 2]
        depth = io.read_image(c / "depth" / f"{im:06d}.png")
        vis = np.any([io.read_mask(c / "mask_visib" / f"{im:06d}_{k:06d}.png")
                      for k in range(2)], 0)
        assert not (vis & (depth == 0)).any()
        hidden += int(((depth > 0) & ~vis).sum())
    assert hidden > 0                           # distractor pixels: in the depth, in no mask


def test_export_loads_validates_and_is_gdrnpp_and_coco_shaped(run_cli, recon_ws, tmp_path):
    pytest.importorskip("pycocotools")
    import pycocotools.mask as mu
    ws = _copy(recon_ws, tmp_path)
    _render(run_cli, ws)
    res = run_cli("-w", ws, "export-bop", "--include-real", "--json")
    assert res.code == 0, res.err
    root = ws / "bop" / "example"
    assert run_cli("validate", "--dataset", root, "--split", "train_pbr").code == 0
    info = io.load_models_info(root / "models" / "models_info.json")
    assert set(info) == {1, 2} and info[1]["diameter"] > 50
    assert (root / "models_eval" / "obj_000001.ply").is_file()
    m = io.load_ply(root / "models" / "obj_000001.ply")
    assert m.colors is not None and len(m.pts) > 100
    coco = json.loads((root / "train_pbr/000000/scene_gt_coco.json").read_text())
    a = coco["annotations"][0]
    dec = mu.decode(mu.frPyObjects(a["segmentation"], *a["segmentation"]["size"])).astype(bool)
    vis = io.read_mask(root / "train_pbr/000000/mask_visib" / f"{a['image_id']:06d}_000000.png")
    assert np.array_equal(dec, vis) and a["area"] == int(vis.sum())
    # the workspace split is copied: same bytes, no shared file
    src, dst = ws / "train_pbr/000000/scene_gt.json", root / "train_pbr/000000/scene_gt.json"
    assert src.read_bytes() == dst.read_bytes() and not src.samefile(dst)
    real = res.json()["units"][0]["train_real"]
    views = [json.loads((ws / f"views/obj_00000{o}/views.json").read_text()) for o in (1, 2)]
    held = {r["im_id"] for d in views for r in d["heldout"]}
    if real["images"]:
        ims = {int(p.stem) for p in (root / "train_real/000001/rgb").iterdir()}
        assert not ims & held
    assert real["images"] + real["dropped_heldout_elsewhere"] >= 1
    # scope all: every view, another object's held-out images included
    res = run_cli("-w", ws, "export-bop", "--include-real", "--real-scope", "all", "--name",
                  "all", "--json")
    assert res.code == 0, res.err
    real_all = res.json()["units"][0]["train_real"]
    chosen = {r["im_id"] for d in views for r in d["selected"]}
    ims = {int(p.stem) for p in (ws / "bop/all/train_real/000001/rgb").iterdir()}
    assert ims == chosen and real_all["dropped_heldout_elsewhere"] == 0
    assert real_all["images"] == len(chosen) > real["images"]


def test_real_scopes_keep_what_they_say():
    from sgpose_cli.generate.real_split import real_images
    docs = [{"scene_id": 2, "dataset": "/d", "selected": [{"im_id": 1}, {"im_id": 2}],
             "heldout": [{"im_id": 3}]},
            {"scene_id": 2, "dataset": "/d", "selected": [{"im_id": 3}, {"im_id": 4}],
             "heldout": [{"im_id": 1}]}]
    free, dropped = real_images(docs, "free")
    assert set(free) == {(2, 2), (2, 4)} and dropped == 2
    every, dropped = real_images(docs, "all")
    assert set(every) == {(2, 1), (2, 2), (2, 3), (2, 4)} and dropped == 0
    with pytest.raises(ValueError):
        real_images(docs, "some")


def test_interrupted_render_resumes_and_keeps_complete_chunks(run_cli, recon_ws, tmp_path,
                                                              monkeypatch):
    import sgpose_cli.pipeline.render_occluded as ro
    ws = _copy(recon_ws, tmp_path)
    orig = ro.render_frame
    calls = []

    def stop(*a, **k):
        calls.append(1)
        if len(calls) == 6:                     # the second image of the second chunk
            raise KeyboardInterrupt
        return orig(*a, **k)
    monkeypatch.setattr(ro, "render_frame", stop)
    args = ["-w", ws, "render-occluded", "--obj", "mug,block", "--n", "8", "--chunk-size", "4"]
    assert run_cli(*args).code == 130
    first = {p: p.read_bytes() for p in (ws / "train_pbr/000000").rglob("*") if p.is_file()}
    assert first and not (ws / "train_pbr/000001").exists()
    assert not list(ws.rglob("*sgpose-tmp*"))
    monkeypatch.setattr(ro, "render_frame", orig)
    res = run_cli(*args, "--json")
    assert [u["status"] for u in res.json()["units"]] == ["skipped", "done"]
    assert {p: p.read_bytes() for p in (ws / "train_pbr/000000").rglob("*")
            if p.is_file()} == first
    import sgpose_cli.generate.export as ex
    monkeypatch.setattr(ex, "write_models", lambda *a: (_ for _ in ()).throw(KeyboardInterrupt))
    assert run_cli("-w", ws, "export-bop").code == 130
    assert not (ws / "bop/example").exists() and not list(ws.rglob("*sgpose-tmp*"))
    assert (ws / "train_pbr/000000/scene_gt.json").is_file()      # nothing lost


def test_same_seed_gives_identical_json_and_masks(run_cli, recon_ws, tmp_path):
    files = []
    for k in range(2):
        ws = _copy(recon_ws, tmp_path / str(k))
        units = _render(run_cli, ws, "--json").json()["units"]
        # every stage of every chunk is timed (what bench_generate reports)
        assert [u["images"] for u in units] == [4, 2]
        assert all(u[s] >= 0 for u in units for s in STAGES) and units[0]["render_s"] > 0
        files.append({p.relative_to(ws): p.read_bytes() for p in (ws / "train_pbr").rglob("*")
                      if p.suffix in (".json", ".png")})
    assert files[0] == files[1] and len(files[0]) > 20


def test_bad_inputs_exit_3_naming_file_and_key(run_cli, recon_ws, tmp_path):
    ws = _copy(recon_ws, tmp_path)
    res = run_cli("-w", ws, "render-occluded", "--obj", "ape")
    assert res.code == 2 and "unknown object 'ape'" in res.err
    ply = ws / "splats/obj_000002/point_cloud.ply"
    ply.write_bytes(ply.read_bytes()[:400])
    res = run_cli("-w", ws, "render-occluded", "--obj", "mug,block", "--n", "2")
    assert res.code == 3 and "obj_000002/point_cloud.ply" in res.err
    ply.unlink()
    res = run_cli("-w", ws, "render-occluded", "--obj", "mug,block", "--n", "2")
    assert res.code == 3 and "object 2 is not reconstructed" in res.err
    (tmp_path / "empty").mkdir()
    res = run_cli("-w", ws, "render-occluded", "--obj", "mug", "--n", "2", "--backgrounds",
                  tmp_path / "empty")
    assert res.code == 3 and "holds no image" in res.err
    split = tmp_path / "pbr" / "train_pbr" / "000000"
    split.mkdir(parents=True)
    (split / "scene_gt.json").write_text("{}")
    res = run_cli("-w", ws, "render-occluded", "--obj", "mug", "--layout", "split", "--poses",
                  split.parent)
    assert res.code == 3 and "scene_camera.json" in res.err
    _render_ok = run_cli("-w", ws, "render-occluded", "--obj", "mug", "--n", "2")
    assert _render_ok.code == 0, _render_ok.err
    sym = tmp_path / "sym.json"
    sym.write_text(json.dumps([1, 2]))
    res = run_cli("-w", ws, "export-bop", "--symmetries", sym)
    assert res.code == 3 and "keyed by obj_id" in res.err
    sym.write_text(json.dumps({"1": {"symmetries_discrete": [[2, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1,
                                                              0, 0, 0, 0, 1]]}}))
    res = run_cli("-w", ws, "export-bop", "--symmetries", sym)
    assert res.code == 3 and "1.symmetries_discrete[0]" in res.err
    sym.write_text(json.dumps({"1": {"symmetries_continuous": [{"axis": [0, 0, 1],
                                                                "offset": [0, 0, 0]}]}}))
    res = run_cli("-w", ws, "export-bop", "--symmetries", sym)
    assert res.code == 0, res.err
    info = io.load_models_info(ws / "bop/example/models/models_info.json")
    assert info[1]["symmetries_continuous"][0]["axis"] == [0, 0, 1] and \
        "symmetries_continuous" not in info.get(2, {})


def test_eval_model_scores_masks_and_xyz_against_the_meshes(run_cli, recon_ws, example_root,
                                                            tmp_path):
    ws = _copy(recon_ws, tmp_path)
    res = run_cli("-w", ws, "render-occluded", "--obj", "mug", "--n", "3", "--distractors", "0",
                  "--eval-model", example_root / "models", "--json")
    assert res.code == 0, res.err
    ev = res.json()["outputs"]["eval_model"]["per_object"]["1"]
    assert ev["instances"] == 3 and 0.5 < ev["mask_iou"] <= 1 and 0.5 < ev["visib_iou"] <= 1
    assert 0 < ev["xyz_median_mm"] < 15
    doc = json.loads((ws / "generate_eval/train_pbr.json").read_text())
    assert doc["per_object"]["1"]["mask_iou"] == ev["mask_iou"]


def test_sphere_and_split_layouts(run_cli, recon_ws, example_root, tmp_path):
    ws = _copy(recon_ws, tmp_path)
    res = run_cli("-w", ws, "render-occluded", "--obj", "mug,block", "--n", "4", "--layout",
                  "sphere", "--split", "train_sphere")
    assert res.code == 0, res.err
    gt = io.load_scene_gt(ws / "train_sphere/000000/scene_gt.json")
    assert [[g["obj_id"] for g in gt[i]] for i in range(4)] == [[1], [2], [1], [2]]
    res = run_cli("-w", ws, "render-occluded", "--obj", "mug", "--n", "3", "--layout", "split",
                  "--poses", example_root / "test", "--split", "train_split")
    assert res.code == 0, res.err
    ours = io.load_scene_gt(ws / "train_split/000000/scene_gt.json")
    src = io.load_scene_gt(example_root / "test/000001/scene_gt.json")
    for k, im in enumerate(sorted(src)[:3]):
        mug = [g for g in src[im] if g["obj_id"] == 1][0]
        assert np.allclose(ours[k][0]["cam_t_m2c"], mug["cam_t_m2c"], atol=1e-6)
        assert np.allclose(ours[k][0]["cam_R_m2c"], mug["cam_R_m2c"], atol=1e-6)


def test_view_viewpoints_show_each_object_from_its_views_azimuths(run_cli, recon_ws, tmp_path,
                                                                  monkeypatch):
    """viewpoints = views, no jitter: in every instance's model frame the camera stands at
    the azimuth of one of that object's selected views (the poses as written, in mm)."""
    from sgpose_cli.generate.layout import view_range
    from sgpose_cli.views.views_file import load_views, views_path

    ws = _copy(recon_ws, tmp_path)
    monkeypatch.setenv("SGPOSE_RENDER_OCCLUDED_VIEWPOINTS", "views")
    monkeypatch.setenv("SGPOSE_RENDER_OCCLUDED_VIEW_JITTER_DEG", "0")
    res = run_cli("-w", ws, "render-occluded", "--obj", "mug,block", "--n", "3", "--split",
                  "train_views")
    assert res.code == 0, res.err
    az = {o: view_range(load_views(views_path(ws, o))).dirs[:, 1] for o in (1, 2)}
    gt = io.load_scene_gt(ws / "train_views/000000/scene_gt.json")
    for insts in gt.values():
        for g in insts:
            c = -g["cam_R_m2c"].T @ g["cam_t_m2c"].ravel()
            off = np.angle(np.exp(1j * (np.arctan2(c[1], c[0]) - az[g["obj_id"]])))
            assert np.min(np.abs(off)) < 1e-4
    monkeypatch.setenv("SGPOSE_RENDER_OCCLUDED_VIEWPOINTS", "sides")
    res = run_cli("-w", ws, "render-occluded", "--obj", "mug,block", "--n", "3", "--split",
                  "train_bad")
    assert res.code == 3 and "VIEWPOINTS" in res.err, res.err
