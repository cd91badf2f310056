"""`sgpose eval --model`: poses of a trained network on real images, written as a BOP results
CSV and scored by the same code as `eval --results` (so every metric stays exact to
bop_toolkit), with the per-instance inference time and a sheet of pose overlays."""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from sgpose_cli import devices
from sgpose_cli.bop import io
from sgpose_cli.bop.detections import load_detections
from sgpose_cli.bop.results import format_results
from sgpose_cli.bop.dataset import dataset_obj_names
from sgpose_cli.errors import InvalidInputError, UsageError
from sgpose_cli.geometry.camera import box_iou_xywh, clip_xywh
from sgpose_cli.pipeline.common import StepContext, StepRun, resolve_objs
from sgpose_cli.pose.overlays import PoseOverlay, box_corners, overlay_sheet
from sgpose_cli.refine.box_fit import BoxFitter
from sgpose_cli.refine.pose import Refiner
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


def _boxes(scene, im: int, insts: list[dict], o: int, dets, n_inst: int) -> list:
    """(box xywh, score) of object o in image im: GT visible boxes, or the top detections."""
    if dets is None:
        return [(scene.gt_info[im][k]["bbox_visib"], 1.0) for k, g in enumerate(insts)
                if g["obj_id"] == o and scene.gt_info[im][k]["px_count_visib"] > 0]
    return sorted(((d["bbox"], d["score"]) for d in dets.get((scene.scene_id, im), [])
                   if d["obj_id"] == o), key=lambda b: -b[1])[:n_inst]


def _nearest_gt(info: list[dict], insts: list[dict], o: int, box) -> dict:
    """The GT instance of object o whose visible box overlaps `box` (x, y, w, h) most."""
    k = max((k for k, g in enumerate(insts) if g["obj_id"] == o),
            key=lambda k: box_iou_xywh(box, info[k]["bbox_visib"]))
    return insts[k]


@dataclass
class ImageEstimates:
    """One image's estimates: BOP results rows (R, t mm, score, time = the image's seconds),
    the ROI box of each, its targets and the seconds of each instance."""

    rows: list[dict] = field(default_factory=list)
    boxes: list[list] = field(default_factory=list)
    targets: list[dict] = field(default_factory=list)
    times: list[float] = field(default_factory=list)
    box_fitted: int = 0


def refine_hypotheses(e: dict, K: np.ndarray, solver: str, hold_depth: bool
                      ) -> list[tuple[np.ndarray, np.ndarray]]:
    """The starts (R, t m) of an estimate's refinement: its pose, then the other solver's.
    With the depth held, each is moved along its own ray (its projected centre kept) to the
    network's depth, Patch-PnP's SITE t_z: the refiner cannot move the depth then, so a start
    keeps the one it brings, and EPnP-RANSAC's depth from a small object's correspondences is
    the poorer (on LM-O the render-and-compare cost picked RANSAC's start for 34 of 123
    instances, at a median depth error of 76 against Patch-PnP's 50 mm). An estimate fitted to
    its box (`box_fit_estimate`) holds its fitted depth instead."""
    from sgpose_cli.pose.infer import ransac_pose

    f = e["roi"]
    hyps = [(e["R"], np.asarray(e["t"], float).ravel() / 1000.0)]
    alt = ransac_pose(f, K) if solver == "patch-pnp" else (f["R"], f["t"])
    if alt is not None:
        hyps.append((alt[0], np.asarray(alt[1], float).ravel()))
    if not hold_depth:
        return hyps
    z = float(np.asarray(e["t"] / 1000.0 if e.get("box_fitted") else f["t"], float).ravel()[2])
    return [(R, t * (z / t[2])) for R, t in hyps if t[2] > 0] or hyps[:1]


def box_fit_estimate(fitter: BoxFitter, e: dict, box, K: np.ndarray, o: int,
                     im_wh: tuple[int, int]) -> None:
    """Fit one estimate's translation to its box in place (R held; t mm, the seconds added to
    time_s, `box_fitted` set) where its network masks call the object unoccluded and the box
    lies inside the image (`box_fit.box_encloses_object`)."""
    from sgpose_cli.refine.box_fit import box_encloses_object

    f = e["roi"]
    share = float(f["vis"].sum()) / max(float(f["full"].sum()), 1e-6)
    if not box_encloses_object(box, im_wh, share, fitter.min_visible):
        return
    t0 = time.perf_counter()
    t = fitter.fit(o, e["R"], np.asarray(e["t"], float).ravel() / 1000.0, K, box)
    if t is not None:
        e["t"], e["box_fitted"] = t * 1000.0, True
    e["time_s"] += time.perf_counter() - t0


