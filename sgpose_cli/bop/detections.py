"""2D detection files as BOP methods exchange them: the BOP22 COCO-style list
(`[{scene_id, image_id, category_id, bbox [x, y, w, h], score}]`, as CNOS writes it) and
GDRNPP's dict (`{"scene/im": [{obj_id, bbox_est, score}]}`)."""

from __future__ import annotations

from pathlib import Path

from sgpose_cli.bop import io
from sgpose_cli.errors import InvalidInputError


def load_detections(path: Path) -> dict[tuple[int, int], list[dict]]:
    """Boxes by (scene, im_id) from the BOP22 COCO list or the GDRNPP dict format."""
    data = io.load_json(path)
    out: dict[tuple[int, int], list[dict]] = {}
    if isinstance(data, list):
        for k, d in enumerate(data):
            try:
                key = (int(d["scene_id"]), int(d["image_id"]))
                out.setdefault(key, []).append({"obj_id": int(d["category_id"]),
                                                "bbox": d["bbox"], "score": float(d["score"])})
            except (KeyError, TypeError, ValueError):
                raise InvalidInputError(path, "expected scene_id, image_id, category_id, bbox, "
                                              "score", key=f"[{k}]") from None
    elif isinstance(data, dict):
        for key, dets in data.items():
            try:
                sc, im = (int(x) for x in str(key).split("/"))
                for d in dets:
                    out.setdefault((sc, im), []).append({"obj_id": int(d["obj_id"]),
                                                         "bbox": d["bbox_est"],
                                                         "score": float(d.get("score", 1.0))})
            except (KeyError, TypeError, ValueError):
                raise InvalidInputError(path, "expected {\"scene/im\": [{obj_id, bbox_est, "
                                              "score}]}", key=str(key)) from None
    else:
        raise InvalidInputError(path, "not a detection file (BOP22 COCO list or GDRNPP dict)")
    return out
