"""`export-bop --include-real`: the given reconstruction views as a small real training split
(`train_real`), since the paper mixes real and synthetic images. A view chosen for one object
can be another object's test image. Scope `free` copies only the views no exported object holds
out; scope `all` copies every view, and `eval --model` then scores none of the images the
network trained on, for any object (the model file lists them). Masks are the dataset's; the
XYZ maps come from the object Gaussian rendered alone at the annotated pose (CAD-free), inside
the real full mask. Images are written as JPEG (GDRNPP's loaders read `rgb/{im:06d}.jpg`; a JPEG
source is copied as is), and depth, where the source has it, is re-encoded at the export's one
depth scale."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import torch

from sgpose_cli.bop import io, xyz_crop
from sgpose_cli.bop.gt_info import gt_info_entry
from sgpose_cli.generate.compose import MASK_ALPHA, backproject
from sgpose_cli.splat.instances import render_instances
from sgpose_cli.splat.object_gaussian import ObjectGaussian, camera_surfels


REAL_SCOPES = ("free", "all")


def real_images(docs: list[dict], scope: str = "free"
                ) -> tuple[dict[tuple[int, int], Path], int]:
    """{(scene, im_id): dataset root} of the given views to copy (scope `free`: those no
    exported object holds out; `all`: every one), and how many were dropped for being another
    object's held-out image."""
    if scope not in REAL_SCOPES:
        raise ValueError(f"scope {scope!r} is not one of {REAL_SCOPES}")
    held = set() if scope == "all" else \
        {(d["scene_id"], r["im_id"]) for d in docs for r in d["heldout"]}
    keep, dropped = {}, 0
    for d in docs:
        for r in d["selected"]:
            key = (d["scene_id"], r["im_id"])
            if key in held:
                dropped += 1
            else:
                keep[key] = Path(d["dataset"])
    return keep, dropped


def own_xyz(obj: ObjectGaussian, R: np.ndarray, t: np.ndarray, K: np.ndarray, w: int, h: int,
            mask: np.ndarray) -> np.ndarray:
    """(H,W,3) model-frame points (m) of the object Gaussian alone at pose (R, t m), in mask."""
    part = camera_surfels(obj, R, t, None)
    cat = [torch.as_tensor(p, dtype=torch.float32) for p in part]
    out = render_instances(*cat, np.zeros(len(part[0]), np.int32), 1,
                           torch.as_tensor(K, dtype=torch.float32), w, h)
    d = out["inst_depth"][..., 0]
    return backproject(d, mask & (out["inst_alpha"][..., 0] > MASK_ALPHA) & (d > 0), K, R, t)


def copy_rgb_jpg(src: Path, dst_dir: Path, im: int, quality: int = 95) -> np.ndarray:
    """rgb/{im:06d}.jpg under dst_dir from an image file (copied when it is a JPEG already,
    else encoded at `quality`); returns the image (H,W,3 uint8)."""
    img = io.read_image(src)
    dst = Path(dst_dir) / "rgb" / f"{im:06d}.jpg"
    dst.parent.mkdir(parents=True, exist_ok=True)
    if src.suffix.lower() in (".jpg", ".jpeg"):
        shutil.copy2(src, dst)
    else:
        io.write_image(dst, img if img.ndim == 3 else np.repeat(img[..., None], 3, 2), quality)
    return img


def copy_depth(src: Path, src_scale: float, dst: Path, dst_scale: float) -> None:
    """A 16-bit depth PNG (value * src_scale = mm) re-encoded so that value * dst_scale = mm
    (clipped at 65535: beyond 6.5 m at 0.1 mm steps)."""
    d = io.read_image(src).astype(np.float64) * src_scale
    dst.parent.mkdir(parents=True, exist_ok=True)
    io.write_image(dst, np.clip(np.round(d / dst_scale), 0, 65535).astype(np.uint16))


def write_real_split(root: Path, docs: list[dict], objects: dict[int, ObjectGaussian],
                     scope: str = "free", split: str = "train_real", depth_scale: float = 1.0,
                     xyz_layout: str = "bop") -> dict:
    """Copy the kept real views (JPEG, and depth at `depth_scale` where the source has it)
    with the exported objects' annotations; returns counts."""
    keep, dropped = real_images(docs, scope)
    by_scene: dict[int, list[int]] = {}
    for (sc, im), _ in sorted(keep.items()):
        by_scene.setdefault(sc, []).append(im)
    n_img = n_inst = n_depth = 0
    out_ds = io.BopDataset(root, must_exist=False, xyz_layout=xyz_layout)
    for sc, ims in by_scene.items():
        ds = io.BopDataset(keep[(sc, ims[0])])
        src_split = docs[0]["split"]
        sd_src, sd = ds.scene_dir(src_split, sc), out_ds.scene_dir(split, sc)
        gt = io.load_scene_gt(sd_src / "scene_gt.json")
        cams = io.load_scene_camera(sd_src / "scene_camera.json")
        info = io.load_scene_gt_info(sd_src / "scene_gt_info.json")
        out_gt, out_cam, out_info = {}, {}, {}
        for im in ims:
            img = copy_rgb_jpg(ds.rgb_path(src_split, sc, im), sd, im)
            dsrc = ds.depth_path(src_split, sc, im)
            if dsrc.is_file():
                copy_depth(dsrc, cams[im]["depth_scale"], io.depth_file(sd, im), depth_scale)
                n_depth += 1
            h, w = img.shape[:2]
            K = cams[im]["cam_K"]
            out_gt[im], out_info[im] = [], []
            out_cam[im] = {"cam_K": K, "depth_scale": depth_scale}
            for src_k, g in enumerate(gt[im]):
                if g["obj_id"] not in objects:
                    continue
                k = len(out_gt[im])
                vis = io.read_mask(ds.mask_path(src_split, sc, im, src_k, visib=True))
                fp = ds.mask_path(src_split, sc, im, src_k)
                full = io.read_mask(fp) if fp.is_file() else vis
                io.write_mask(io.mask_file(sd, im, k), full)
                io.write_mask(io.mask_file(sd, im, k, visib=True), vis)
                R, t = g["cam_R_m2c"], g["cam_t_m2c"].reshape(3) / 1000.0
                xyz = own_xyz(objects[g["obj_id"]], R, t, K, w, h, full)
                xyz_crop.write(out_ds.xyz_crop_path(split, sc, im, k), xyz, full)
                out_gt[im].append(g)
                src = info[im][src_k]      # the whole silhouette's figures stay the dataset's
                out_info[im].append(gt_info_entry(src["px_count_all"], src["bbox_obj"], full,
                                                  vis))
                n_inst += 1
            n_img += 1
        io.save_scene_gt(sd / "scene_gt.json", out_gt)
        io.save_scene_camera(sd / "scene_camera.json", out_cam)
        io.save_scene_gt_info(sd / "scene_gt_info.json", out_info)
    return {"scope": scope, "images": n_img, "instances": n_inst, "depth_images": n_depth,
            "dropped_heldout_elsewhere": dropped}