def make_box_fitter(ctx: StepContext, classes: list[int]) -> BoxFitter:
    """The box fitter of `eval --model --box-fit`, with the refine config resolved from the
    workspace (`box_fitter`)."""
    from sgpose_cli.refine.config import RefineConfig
    from sgpose_cli.steps.config import resolve_checked

    return box_fitter(ctx.workspace, classes,
                      resolve_checked("refine", RefineConfig(), {}, ctx.workspace, ctx.log))


def box_fitter(workspace: Path, classes: list[int], cfg) -> BoxFitter:
    """Every class's opaque surfel centres from the workspace (exit 3 naming a missing
    reconstruction), the depth scale calibrated on its views file (1 without one), the gate
    and weights from the RefineConfig cfg (`box_min_visible`, `box_noise_px`, ...)."""
    from sgpose_cli.refine.box_fit import calibrate_box_depth, hull_points
    from sgpose_cli.splat.object_gaussian import load_object

    points, scale = {}, {}
    for o in classes:
        points[o] = hull_points(load_object(workspace, o).opaque)
        vf = views_path(workspace, o)
        scale[o] = calibrate_box_depth(points[o], load_views(vf)) if vf.is_file() else 1.0
    return BoxFitter(points, scale, cfg.box_min_visible, cfg.box_noise_px, cfg.box_prior_px,
                     cfg.box_prior_depth)


def refine_estimate(refiner: Refiner, e: dict, img_f: np.ndarray, K: np.ndarray, o: int,
                    solver: str) -> None:
    """Refine one estimate in place with the network's own masks, from its pose and the other
    solver's (`refine_hypotheses`; R, t mm; the seconds added to time_s); one whose masks say
    it is occluded (`net_mask_min_visible`) is refined without masks (by default,
    `occluded_without_masks`) or left as it is, and one fitted to its box is left as it is
    (unless `refine_box_fitted`)."""
    from sgpose_cli.pose.infer import image_masks
    from sgpose_cli.refine.pose import refine_pose
    from sgpose_cli.refine.rgb import network_observation

    if e.get("box_fitted") and not refiner.cfg.refine_box_fitted:
        return
    vis, full = image_masks(e["roi"], *img_f.shape[:2])
    obs = network_observation(refiner.cfg, img_f, K, vis, full)
    if obs is None:
        return
    # without masks the refiner holds the depth, as with the network's unless net_mask_depth
    hyps = refine_hypotheses(e, K, solver, obs.hold_depth or not obs.masked)
    r = refine_pose(refiner.objects[o], obs, hyps, refiner.cfg)
    e["R"], e["t"], e["time_s"] = r.R, r.t * 1000.0, e["time_s"] + r.seconds


def estimate_image(model, img: np.ndarray, scene, im: int, objs: list[int], dets, solver: str,
                   refiner: Refiner | None = None, fitter: BoxFitter | None = None,
                   tta: bool = False) -> ImageEstimates:
    """Estimates of the target objects `objs` in image im (img (H,W,3) uint8) of the scene:
    every GT visible box, or the top detections, of each (over jittered ROIs with tta);
    fitted to its box when a fitter is given, then refined when a refiner is given."""
    from sgpose_cli.pose.infer import estimate

    K, insts = scene.camera[im]["cam_K"], scene.gt[im]
    img_f = img.astype(np.float32) / 255.0         # once per image, not per instance
    res = ImageEstimates()
    for o in objs:
        n_inst = sum(g["obj_id"] == o for g in insts)
        res.targets.append({"scene_id": scene.scene_id, "im_id": im, "obj_id": o,
                            "inst_count": n_inst})
        for box, s_box in _boxes(scene, im, insts, o, dets, n_inst):
            box = clip_xywh(box, img.shape[1], img.shape[0])
            if box[2] < 0 or box[3] < 0:               # a detection outside the image
                continue
            e = estimate(model, img_f, K, o, box, solver, tta)
            if fitter is not None:
                box_fit_estimate(fitter, e, box, K, o, (img.shape[1], img.shape[0]))
            if refiner is not None:
                refine_estimate(refiner, e, img_f, K, o, solver)
            res.rows.append({"scene_id": scene.scene_id, "im_id": im, "obj_id": o,
                             "score": e["score"] * s_box, "R": e["R"],
                             "t": e["t"].reshape(3, 1)})
            res.boxes.append(box)
            res.times.append(e["time_s"])
            res.box_fitted += int(bool(e.get("box_fitted")))
    for r in res.rows:
        r["time"] = float(sum(res.times))          # bop_toolkit: one time per image
    return res


