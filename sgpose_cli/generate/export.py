"""`sgpose export-bop`: a self-contained BOP dataset from the workspace's rendered split(s)
and reconstructions, and its consistency checks.

Layout of WORKSPACE/bop/NAME/: camera.json (the split's depth scale), dataset_info.json,
<split>/ (copies of the rendered chunks: the export shares no file with the workspace, unless
asked to hard-link), scene_gt_coco.json per scene, the XYZ crops
{scene:06d}/{im:06d}_{gt:06d}-xyz.pkl (model-frame metres, float16) under <split>/xyz_crop/
(layout gdrnpp, GDRNPP's default `xyz_root`) or xyz_crop/<split>/ (layout bop), models/ and
models_eval/ (a point-cloud PLY per object in mm: the opaque surfel centres with colours and
normals; models_info.json from them, symmetries only from the user's file; fps_points.pkl in
GDRNPP's keys), gdrnpp/ (the files a GDRNPP checkout needs, `generate.gdrnpp_files`).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np

from sgpose_cli.bop import io, portable_pickle, xyz_crop
from sgpose_cli.bop.names import obj_unit
from sgpose_cli.errors import InvalidInputError
from sgpose_cli.generate.coco import scene_coco
from sgpose_cli.geometry.camera import bbox_from_mask, project_pts
from sgpose_cli.geometry.sampling import farthest_points
from sgpose_cli.splat.object_gaussian import ObjectGaussian
from sgpose_cli.splat.point_cloud import write_point_cloud
from sgpose_cli.steps.atomic import atomic_write_text


FPS_COUNTS = (4, 8, 12, 16, 20, 32, 64, 128, 256)
"""The `fps<N>_and_center` entries of GDRNPP's fps_points.pkl (`tools/lmo/lmo_1_compute_fps.py`)."""


def copy_tree(src: Path, dst: Path, link: bool = False) -> int:
    """Copy every file of src under dst, keeping mtimes; link: hard links instead (the export
    then shares inodes with src, so a later change to either changes both; copies across file
    systems). Returns the count."""
    n = 0
    for dirpath, _, files in os.walk(src):
        rel = Path(dirpath).relative_to(src)
        (dst / rel).mkdir(parents=True, exist_ok=True)
        for f in files:
            if link:
                try:
                    os.link(Path(dirpath) / f, dst / rel / f)
                    n += 1
                    continue
                except OSError:
                    pass
            shutil.copy2(Path(dirpath) / f, dst / rel / f)
            n += 1
    return n


def fps_points(points_mm: dict[int, np.ndarray]) -> dict[str, dict[str, np.ndarray]]:
    """GDRNPP's fps_points.pkl content: {str(obj_id): {fps<N>_and_center: (N+1,3) float64 m,
    the N farthest points from the box centre (GDRNPP's `init_center`), then the points'
    mean}} from each model's points (mm)."""
    out = {}
    for o, pts in points_mm.items():
        m = np.asarray(pts, np.float64) / 1000.0
        far = farthest_points(m, max(FPS_COUNTS), start="box_centre")
        mean = m.mean(0, keepdims=True)
        out[str(o)] = {f"fps{k}_and_center": np.concatenate([far[:k], mean], 0)
                       for k in FPS_COUNTS}
    return out


def camera_json(source_cam: dict | None, split_dir: Path) -> dict:
    """camera.json of the export: the source's intrinsics (or the split's first camera and
    image size), with the split's one depth scale (exit 3 naming the file when its frames
    disagree: GDRNPP and BlenderProc read one value)."""
    scales, first = set(), None
    for sd in sorted(p for p in split_dir.iterdir() if p.is_dir() and p.name.isdigit()):
        cams = io.load_scene_camera(sd / "scene_camera.json")
        scales |= {round(float(c["depth_scale"]), 9) for c in cams.values()}
        if first is None and cams:
            im = min(cams)
            first = (cams[im]["cam_K"], io.read_image(io.rgb_file(sd, im)).shape[:2])
    if len(scales) > 1:
        raise InvalidInputError(split_dir, f"frames hold several depth scales {sorted(scales)}",
                                key="depth_scale")
    cam = dict(source_cam or {})
    if not cam and first is not None:
        K, (h, w) = first
        cam = {"cx": float(K[0, 2]), "cy": float(K[1, 2]), "fx": float(K[0, 0]),
               "fy": float(K[1, 1]), "width": int(w), "height": int(h)}
    if scales:
        cam["depth_scale"] = scales.pop()
    return cam


def load_symmetries(path: Path) -> dict[int, dict]:
    """A models_info.json-shaped file's symmetries per obj_id (exit 3 naming file and key for
    a wrong shape or a rotation that is not orthonormal)."""
    data = io.load_json(path)
    if not isinstance(data, dict):
        raise InvalidInputError(path, "must be a JSON object keyed by obj_id, as models_info.json")
    out = {}
    for k, v in data.items():
        if not str(k).isdigit() or not isinstance(v, dict):
            raise InvalidInputError(path, "expected {obj_id: {symmetries_...}}", key=str(k))
        e = {}
        for j, s in enumerate(v.get("symmetries_discrete", [])):
            m = io.parse_floats(path, f"{k}.symmetries_discrete[{j}]", s, 16).reshape(4, 4)
            io.check_rotation(path, f"{k}.symmetries_discrete[{j}]", m[:3, :3])
            e.setdefault("symmetries_discrete", []).append(m.reshape(-1).tolist())
        for j, s in enumerate(v.get("symmetries_continuous", [])):
            if not isinstance(s, dict) or "axis" not in s:
                raise InvalidInputError(path, "expected {axis, offset}",
                                        key=f"{k}.symmetries_continuous[{j}]")
            ax = io.parse_floats(path, f"{k}.symmetries_continuous[{j}].axis", s["axis"], 3)
            off = io.parse_floats(path, f"{k}.symmetries_continuous[{j}].offset",
                                  s.get("offset", [0, 0, 0]), 3)
            if np.linalg.norm(ax) < 1e-9:
                raise InvalidInputError(path, "axis is zero", key=f"{k}.symmetries_continuous"
                                                                  f"[{j}].axis")
            e.setdefault("symmetries_continuous", []).append(
                {"axis": (ax / np.linalg.norm(ax)).tolist(), "offset": off.tolist()})
        out[int(k)] = e
    return out


