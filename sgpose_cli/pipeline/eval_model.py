"""`sgpose eval --model`: poses of a trained network on real images, written as a BOP results
CSV and scored by the same code as `eval --results` (so every metric stays exact to
bop_toolkit), with the per-instance inference time and a sheet of pose overlays."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from sgpose_cli.bop import io
from sgpose_cli.bop.results import format_results
from sgpose_cli.errors import InvalidInputError
from sgpose_cli.pipeline.common import StepContext
from sgpose_cli.steps.atomic import atomic_write_text
from sgpose_cli.views.views_file import load_views, views_path


def used_views(ws: Path, obj_ids: list[int]) -> set[tuple[int, int, int]]:
    """(scene, im_id, obj_id) of the images each object's reconstruction used."""
    out = set()
    for o in obj_ids:
        vf = views_path(ws, o)
        if vf.is_file():
            d = load_views(vf)
            out |= {(d["scene_id"], r["im_id"], o) for r in d["selected"]}
    return out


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


def box_corners(lo: np.ndarray, size: np.ndarray) -> np.ndarray:
    """(8,3) corners of a box (m)."""
    return np.array([[lo[0] + i * size[0], lo[1] + j * size[1], lo[2] + k * size[2]]
                     for i in (0, 1) for j in (0, 1) for k in (0, 1)])


def overlay_sheet(path: Path, items: list[dict], n: int = 6) -> None:
    """Images with predicted (green) and GT (blue) projected 3D boxes, cropped to the object."""
    import cv2

    from sgpose_cli.figures import Panel, save_grid
    edges = [(0, 1), (0, 2), (1, 3), (2, 3), (4, 5), (4, 6), (5, 7), (6, 7), (0, 4), (1, 5),
             (2, 6), (3, 7)]
    rows = []
    for it in items[:n]:
        img = it["img"].copy()
        for (R, t), col in (((it["R_gt"], it["t_gt"]), (40, 90, 255)),
                            ((it["R"], it["t"]), (40, 220, 40))):
            P = it["corners"] @ R.T + t / 1000.0
            uv = (P @ it["K"].T)[:, :2] / P[:, 2:3]
            for a, b in edges:
                cv2.line(img, tuple(int(v) for v in uv[a]), tuple(int(v) for v in uv[b]), col, 2)
        x, y, w, h = (int(v) for v in it["bbox"])
        m = max(w, h)
        cy, cx = y + h // 2, x + w // 2
        crop = img[max(0, cy - m):cy + m, max(0, cx - m):cx + m]
        rows.append([Panel(cv2.resize(crop, (256, 256)))])
    if rows:
        save_grid(path, [[r[0] for r in rows]], [f"{it['label']}" for it in items[:n]],
                  tile_in=2.4)


def _boxes(scene, im: int, insts: list[dict], o: int, dets, n_inst: int) -> list:
    """(box xywh, score) of object o in image im: GT visible boxes, or the top detections."""
    if dets is None:
        return [(scene.gt_info[im][k]["bbox_visib"], 1.0) for k, g in enumerate(insts)
                if g["obj_id"] == o and scene.gt_info[im][k]["px_count_visib"] > 0]
    return sorted(((d["bbox"], d["score"]) for d in dets.get((scene.scene_id, im), [])
                   if d["obj_id"] == o), key=lambda b: -b[1])[:n_inst]


def _nearest_gt(info: list[dict], insts: list[dict], o: int, box) -> dict:
    """The GT instance of object o whose visible box overlaps `box` (x, y, w, h) most."""
    def iou(b):
        x0, y0 = max(box[0], b[0]), max(box[1], b[1])
        x1, y1 = min(box[0] + box[2], b[0] + b[2]), min(box[1] + box[3], b[1] + b[3])
        inter = max(0.0, x1 - x0) * max(0.0, y1 - y0)
        return inter / max(1e-9, box[2] * box[3] + b[2] * b[3] - inter)
    k = max((k for k, g in enumerate(insts) if g["obj_id"] == o),
            key=lambda k: iou(info[k]["bbox_visib"]))
    return insts[k]