def overlays_of(model, img: np.ndarray, scene, im: int, res: ImageEstimates
                ) -> list[PoseOverlay]:
    """The pose overlays of one image's estimates, each beside its nearest GT instance."""
    out = []
    for r, box in zip(res.rows, res.boxes):
        o = r["obj_id"]
        g = _nearest_gt(scene.gt_info[im], scene.gt[im], o, box)
        out.append(PoseOverlay(img, scene.camera[im]["cam_K"], r["R"], r["t"].reshape(3),
                               g["cam_R_m2c"], g["cam_t_m2c"].reshape(3), box,
                               box_corners(model.lo[o], model.size[o]), f"obj {o}, image {im}"))
    return out


def make_refiner(ctx: StepContext, classes: list[int], device: torch.device) -> Refiner:
    """The refiner of `eval --model --refine`: every class's object Gaussian from the workspace
    (exit 3 naming the missing one) on device, the refine config (env > toml > defaults)."""
    from sgpose_cli.refine.config import RefineConfig
    from sgpose_cli.pipeline.refine import object_surfels
    from sgpose_cli.steps.config import resolve_checked

    cfg = resolve_checked("refine", RefineConfig(), {}, ctx.workspace, ctx.log)
    return Refiner({o: object_surfels(ctx.workspace, o, cfg, device) for o in classes}, cfg)


def _wanted(ds: io.BopDataset, targets: Path | None = None
            ) -> dict[tuple[int, int], set[int]] | None:
    """Target objects by (scene, im) of the targets file (default: the dataset's); None
    without one."""
    tpath = Path(targets) if targets is not None else ds.targets_path()
    if not tpath.is_file():
        return None
    wanted: dict[tuple[int, int], set[int]] = {}
    for t in io.load_targets(tpath):
        wanted.setdefault((t["scene_id"], t["im_id"]), set()).add(t["obj_id"])
    return wanted


def _estimate_split(ctx: StepContext, ds: io.BopDataset, split: str, model, dets, solver: str,
                    refiner: Refiner | None, targets: Path | None = None,
                    only: set[int] | None = None, fitter: BoxFitter | None = None,
                    tta: bool = False) -> tuple[list, list, list, list, int, int, int]:
    """(estimates, targets, seconds per instance, overlays, targets excluded as reconstruction
    views, targets excluded as real training images, estimates fitted to their boxes) of
    every image of the split."""
    from sgpose_cli.bop.dataset import load_scene

    wanted = _wanted(ds, targets)
    used = used_views(ctx.workspace, model.classes)
    ests, overlays, times, targets, skipped, trained, fitted = [], [], [], [], 0, 0, 0
    for sc in ds.scene_ids(split):
        scene = load_scene(ds, split, sc, need_info=True)
        for im, insts in sorted(scene.gt.items()):
            want = {g["obj_id"] for g in insts} if wanted is None else \
                wanted.get((sc, im), set())
            want = {o for o in want if o in model.classes and (only is None or o in only)}
            if (sc, im) in model.real_images:        # trained on: scored for no object
                trained += len(want)
                continue
            skipped += sum((sc, im, o) in used for o in want)
            want = {o for o in want if (sc, im, o) not in used}
            if not want:
                continue
            img = io.read_image(ds.rgb_path(split, sc, im))
            res = estimate_image(model, img, scene, im, sorted(want), dets, solver, refiner,
                                 fitter, tta)
            ests += res.rows
            targets += res.targets
            times += res.times
            fitted += res.box_fitted
            if len(overlays) < 6:
                overlays += overlays_of(model, img, scene, im, res)[:6 - len(overlays)]
    return ests, targets, times, overlays, skipped, trained, fitted


def _detections(ctx: StepContext, path: Path | None, only: set[int], classes: list[int]
                ) -> dict | None:
    """The detection file's boxes by (scene, im) (None without one); exit 3 when it holds no
    box of the objects scored, a log line for the classes the model lacks."""
    dets = load_detections(path) if path is not None else None
    if dets:
        ids = {d["obj_id"] for image_dets in dets.values() for d in image_dets}
        if not ids & only:
            raise InvalidInputError(path, f"no detection of the objects scored "
                                          f"{sorted(only)}: its obj_ids are {sorted(ids)}")
        if ids - set(classes):
            ctx.log(f"eval: ignoring the detections of obj_ids {sorted(ids - set(classes))}"
                    f" in {path}: the model has no such class")
    return dets


