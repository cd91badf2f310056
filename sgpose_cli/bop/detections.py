"""2D detection files as BOP methods exchange them: the BOP22 COCO-style list
(`[{scene_id, image_id, category_id, bbox [x, y, w, h], score}]`, as CNOS writes it) and
GDRNPP's dict (`{"scene/im": [{obj_id, bbox_est, score}]}`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sgpose_cli.bop import io
from sgpose_cli.errors import InvalidInputError


def _box(path: Path, key: str, box) -> list[float]:
    """A detection's [x, y, w, h] (px): four finite numbers with w, h >= 0 (exit 3 naming the
    entry otherwise). Boxes reaching beyond the image are clipped where they are used."""
    b = io.parse_floats(path, key, box, 4)
    if b[2] < 0 or b[3] < 0:
        raise InvalidInputError(path, f"box {b.tolist()} has a negative size", key=key)
    return b.tolist()


def load_detections(path: Path) -> dict[tuple[int, int], list[dict]]:
    """Boxes by (scene, im_id) from the BOP22 COCO list or the GDRNPP dict format."""
    data = io.load_json(path)
    out: dict[tuple[int, int], list[dict]] = {}
    if isinstance(data, list):
        for k, d in enumerate(data):
            try:
                key = (int(d["scene_id"]), int(d["image_id"]))
                out.setdefault(key, []).append({"obj_id": int(d["category_id"]),
                                                "bbox": _box(path, f"[{k}].bbox", d["bbox"]),
                                                "score": float(d["score"])})
            except (KeyError, TypeError, ValueError):
                raise InvalidInputError(path, "expected scene_id, image_id, category_id, bbox, "
                                              "score", key=f"[{k}]") from None
    elif isinstance(data, dict):
        for key, dets in data.items():
            try:
                sc, im = (int(x) for x in str(key).split("/"))
                for d in dets:
                    out.setdefault((sc, im), []).append({"obj_id": int(d["obj_id"]),
                                                         "bbox": _box(path, f"{key}.bbox_est",
                                                                      d["bbox_est"]),
                                                         "score": float(d.get("score", 1.0))})
            except (KeyError, TypeError, ValueError):
                raise InvalidInputError(path, "expected {\"scene/im\": [{obj_id, bbox_est, "
                                              "score}]}", key=str(key)) from None
    else:
        raise InvalidInputError(path, "not a detection file (BOP22 COCO list or GDRNPP dict)")
    return out


def rle_counts(rle: dict) -> list[int]:
    """The run lengths of a COCO RLE: uncompressed (a list) or compressed (pycocotools'
    string: 5 bits a character, a continuation bit, a sign bit, each run after the second
    stored as the difference to the run two before)."""
    counts = rle["counts"]
    if not isinstance(counts, str):
        return [int(c) for c in counts]
    out: list[int] = []
    p = 0
    while p < len(counts):
        x, k, more = 0, 0, True
        while more:
            c = ord(counts[p]) - 48
            x |= (c & 0x1F) << (5 * k)
            more = bool(c & 0x20)
            p += 1
            k += 1
            if not more and (c & 0x10):
                x |= -1 << (5 * k)
        if len(out) > 2:
            x += out[-2]
        out.append(x)
    return out


def rle_mask(rle: dict) -> np.ndarray:
    """The (H,W) bool mask of a COCO RLE (column-major runs, zeros first)."""
    h, w = rle["size"]
    flat = np.zeros(h * w, bool)
    pos, val = 0, False
    for c in rle_counts(rle):
        flat[pos:pos + c] = val
        pos += c
        val = not val
    return flat.reshape((h, w), order="F")


def load_segmentations(path: Path) -> dict[tuple[int, int], list[dict]]:
    """Instance masks by (scene, im_id) from a BOP22 segmentation file (the COCO-style list
    CNOS writes, each with `segmentation` as RLE): {obj_id, score, bbox, rle}."""
    data = io.load_json(path)
    if not isinstance(data, list):
        raise InvalidInputError(path, "not a BOP22 segmentation file (a JSON list)")
    out: dict[tuple[int, int], list[dict]] = {}
    for k, d in enumerate(data):
        try:
            seg = d["segmentation"]
            if not isinstance(seg, dict) or "counts" not in seg or len(seg["size"]) != 2:
                raise TypeError
            out.setdefault((int(d["scene_id"]), int(d["image_id"])), []).append(
                {"obj_id": int(d["category_id"]), "score": float(d.get("score", 1.0)),
                 "bbox": d.get("bbox"), "rle": seg})
        except (KeyError, TypeError, ValueError):
            raise InvalidInputError(path, "expected scene_id, image_id, category_id and an RLE "
                                          "segmentation {counts, size}", key=f"[{k}]") from None
    return out