def _estimate_image(model, img, scene, im: int, insts: list[dict], objs: list[int], dets,
                    solver: str, targets: list, times: list, overlays: list) -> list[dict]:
    """Estimates of one image's target objects; appends its targets, times and overlays."""
    from sgpose_cli.pose.infer import estimate

    K = scene.camera[im]["cam_K"]
    img_f = img.astype(np.float32) / 255.0         # once per image, not per instance
    per_image = []
    for o in objs:
        n_inst = sum(g["obj_id"] == o for g in insts)
        targets.append({"scene_id": scene.scene_id, "im_id": im, "obj_id": o,
                        "inst_count": n_inst})
        for box, s_box in _boxes(scene, im, insts, o, dets, n_inst):
            e = estimate(model, img_f, K, o, np.asarray(box, float), solver)
            per_image.append({"scene_id": scene.scene_id, "im_id": im, "obj_id": o,
                              "score": e["score"] * s_box, "R": e["R"],
                              "t": e["t"].reshape(3, 1)})
            times.append(e["time_s"])
            if len(overlays) < 6:
                g = _nearest_gt(scene.gt_info[im], insts, o, box)
                overlays.append({"img": img, "K": K, "R": e["R"], "t": e["t"],
                                 "R_gt": g["cam_R_m2c"], "t_gt": g["cam_t_m2c"].reshape(3),
                                 "bbox": box, "corners": box_corners(model.lo[o], model.size[o]),
                                 "label": f"obj {o}, image {im}"})
    total = float(sum(times[len(times) - len(per_image):])) if per_image else 0.0
    for e in per_image:
        e["time"] = total          # bop_toolkit: one time per image
    return per_image


def run_eval_model(ctx: StepContext, dataset: Path, model_dir: Path, split: str = "test",
                   oracle_boxes: bool = False, detections: Path | None = None,
                   solver: str = "patch-pnp", out: Path | None = None):
    """Estimate and score; returns (the eval step's result, its document, labels, extras)."""
    from sgpose_cli.bop.dataset import load_scene
    from sgpose_cli.pipeline.evaluate import run_eval
    from sgpose_cli.pose.infer import load_model

    mp = Path(model_dir) / "model.pt"
    if not mp.is_file():
        raise InvalidInputError(mp, "no trained model (`sgpose train-pose` writes it)")
    if oracle_boxes == (detections is not None):
        from sgpose_cli.errors import UsageError
        raise UsageError("give exactly one box source: --oracle-boxes or --detections FILE")
    model = load_model(mp)
    ds = io.BopDataset(dataset)
    dets = load_detections(detections) if detections is not None else None
    tpath = ds.targets_path()
    wanted: dict[tuple[int, int], set[int]] | None = None      # (scene, im) -> target objects
    if tpath.is_file():
        wanted = {}
        for t in io.load_targets(tpath):
            wanted.setdefault((t["scene_id"], t["im_id"]), set()).add(t["obj_id"])
    used = used_views(ctx.workspace, model.classes)
    ests, overlays, times, skipped, trained = [], [], [], 0, 0
    targets = []
    for sc in ds.scene_ids(split):
        scene = load_scene(ds, split, sc, need_info=True)
        for im, insts in sorted(scene.gt.items()):
            want = {g["obj_id"] for g in insts} if wanted is None else \
                wanted.get((sc, im), set())
            want = {o for o in want if o in model.classes}
            if (sc, im) in model.real_images:        # trained on: scored for no object
                trained += len(want)
                continue
            skipped += sum((sc, im, o) in used for o in want)
            want = {o for o in want if (sc, im, o) not in used}
            if not want:
                continue
            img = io.read_image(ds.rgb_path(split, sc, im))
            per_image = _estimate_image(model, img, scene, im, insts, sorted(want), dets,
                                        solver, targets, times, overlays)
            ests += per_image
    # BOP's METHOD_DATASET-SPLIT name; the solver is part of the method (both can be kept)
    name = f"sgpose-{Path(model_dir).name}-{solver}_{ds.root.name}-{split}"
    res_dir = ctx.workspace / "results"
    csv = res_dir / f"{name}.csv"
    atomic_write_text(csv, format_results(ests))
    tfile = res_dir / f"{name}_targets.json"
    atomic_write_text(tfile, json.dumps(targets))
    overlay_sheet(res_dir / f"{name}_overlays.png", overlays)
    res, doc, label = run_eval(ctx, dataset, csv, split, tfile, None, out)
    extras = {"results": str(csv), "targets": str(tfile), "excluded_reconstruction_views":
              skipped, "excluded_real_training_images": trained,
              "boxes": "oracle (GT bbox_visib)" if dets is None else str(detections),
              "solver": solver, "instances": len(times),
              "ms_per_instance": round(1000 * float(np.mean(times)), 2) if times else None,
              "overlays": str(res_dir / f"{name}_overlays.png")}
    return res, {**doc, **extras}, label