def run_eval_model(ctx: StepContext, dataset: Path, model_dir: Path, split: str = "test",
                   oracle_boxes: bool = False, detections: Path | None = None,
                   solver: str = "patch-pnp", out: Path | None = None, refine: bool = False,
                   targets_path: Path | None = None, objs: list[str] | None = None,
                   device: str | None = None, box_fit: bool = False, tta: bool = False
                   ) -> StepRun:
    """Estimate (fit to the boxes and refine, on the workspace's object Gaussians) and score;
    outputs: the eval document with this step's extras (`doc`) and the dataset's object labels
    (`labels`); targets_path: a targets file instead of the dataset's; objs: score only these
    (each must be one of the model's classes: exit 2 otherwise); device: a --device value;
    box_fit: fit each translation to its box first (`make_box_fitter`); tta: Patch-PnP's pose
    averaged over jittered ROIs (`pose.infer.forward_roi`)."""
    from sgpose_cli.pipeline.evaluate import run_eval
    from sgpose_cli.pose.infer import load_model

    dev = devices.resolve_device(device)        # a usage error before any input's
    mp = Path(model_dir) / "model.pt"
    if not mp.is_file():
        raise InvalidInputError(mp, "no trained model (`sgpose train-pose` writes it)")
    if oracle_boxes == (detections is not None):
        raise UsageError("give exactly one box source: --oracle-boxes or --detections FILE")
    if tta and solver != "patch-pnp":
        raise UsageError("--tta goes with --solver patch-pnp (it averages Patch-PnP's poses)")
    model = load_model(mp, dev)
    ds = io.BopDataset(dataset)
    only = set(resolve_objs(objs, dataset_obj_names(ds))) if objs else set(model.classes)
    lacking = sorted(only - set(model.classes))
    if lacking:
        raise UsageError(f"--obj {lacking[0]}: the model {mp} has no such class (its "
                         f"classes: {model.classes})")
    refiner = make_refiner(ctx, sorted(only), dev) if refine else None
    fitter = make_box_fitter(ctx, sorted(only)) if box_fit else None
    dets = _detections(ctx, detections, only, model.classes)
    ests, targets, times, overlays, skipped, trained, fitted = _estimate_split(
        ctx, ds, split, model, dets, solver, refiner, targets_path, only, fitter, tta)
    if not ests:           # nothing to score: write no header-only CSV or targets file
        raise InvalidInputError(detections or dataset, f"no instance of {sorted(only)} to "
                                                       f"estimate in split {split}")
    # BOP's METHOD_DATASET-SPLIT name; the solver is part of the method (both can be kept)
    name = f"sgpose-{Path(model_dir).name}-{solver}{'-tta' if tta else ''}" \
           f"{'-boxfit' if box_fit else ''}" \
           f"{'-refined' if refine else ''}_" \
           f"{ds.root.name}-{split}"
    res_dir = ctx.workspace / "results"
    csv = res_dir / f"{name}.csv"
    atomic_write_text(csv, format_results(ests))
    tfile = res_dir / f"{name}_targets.json"
    atomic_write_text(tfile, json.dumps(targets))
    overlay_sheet(res_dir / f"{name}_overlays.png", overlays)
    run = run_eval(ctx, dataset, csv, split, tfile, None, out)
    extras = {"results": str(csv), "targets": str(tfile), "excluded_reconstruction_views":
              skipped, "excluded_real_training_images": trained,
              "boxes": "oracle (GT bbox_visib)" if dets is None else str(detections),
              "solver": solver, "tta": tta, "refined": refine, "device": devices.describe(dev),
              "box_fit": _box_fit_doc(fitter, fitted), "instances": len(times),
              "ms_per_instance": round(1000 * float(np.mean(times)), 2) if times else None,
              "overlays": str(res_dir / f"{name}_overlays.png")}
    return StepRun(run.results, {**run.outputs, "doc": {**run.outputs["doc"], **extras}})


def _box_fit_doc(fitter: BoxFitter | None, fitted: int) -> dict | None:
    """The eval document's box_fit entry: estimates fitted, the gate, each object's depth
    calibration; None without --box-fit."""
    if fitter is None:
        return None
    return {"fitted": fitted, "min_visible": fitter.min_visible,
            "depth_scale": {str(o): round(v, 4) for o, v in fitter.depth_scale.items()}}
