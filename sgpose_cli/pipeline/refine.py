"""`sgpose refine` as a step: the poses of any BOP results CSV refined against the real images
with the workspace's object Gaussians, one unit per scene (a partial CSV under
WORKSPACE/refine/NAME/), then the refined CSV WORKSPACE/results/METHOD-refined_DATASET-SPLIT.csv
with each image's refinement seconds added to its time.

Masks (what the silhouette term compares with), per estimate: `--masks FILE` (a BOP22
segmentation file, the mask of the same object whose box overlaps the estimate's projection
most, taken as its visible mask; the start's depth is held unless `file_mask_depth`),
`--model DIR` (our network's visible and full masks on the estimate's projected box),
`--masks oracle` (the dataset's GT masks of the nearest GT instance: an upper bound, labelled
so), or none (the colour posterior, the depth held)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch

from sgpose_cli import devices
from sgpose_cli.bop import io
from sgpose_cli.bop.dataset import load_scene
from sgpose_cli.bop.detections import load_segmentations, rle_mask
from sgpose_cli.bop.results import check_method_name, format_results, load_results
from sgpose_cli.errors import InvalidInputError, UsageError
from sgpose_cli.geometry.camera import box_iou_xywh, project_centre
from sgpose_cli.pipeline.common import StepContext, StepRun, as_path, resolve_objs
from sgpose_cli.pipeline.reconstruct import splat_dir
from sgpose_cli.refine.calibrate import calibrate_threshold
from sgpose_cli.refine.config import RefineConfig
from sgpose_cli.refine.pose import refine_pose
from sgpose_cli.refine.render import SurfelTensors
from sgpose_cli.refine.rgb import (Observation, mask_trust, network_observation,
                                  projected_box)
from sgpose_cli.steps.atomic import atomic_write_text
from sgpose_cli.steps.config import resolve_checked, save_run_config
from sgpose_cli.splat.object_gaussian import load_object
from sgpose_cli.steps.engine import Unit
from sgpose_cli.views.views_file import load_views, views_path

DEPTH_MODES = ("auto", "on", "off")


def object_surfels(workspace: Path, obj_id: int, cfg: RefineConfig | None = None,
                   device: torch.device | str = "cpu") -> SurfelTensors:
    """The refiner's view of a reconstruction: WORKSPACE/splats/obj_XXXXXX/point_cloud.ply as
    tensors on device, its silhouette threshold calibrated on
    WORKSPACE/views/obj_XXXXXX/views.json when that file exists (exit 3 naming the splat file
    when the object is not reconstructed)."""
    s = SurfelTensors.of(load_object(workspace, obj_id)).to(device)
    vf = views_path(workspace, obj_id)
    if vf.is_file():
        c = cfg or RefineConfig()
        s.threshold = calibrate_threshold(s, load_views(vf), supersample=c.supersample,
                                          reference_side=c.reference_side)
    return s


def refined_name(results: Path) -> str:
    """METHOD-refined_DATASET-SPLIT.csv of METHOD_DATASET-SPLIT.csv (exit 3 for another name)."""
    try:
        check_method_name(results.name)
    except ValueError as e:
        raise InvalidInputError(results, str(e).split(": ", 1)[-1]) from None
    method, rest = results.stem.split("_", 1)
    return f"{method}-refined_{rest}.csv"


def check_mm(path: Path, ests: list[dict]) -> None:
    """Exit 3 when the translations look like metres (BOP results are in mm)."""
    tz = np.array([abs(float(e["t"][2, 0])) for e in ests])
    if len(tz) and np.median(tz) < 10.0:
        raise InvalidInputError(path, f"translations look like metres (median |t_z| "
                                      f"{np.median(tz):.3g}); BOP results are in mm", key="t")


class MaskSource:
    """The masks of one estimate, from the chosen source (module docstring)."""

    def __init__(self, ds: io.BopDataset, split: str, masks: str | None, model_dir: Path | None):
        self.ds, self.split, self.kind = ds, split, "none"
        self.segs = self.model = None
        if model_dir is not None:
            from sgpose_cli.pose.infer import load_model
            mp = Path(model_dir) / "model.pt"
            if not mp.is_file():
                raise InvalidInputError(mp, "no trained model (`sgpose train-pose` writes it)")
            self.model, self.kind = load_model(mp), "network"
        elif masks == "oracle":
            self.kind = "oracle"
        elif masks:
            self.segs, self.kind = load_segmentations(Path(masks)), "file"

    def get(self, scene, im: int, o: int, img: np.ndarray, K: np.ndarray, box: list,
            t: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None]:
        """(visible, full) mask probabilities (H,W float32) or None."""
        h, w = img.shape[:2]
        if self.kind == "network" and o in self.model.classes:
            from sgpose_cli.pose.infer import forward_roi, image_masks
            return image_masks(forward_roi(self.model, img, K, o, np.asarray(box)), h, w)
        if self.kind == "oracle":
            ks = [k for k, g in enumerate(scene.gt[im]) if g["obj_id"] == o]
            if not ks:
                return None, None
            c = project_centre(K, t)
            k = min(ks, key=lambda k: np.linalg.norm(
                project_centre(K, scene.gt[im][k]["cam_t_m2c"].ravel() / 1000.0) - c))
            vp, fp = (self.ds.mask_path(self.split, scene.scene_id, im, k, visib=v)
                      for v in (True, False))
            vis = io.read_mask(vp).astype(np.float32)
            return vis, io.read_mask(fp).astype(np.float32) if fp.is_file() else None
        if self.kind == "file":
            cands = [d for d in self.segs.get((scene.scene_id, im), []) if d["obj_id"] == o]
            if cands:
                d = max(cands, key=lambda d: box_iou_xywh(box, d["bbox"]) if d["bbox"]
                        else d["score"])
                return rle_mask(d["rle"]).astype(np.float32), None
        return None, None


def refine_scene(ctx: StepContext, ds: io.BopDataset, split: str, scene, ests: list[dict],
                 objects: dict[int, SurfelTensors], masks: MaskSource, depth: str,
                 cfg: RefineConfig) -> list[dict]:
    """The estimates of a loaded scene (`bop.dataset.Scene`) refined (objects outside
    `objects` pass unchanged)."""
    import torch
    torch.set_num_threads(cfg.threads)
    sc = scene.scene_id
    out, label = [], f"refine scene {sc:06d}"
    by_image: dict[int, list[dict]] = {}
    for e in ests:
        by_image.setdefault(e["im_id"], []).append(e)
    done = 0
    for im, group in sorted(by_image.items()):
        img = io.read_image(ds.rgb_path(split, sc, im)).astype(np.float32) / 255.0
        K = scene.camera[im]["cam_K"]
        dpath = ds.depth_path(split, sc, im)
        dmap = (io.read_image(dpath).astype(np.float32) * scene.camera[im].get("depth_scale", 1.0)
                / 1000.0) if depth != "off" and dpath.is_file() else None
        seconds, rows = 0.0, []
        for e in group:
            o, R, t = e["obj_id"], e["R"], e["t"].ravel() / 1000.0
            if o not in objects:
                rows.append(dict(e))
                continue
            s = objects[o]
            vis, full = masks.get(scene, im, o, img, K, projected_box(s, K, R, t), t)
            obs = network_observation(cfg, img, K, vis, full, dmap) \
                if masks.kind == "network" and vis is not None else \
                Observation(img, K, vis, full, dmap, **mask_trust(cfg, masks.kind))
            if obs is None:
                rows.append(dict(e))            # occluded, as its masks say: left as it is
                continue
            r = refine_pose(s, obs, [(R, t)], cfg, use_depth=dmap is not None)
            seconds += r.seconds
            rows.append({**e, "R": r.R, "t": (r.t * 1000.0).reshape(3, 1)})
            done += 1
            ctx.progress(label, done, len(ests), f"{r.seconds * 1000:.0f} ms")
        for r in rows:                          # bop_toolkit: one time per image
            r["time"] = max(float(r["time"]), 0.0) + seconds
        out += rows
    return out


def run_refine(ctx: StepContext, dataset: Path, results: Path, split: str = "test",
               objs: list[str] | None = None, masks: str | None = None,
               model_dir: Path | None = None, depth: str = "auto",
               cli_values: dict | None = None) -> StepRun:
    """Refine a results CSV (config: CLI > env > toml > defaults); outputs: the refined CSV."""
    from sgpose_cli.bop.dataset import dataset_obj_names

    ws = ctx.workspace
    cfg: RefineConfig = resolve_checked("refine", RefineConfig(), cli_values or {}, ws, ctx.log)
    dev = devices.resolve_device(cfg.device)
    cfg = dataclasses.replace(cfg, device=str(dev))      # the resolved device, as a value
    if depth not in DEPTH_MODES:
        raise UsageError(f"invalid value for --depth: {depth!r} ({', '.join(DEPTH_MODES)})")
    ds = io.BopDataset(dataset)
    results = Path(results)
    name = refined_name(results)
    scenes = {sc: load_scene(ds, split, sc) for sc in ds.scene_ids(split)}
    known = {(sc, im) for sc, scene in scenes.items() for im in scene.gt}
    ests = load_results(results, known)
    check_mm(results, ests)
    wanted = set(resolve_objs(objs or [], dataset_obj_names(ds))) or {e["obj_id"] for e in ests}
    ids = sorted(wanted & {e["obj_id"] for e in ests})
    if depth == "on" and not any(ds.depth_path(split, sc, im).is_file() for sc, im in known):
        raise UsageError(f"--depth on: split {split!r} of {ds.root} has no depth images")
    objects = {o: object_surfels(ws, o, cfg, dev) for o in ids}
    source = MaskSource(ds, split, masks, model_dir)
    part_dir = ws / "refine" / Path(name).stem
    params = {**devices.hashed(dataclasses.asdict(cfg)), "dataset": as_path(ds.root),
              "split": split,
              "objects": ids, "masks": masks if masks in (None, "oracle") else as_path(masks),
              "model": as_path(model_dir), "depth": depth}
    inputs = [results] + [splat_dir(ws, o) / "point_cloud.ply" for o in ids] + \
        ([Path(masks)] if masks not in (None, "oracle") else []) + \
        ([Path(model_dir) / "model.pt"] if model_dir is not None else [])

    def unit(sc: int) -> Unit:
        part = part_dir / f"{sc:06d}.csv"
        mine = [e for e in ests if e["scene_id"] == sc]

        def run() -> dict:
            rows = refine_scene(ctx, ds, split, scenes[sc], mine, objects, source, depth, cfg)
            atomic_write_text(part, format_results(rows))
            return {"estimates": len(rows), "device": devices.describe(dev)}
        return Unit(f"{Path(name).stem}-{sc:06d}", {**params, "scene": sc}, inputs, [part],
                    run=run)

    todo = sorted({e["scene_id"] for e in ests})
    res = ctx.engine("refine").run([unit(sc) for sc in todo])
    out = ws / "results" / name
    if not ctx.dry_run:
        save_run_config(ws, "refine", cfg)
        if all((part_dir / f"{sc:06d}.csv").is_file() for sc in todo):
            rows = [r for sc in todo for r in load_results(part_dir / f"{sc:06d}.csv")]
            atomic_write_text(out, format_results(rows))
    return StepRun(res, {"results": str(out), "masks": source.kind})
