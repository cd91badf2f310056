"""The views file (`<ws>/views/obj_XXXXXX/views.json`) and its contact sheet (views.png)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from sgpose_cli.bop import io
from sgpose_cli.bop.names import obj_unit
from sgpose_cli.errors import InvalidInputError
from sgpose_cli.steps.atomic import atomic_write_text
from sgpose_cli.views.select import Candidate, view_record

VIEWS_FORMAT = "sgpose-views-1"


def views_path(workspace: Path, obj_id: int) -> Path:
    """An object's views file: WORKSPACE/views/obj_XXXXXX/views.json."""
    return Path(workspace) / "views" / obj_unit(obj_id) / "views.json"


def build_views_doc(ds: io.BopDataset, split: str, scene_id: int, obj_id: int,
                    chosen: list[Candidate], held: list[Candidate], params: dict[str, Any]
                    ) -> dict[str, Any]:
    """The views document: chosen views and held-out instances with dataset-relative paths."""
    def rec(c: Candidate) -> dict[str, Any]:
        rel = lambda p: str(Path(p).relative_to(ds.root))  # noqa: E731
        return view_record(c, rel(ds.rgb_path(split, scene_id, c.im_id)),
                           rel(ds.mask_path(split, scene_id, c.im_id, c.gt_id)),
                           rel(ds.mask_path(split, scene_id, c.im_id, c.gt_id, visib=True)))
    return {"format": VIEWS_FORMAT, "dataset": str(ds.root.resolve()), "split": split,
            "scene_id": scene_id, "obj_id": obj_id, "params": params,
            "selected": [rec(c) for c in chosen], "heldout": [rec(c) for c in held]}


def write_views(path: Path, doc: dict[str, Any]) -> None:
    atomic_write_text(path, json.dumps(doc, indent=1, sort_keys=True))


def load_views(path: str | Path) -> dict[str, Any]:
    """Read and check a views file (used by reconstruct and evaluation)."""
    path = Path(path)
    doc = io.load_json(path)
    if not isinstance(doc, dict) or doc.get("format") != VIEWS_FORMAT:
        raise InvalidInputError(path, f"not a views file (expected format {VIEWS_FORMAT})",
                                key="format")
    for key in ("dataset", "split", "scene_id", "obj_id", "selected", "heldout"):
        if key not in doc:
            raise InvalidInputError(path, "missing", key=key)
    for i, v in enumerate(doc["selected"]):
        for f in ("im_id", "rgb", "cam_K", "cam_R_m2c", "cam_t_m2c"):
            if f not in v:
                raise InvalidInputError(path, "missing", key=f"selected[{i}].{f}")
    return doc


def contact_sheet(ds_root: Path, doc: dict[str, Any], out: Path, thumb: int = 160) -> None:
    """A PNG of the chosen views, cropped around the object, visible-mask outline in green."""
    import cv2

    tiles = []
    for v in doc["selected"]:
        img = io.read_image(ds_root / v["rgb"])
        mpath = ds_root / v["mask_visib"]
        if mpath.is_file():
            m = io.read_mask(mpath).astype(np.uint8)
            cnts, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
            img = img.copy()
            cv2.drawContours(img, cnts, -1, (0, 255, 0), 1)
        K = np.asarray(v["cam_K"]).reshape(3, 3)
        c = K @ np.asarray(v["cam_t_m2c"], float)
        u, w_ = int(c[0] / c[2]), int(c[1] / c[2])
        half = 100
        pad = cv2.copyMakeBorder(img, half, half, half, half, cv2.BORDER_CONSTANT)
        crop = pad[w_:w_ + 2 * half, u:u + 2 * half]
        crop = cv2.resize(crop, (thumb, thumb), interpolation=cv2.INTER_AREA)
        cv2.putText(crop, str(v["im_id"]), (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(crop)
    cols = min(5, len(tiles))
    rows = -(-len(tiles) // cols)
    sheet = np.zeros((rows * thumb, cols * thumb, 3), np.uint8)
    for i, t in enumerate(tiles):
        r, c = divmod(i, cols)
        sheet[r * thumb:(r + 1) * thumb, c * thumb:(c + 1) * thumb] = t
    io.write_image(out, sheet)


def workspace_obj_names(workspace: Path) -> dict[str, int]:
    """Object names declared by the datasets of the workspace's views files (name -> id)."""
    from sgpose_cli.bop.dataset import dataset_obj_names

    names: dict[str, int] = {}
    for vf in sorted(Path(workspace).glob("views/obj_*/views.json")):
        try:
            root = Path(json.loads(vf.read_text())["dataset"])
            if root.is_dir():
                names.update(dataset_obj_names(io.BopDataset(root)))
        except (OSError, KeyError, json.JSONDecodeError, InvalidInputError):
            continue
    return names
