"""`scene_gt_coco.json` of a BOP scene as bop_toolkit's `scripts/calc_gt_coco.py` writes it:
categories per object, one image entry per image, one annotation per instance with a visible
pixel: the amodal box (of the full mask; w = max - min + 1 as `pycoco_utils.
bbox_from_binary_mask`, one pixel wider than scene_gt_info's), the visible mask as
uncompressed COCO RLE (`pycoco_utils.binary_mask_to_rle`: column-major run lengths starting
with the zeros), area = visible pixels, `ignore` when visib_fract < 0.1."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sgpose_cli.bop import io
from sgpose_cli.geometry.camera import coco_bbox_from_mask


def rle_encode(mask: np.ndarray) -> dict:
    """Uncompressed COCO RLE {"counts": [...], "size": [h, w]} of a binary mask (decoded by
    `bop.detections.rle_mask`)."""
    flat = np.asarray(mask, bool).reshape(-1, order="F")
    if flat.size == 0:
        return {"counts": [], "size": [int(mask.shape[0]), int(mask.shape[1])]}
    edges = np.flatnonzero(flat[1:] != flat[:-1]) + 1
    runs = np.diff(np.concatenate([[0], edges, [flat.size]])).tolist()
    counts = ([0] if flat[0] else []) + runs          # the first run counts zeros
    return {"counts": [int(c) for c in counts], "size": [int(mask.shape[0]),
                                                        int(mask.shape[1])]}


def scene_coco(scene_dir: Path, dataset: str, image_ext: str, obj_ids: list[int]) -> dict:
    """The COCO document of one written BOP scene folder."""
    gt = io.load_scene_gt(scene_dir / "scene_gt.json")
    info = io.load_scene_gt_info(scene_dir / "scene_gt_info.json")
    images, anns = [], []
    for im_id in sorted(gt):
        first = True
        for gt_id, g in enumerate(gt[im_id]):
            vis = io.read_mask(io.mask_file(scene_dir, im_id, gt_id, visib=True))
            if first:
                h, w = vis.shape
                images.append({"id": im_id, "file_name": io.rgb_name(im_id, image_ext),
                               "width": w, "height": h, "date_captured": "", "license": 1,
                               "coco_url": "", "flickr_url": ""})
                first = False
            if not vis.any():
                continue
            full = io.read_mask(io.mask_file(scene_dir, im_id, gt_id))
            anns.append({"id": len(anns) + 1, "image_id": im_id, "category_id": g["obj_id"],
                         "iscrowd": 0, "area": int(vis.sum()), "bbox": coco_bbox_from_mask(full),
                         "segmentation": rle_encode(vis), "width": w, "height": h,
                         "ignore": bool(info[im_id][gt_id]["visib_fract"] < 0.1)})
    return {"info": {"description": dataset, "url": "", "version": "1.0", "year": 2026,
                     "contributor": "sgpose", "date_created": ""},
            "licenses": [], "categories": [{"id": o, "name": str(o), "supercategory": dataset}
                                           for o in obj_ids],
            "images": images, "annotations": anns}