def write_models(root: Path, objects: dict[int, ObjectGaussian], symmetries: dict[int, dict]
                 ) -> dict[int, dict]:
    """models/ and models_eval/ of point clouds with models_info.json and GDRNPP's
    fps_points.pkl; returns the info."""
    info, points = {}, {}
    for o, obj in objects.items():
        points[o] = write_point_cloud(root / "models" / f"{obj_unit(o)}.ply", obj)
        info[o] = {**io.models_info_from_points(points[o]), **symmetries.get(o, {})}
    io.save_json(root / "models" / "models_info.json", info)
    portable_pickle.dump(root / "models" / "fps_points.pkl", fps_points(points))
    copy_tree(root / "models", root / "models_eval")
    return info


def write_coco(split_dir: Path, dataset: str, obj_ids: list[int]) -> int:
    """scene_gt_coco.json in every scene of a split; returns the annotation count."""
    n = 0
    for sd in sorted(p for p in split_dir.iterdir() if p.is_dir() and p.name.isdigit()):
        ext = next((f.suffix[1:] for f in sorted((sd / "rgb").iterdir())), "jpg")
        doc = scene_coco(sd, dataset, ext, obj_ids)
        atomic_write_text(sd / "scene_gt_coco.json", json.dumps(doc))
        n += len(doc["annotations"])
    return n


def check_split(root: Path, split: str, xyz_root: Path, max_reproj_px: float = 1.0) -> dict:
    """The export's own checks of one split; raises SgposeError naming the first failure."""
    from sgpose_cli.errors import SgposeError

    def fail(path: Path, msg: str) -> None:
        raise SgposeError(f"export check failed: {path}: {msg}")

    n_img = n_inst = 0
    for sd in sorted(p for p in (root / split).iterdir() if p.is_dir() and p.name.isdigit()):
        gt = io.load_scene_gt(sd / "scene_gt.json")
        cams = io.load_scene_camera(sd / "scene_camera.json")
        info = io.load_scene_gt_info(sd / "scene_gt_info.json")
        rgb = {int(f.stem) for f in (sd / "rgb").iterdir()}
        if not (set(gt) == set(cams) == set(info) == rgb):
            fail(sd, "scene_gt, scene_camera, scene_gt_info and rgb/ list different images")
        for im_id, insts in gt.items():
            n_img += 1
            K = cams[im_id]["cam_K"]
            for k, g in enumerate(insts):
                n_inst += 1
                name = f"{im_id:06d}_{k:06d}"
                R, t = g["cam_R_m2c"], g["cam_t_m2c"].reshape(3)
                if not io.is_rotation(R):
                    fail(sd / "scene_gt.json", f"{im_id}[{k}] is not a rotation")
                xyz_path = io.xyz_crop_file(xyz_root / sd.name, im_id, k)
                try:
                    full = io.read_mask(io.mask_file(sd, im_id, k))
                    vis = io.read_mask(io.mask_file(sd, im_id, k, visib=True))
                    crop = xyz_crop.load(xyz_path)
                except (OSError, InvalidInputError) as e:
                    fail(sd, f"instance {name}: {e}")
                e = info[im_id][k]
                box_ok = not vis.any() or e["bbox_visib"] == bbox_from_mask(vis)
                if e["px_count_visib"] != int(vis.sum()) or not box_ok:
                    fail(sd / "scene_gt_info.json", f"{name}: visible box or count differs "
                                                    "from mask_visib")
                if (vis & ~full).any():
                    fail(io.mask_file(sd, im_id, k, visib=True), "leaves the full mask")
                err = _reprojection_px(crop, full, K, R, t)
                if err > max_reproj_px:
                    fail(xyz_path,
                         f"XYZ re-projects {err:.2f} px from its pixels (> {max_reproj_px})")
    return {"images": n_img, "instances": n_inst}


def _reprojection_px(crop: dict, full: np.ndarray, K: np.ndarray, R: np.ndarray,
                     t_mm: np.ndarray) -> float:
    """Largest distance (px) between an XYZ crop's points, projected with the pose, and their
    own pixels (float16 XYZ: about 1e-3 relative)."""
    x1, y1, x2, y2 = crop["xyxy"]
    xyz = crop["xyz_crop"].astype(np.float64)
    m = full[y1:y2 + 1, x1:x2 + 1] & (np.abs(xyz).sum(-1) > 0)
    if not m.any():
        return 0.0
    ys, xs = np.nonzero(m)
    uv = project_pts(xyz[ys, xs] * 1000.0, K, R, t_mm)
    return float(np.abs(uv - np.stack([xs + x1, ys + y1], 1)).max())
