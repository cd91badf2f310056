"""Scene-level loading and validation of a BOP dataset (every check raises InvalidInputError)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sgpose_cli.bop import io
from sgpose_cli.errors import InvalidInputError


@dataclass
class Scene:
    """The annotations of one scene: GT poses, cameras and (if present) gt_info."""

    scene_id: int
    gt: dict[int, list[dict[str, Any]]]
    camera: dict[int, dict[str, Any]]
    gt_info: dict[int, list[dict[str, Any]]] | None
    gt_path: Path
    info_path: Path


def load_scene(ds: io.BopDataset, split: str, scene_id: int, need_info: bool = False,
               info_hint: str = "run `sgpose masks` to compute it") -> Scene:
    """Load and cross-check scene_gt, scene_camera and scene_gt_info of one scene."""
    gt_path = ds.scene_file(split, scene_id, "scene_gt.json")
    cam_path = ds.scene_file(split, scene_id, "scene_camera.json")
    info_path = ds.scene_file(split, scene_id, "scene_gt_info.json")
    gt = io.load_scene_gt(gt_path)
    cam = io.load_scene_camera(cam_path)
    for im_id in gt:
        if im_id not in cam:
            raise InvalidInputError(cam_path, f"image {im_id} of {gt_path.name} has no camera",
                                    key=str(im_id))
    info = None
    if info_path.is_file():
        info = io.load_scene_gt_info(info_path)
        io.check_gt_info_aligned(gt_path, info_path, gt, info)
    elif need_info:
        raise InvalidInputError(info_path, f"file is missing ({info_hint})")
    return Scene(scene_id, gt, cam, info, gt_path, info_path)


def load_models_info_checked(ds: io.BopDataset, obj_ids: set[int], eval_models: bool = False
                             ) -> dict[int, dict[str, Any]]:
    """models_info.json, with an error for every object id the annotations use but it lacks."""
    path = ds.models_dir(eval_models) / "models_info.json"
    info = io.load_models_info(path)
    unknown = sorted(set(obj_ids) - set(info))
    if unknown:
        raise InvalidInputError(path, f"unknown object id {unknown[0]} (annotated, but not in "
                                      f"models_info.json)", key=str(unknown[0]))
    return info


def image_size(ds: io.BopDataset, split: str, scene: Scene) -> tuple[int, int]:
    """(width, height): camera.json when present, else the first image of the scene."""
    cam_path = ds.root / "camera.json"
    if cam_path.is_file():
        cam = io.load_camera(cam_path)
        return int(cam["width"]), int(cam["height"])
    first = min(scene.gt)
    img = io.read_image(ds.rgb_path(split, scene.scene_id, first))
    return img.shape[1], img.shape[0]


def dataset_obj_names(ds: io.BopDataset) -> dict[str, int]:
    """Object names of a dataset, name -> id: its dataset_info.json's `obj_names`, or for a
    known BOP dataset without one (root folder `lm`, `lmo`) the table of its names; else none."""
    from sgpose_cli.bop.names import KNOWN_DATASET_NAMES

    p = ds.root / "dataset_info.json"
    if not p.is_file():
        return dict(KNOWN_DATASET_NAMES.get(ds.root.resolve().name.lower(),
                                            KNOWN_DATASET_NAMES.get(ds.root.name.lower(), {})))
    data = io.load_json(p)
    if not isinstance(data, dict):
        raise InvalidInputError(p, "must be a JSON object")
    return {str(v).lower(): int(k) for k, v in (data.get("obj_names") or {}).items()}


def check_masks(ds: io.BopDataset, split: str, scene_id: int, im_id: int, n_inst: int,
                decode: bool = True) -> int:
    """Every mask file a scene with mask/ or mask_visib/ folders would be read from exists (and
    decodes, with the image's size); returns how many were checked."""
    n = 0
    for visib in (False, True):
        folder = ds.scene_dir(split, scene_id) / ("mask_visib" if visib else "mask")
        if not folder.is_dir():
            continue
        for gt_id in range(n_inst):
            p = ds.mask_path(split, scene_id, im_id, gt_id, visib=visib)
            if not p.is_file():
                raise InvalidInputError(p, f"{folder.name} of image {im_id}, instance {gt_id} "
                                           "is missing")
            if decode:
                io.read_mask(p)
            n += 1
    return n


def validate_split(ds: io.BopDataset, split: str, decode_images: bool = True) -> dict[str, int]:
    """Run every check over a split; returns counts. Raises on the first problem."""
    counts = {"scenes": 0, "images": 0, "instances": 0, "masks": 0}
    obj_ids: set[int] = set()
    for scene_id in ds.scene_ids(split):
        scene = load_scene(ds, split, scene_id)
        counts["scenes"] += 1
        for im_id, insts in scene.gt.items():
            counts["images"] += 1
            counts["instances"] += len(insts)
            obj_ids.update(g["obj_id"] for g in insts)
            if decode_images:
                io.read_image(ds.rgb_path(split, scene_id, im_id))
            counts["masks"] += check_masks(ds, split, scene_id, im_id, len(insts), decode_images)
    load_models_info_checked(ds, obj_ids)
    for oid in sorted(obj_ids):
        p = ds.model_path(oid)
        if not p.is_file():
            raise InvalidInputError(p, f"model of object {oid} is missing")
    return counts
