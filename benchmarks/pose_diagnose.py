"""Which part of a trained pose network fails, on held-back synthetic ROIs beside real ones.

Per instance, with the GT visible box as the ROI (the `eval --oracle-boxes` box) and the GT
pose: the visible-mask IoU of the predicted mask (at map resolution); the predicted full
mask's area over the GT full mask's (the silhouette the refiner fits: a ratio a puts the
refined object about sqrt(a) too near); the median reprojection
error, under the GT pose, of the predicted 2D-3D correspondences inside the predicted and GT
visible masks (px: how good the dense XYZ is); the rotation error of Patch-PnP and of
PnP-RANSAC on those correspondences (deg, the least over the object's symmetries); the
projected-centre error (px) and the depth error (mm) of Patch-PnP. Synthetic: the instances
train-pose held back for its validation curve; real: the test instances of images that
neither a reconstruction nor the network trained on. Needs no mesh: poses and masks only.
Prints per object and mean of the per-instance medians, for both sources, then the same
medians per bin of BOP's visible fraction (all objects together).
Run: .venv/bin/python benchmarks/pose_diagnose.py --workspace WS --dataset WS/lmo
     [--name lmo] [--model WS/pose/lmo] [--max 300]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sgpose_cli.bop import io
from sgpose_cli.bop.names import obj_unit
from sgpose_cli.metrics.pose_diagnostics import DIAGNOSTICS as KEYS, roi_diagnostics
from sgpose_cli.pipeline.eval_model import used_views
from sgpose_cli.geometry import roi as groi
from sgpose_cli.geometry.symmetry import symmetry_rotations
from sgpose_cli.pose.data import index_instances
from sgpose_cli.pose.infer import PoseModel, forward_roi, load_model
from sgpose_cli.pose.train import split_val

VISIB_BINS = ((0.1, 0.5), (0.5, 0.7), (0.7, 0.9), (0.9, 1.01))


def instance_metrics(model: PoseModel, img: np.ndarray, vis_gt: np.ndarray,
                     full_gt: np.ndarray, it, syms: np.ndarray) -> dict[str, float]:
    """The diagnostics of one instance, its GT visible box as the ROI."""
    f = forward_roi(model, img, it.K, it.obj_id, it.bbox_visib)
    m = model.cfg.in_res // 4
    cut = lambda a: groi.crop(a.astype(np.uint8), f["center"], f["scale"], m,  # noqa: E731
                              nearest=True) > 0
    return roi_diagnostics(f, cut(vis_gt), it.K, it.R, it.t, syms, cut(full_gt))


def instance_rows(model: PoseModel, root: Path, items: list, syms: dict
                  ) -> list[tuple[object, dict[str, float]]]:
    """(instance, its diagnostics) for each of items, each image read once."""
    ds, rows, key, img = io.BopDataset(root), [], None, None
    for it in sorted(items, key=lambda i: (i.split, i.scene, i.im_id)):
        if key != (it.split, it.scene, it.im_id):
            key = (it.split, it.scene, it.im_id)
            img = io.read_image(ds.rgb_path(*key)).astype(np.float32) / 255.0
        vis = io.read_mask(ds.mask_path(it.split, it.scene, it.im_id, it.gt_id, visib=True))
        full = io.read_mask(ds.mask_path(it.split, it.scene, it.im_id, it.gt_id))
        rows.append((it, instance_metrics(model, img, vis, full, it, syms[it.obj_id])))
    return rows


def medians(rows: list[dict[str, float]]) -> dict:
    """The count and the median of each diagnostic over rows."""
    return {"n": len(rows), **{k: finite_stat(np.median, [r[k] for r in rows]) for k in KEYS}}


def per_object(rows: list) -> dict[int, dict]:
    """Per object: the medians over its instances of each diagnostic, and the count."""
    by: dict[int, list] = {}
    for it, r in rows:
        by.setdefault(it.obj_id, []).append(r)
    return {o: medians(rs) for o, rs in by.items()}


def by_visibility(rows: list) -> dict[str, dict]:
    """The medians of the instances in each visible-fraction bin, all objects together: the
    occluded instances are where the real depth error is largest."""
    out = {}
    for lo, hi in VISIB_BINS:
        rs = [r for it, r in rows if lo <= it.visib_fract < hi]
        out[f"{lo:.1f}-{min(hi, 1.0):.1f}"] = medians(rs)
    return out


def finite_stat(fn, v: list[float]) -> float:
    """fn (np.median, np.mean) of the finite values; nan when none is (no ROI had 6 pixels
    in both masks)."""
    v = [x for x in v if np.isfinite(x)]
    return float(fn(v)) if v else float("nan")


def print_table(label: str, per_obj: dict, first: str = "object") -> None:
    """One source's table, per object (or bin) and the mean over them."""
    print(f"\n{label}")
    print(f"{first:<12}{'n':>5}" + "".join(f"{k:>16}" for k in KEYS))
    for o, d in sorted(per_obj.items()):
        name = obj_unit(o) if isinstance(o, int) else o
        print(f"{name:<12}{d['n']:>5}" + "".join(f"{d[k]:>16.2f}" for k in KEYS))
    print(f"{'mean':<12}{sum(d['n'] for d in per_obj.values()):>5}" +
          "".join(f"{finite_stat(np.mean, [d[k] for d in per_obj.values()]):>16.2f}"
                  for k in KEYS))


def subsample(items: list, n: int, seed: int = 0) -> list:
    """At most n items, drawn with a fixed seed."""
    if len(items) <= n:
        return items
    return [items[i] for i in sorted(np.random.default_rng(seed).choice(len(items), n, False))]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workspace", type=Path, required=True)
    ap.add_argument("--dataset", type=Path, required=True, help="the real BOP dataset")
    ap.add_argument("--split", default="test")
    ap.add_argument("--name", default="lmo", help="the export WS/bop/NAME")
    ap.add_argument("--model", type=Path, default=None, help="default WS/pose/NAME")
    ap.add_argument("--max", type=int, default=300, help="instances per source")
    a = ap.parse_args()
    export = a.workspace / "bop" / a.name
    model = load_model((a.model or a.workspace / "pose" / a.name) / "model.pt")
    info = io.load_models_info(export / "models" / "models_info.json")
    syms = {o: symmetry_rotations(info[o]) for o in model.classes}
    _, val = split_val(index_instances(export, ["train_pbr"], model.classes), model.cfg)
    used = used_views(a.workspace, model.classes)
    real = [i for i in index_instances(a.dataset, [a.split], model.classes)
            if (i.scene, i.im_id) not in model.real_images
            and (i.scene, i.im_id, i.obj_id) not in used]
    print(f"{a.workspace}: GT visible boxes; medians per object "
          f"(corr_px: predicted correspondences reprojected with the GT pose)")
    for label, root, items in ((f"synthetic, held back from training ({export})", export,
                                subsample(val, a.max)),
                               (f"real, {a.dataset.name} {a.split} (images trained on left out)",
                                a.dataset, subsample(real, a.max))):
        rows = instance_rows(model, root, items, syms)
        print_table(label, per_object(rows))
        print_table(f"{label}: by BOP's visible fraction, all objects (mean: over the bins)",
                    by_visibility(rows), "visible")


if __name__ == "__main__":
    main()
