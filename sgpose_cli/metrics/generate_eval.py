"""How close the generated training data is to what the GT meshes give at the same poses
(`render-occluded --eval-model DIR`; meshes read for scoring only, after generation, from the
files written): per object, full-mask and visible-mask IoU against the mesh z-buffer, and the
XYZ error (mm) of the correspondence maps inside both full masks."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from sgpose_cli.bop import io, xyz_crop
from sgpose_cli.bop.names import obj_unit
from sgpose_cli.meshrender.render import render_meshes
from sgpose_cli.metrics.masks import mask_iou
from sgpose_cli.steps.atomic import atomic_write_text


def score_image(chunk: Path, xyz_dir: Path, im_id: int, gts: list[dict], K: np.ndarray,
                models: dict[int, io.Model]) -> list[dict]:
    """Per instance of one written image: obj_id, mask IoU, visible IoU, XYZ errors (mm)."""
    depth = io.read_image(io.depth_file(chunk, im_id))
    h, w = depth.shape
    poses = [(g["cam_R_m2c"], g["cam_t_m2c"]) for g in gts]
    scene = render_meshes([models[g["obj_id"]] for g in gts], poses, K, w, h, maps=("inst",))
    ours_vis = [io.read_mask(io.mask_file(chunk, im_id, k, visib=True)) for k in range(len(gts))]
    # pixels our scene covers with no annotated instance: the procedural distractors, which the
    # meshes do not know; they hide the GT visible masks too
    distractor = (depth > 0) & ~np.any(ours_vis, 0)
    out = []
    for k, g in enumerate(gts):
        alone = render_meshes([models[g["obj_id"]]], [poses[k]], K, w, h, maps=("inst", "xyz"))
        gt_full = alone["inst"] >= 0
        gt_vis = (scene["inst"] == k) & ~distractor
        full = io.read_mask(io.mask_file(chunk, im_id, k))
        xyz = xyz_crop.full_map(xyz_crop.load(io.xyz_crop_file(xyz_dir, im_id, k)), h, w, 1000.0)
        both = full & gt_full
        err = np.linalg.norm(xyz[both] - alone["xyz"][both], axis=1)
        out.append({"obj_id": g["obj_id"], "mask_iou": mask_iou(full, gt_full),
                    "visib_iou": mask_iou(ours_vis[k], gt_vis), "xyz_err_mm": err})
    return out


def score_split(ws: Path, split: str, models_dir: Path, obj_ids: list[int],
                max_images: int = 60) -> dict:
    """Per-object means over up to max_images images of the written split; also written to
    WORKSPACE/generate_eval/<split>.json."""
    models = {o: io.load_ply(Path(models_dir) / f"{obj_unit(o)}.ply") for o in obj_ids}
    rows: list[dict] = []
    seen = 0
    ds = io.BopDataset(ws)
    for chunk in sorted(p for p in (Path(ws) / split).iterdir() if p.name.isdigit()):
        gt = io.load_scene_gt(chunk / "scene_gt.json")
        cams = io.load_scene_camera(chunk / "scene_camera.json")
        for im_id in sorted(gt)[:max(0, max_images - seen)]:
            rows += score_image(chunk, ds.xyz_crop_dir(split, int(chunk.name)), im_id, gt[im_id],
                                cams[im_id]["cam_K"], models)
            seen += 1
    per = {}
    for o in obj_ids:
        r = [x for x in rows if x["obj_id"] == o]
        if not r:
            continue
        e = np.concatenate([x["xyz_err_mm"] for x in r]) if r else np.zeros(0)
        per[str(o)] = {"instances": len(r),
                       "mask_iou": float(np.mean([x["mask_iou"] for x in r])),
                       "visib_iou": float(np.mean([x["visib_iou"] for x in r])),
                       "xyz_median_mm": float(np.median(e)) if len(e) else None,
                       "xyz_mean_mm": float(np.mean(e)) if len(e) else None,
                       "xyz_p95_mm": float(np.percentile(e, 95)) if len(e) else None}
    doc = {"split": split, "images": seen, "models": str(models_dir), "per_object": per}
    atomic_write_text(Path(ws) / "generate_eval" / f"{split}.json", json.dumps(doc, indent=1))
    return doc
