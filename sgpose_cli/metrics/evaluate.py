"""`sgpose eval` as a library call: load GT and eval models, score a results file, write reports.

GT meshes (`models_eval/`, else `models/`) are read here for scoring only.
"""

from __future__ import annotations

import csv
import io as _io
import json
from pathlib import Path
from typing import Any

import numpy as np

from sgpose_cli.bop import io
from sgpose_cli.bop.dataset import image_size, load_models_info_checked, load_scene
from sgpose_cli.bop.names import SYMMETRIC_OBJ_IDS
from sgpose_cli.bop.results import load_results
from sgpose_cli.errors import InvalidInputError
from sgpose_cli.metrics.bop_eval import ERROR_KEYS, GTImage, object_data, score, targets_from_gt
from sgpose_cli.metrics.vsd import VSD_DELTA_MM, VSD_TAUS, vsd
from sgpose_cli.steps.atomic import atomic_write_text


def load_gt(ds: io.BopDataset, split: str
            ) -> tuple[dict[tuple[int, int], GTImage], list[Path], tuple[int, int]]:
    """GT of every image of a split keyed by (scene_id, im_id), the files read, and the image
    size (width, height)."""
    gt: dict[tuple[int, int], GTImage] = {}
    files: list[Path] = []
    size = None
    for sid in ds.scene_ids(split):
        sc = load_scene(ds, split, sid)
        if size is None:
            size = image_size(ds, split, sc)
        files += [sc.gt_path, ds.scene_file(split, sid, "scene_camera.json")]
        if sc.gt_info is not None:
            files.append(sc.info_path)
        for im_id, insts in sc.gt.items():
            vis = ([float(g["visib_fract"]) for g in sc.gt_info[im_id]] if sc.gt_info
                   else [1.0] * len(insts))
            gt[(sid, im_id)] = GTImage([g["obj_id"] for g in insts],
                                       [g["cam_R_m2c"] for g in insts],
                                       [g["cam_t_m2c"] for g in insts], vis,
                                       sc.camera[im_id]["cam_K"],
                                       sc.camera[im_id]["depth_scale"])
    if size is None:
        raise InvalidInputError(ds.split_dir(split), "split has no scene folder")
    return gt, files, size


def symmetric_ids(ds: io.BopDataset, models_info: dict[int, dict]) -> set[int]:
    """Objects scored with ADI: those with symmetries in models_info (for LM/LM-O this is
    exactly bop_toolkit's list {10, 11} / {3, 7, 10, 11} restricted to the present objects)."""
    sym = {o for o, i in models_info.items()
           if i.get("symmetries_discrete") or i.get("symmetries_continuous")}
    name = ds.root.name.lower()
    if name in SYMMETRIC_OBJ_IDS:
        sym = {o for o in SYMMETRIC_OBJ_IDS[name] if o in models_info}
    return sym


def dataset_obj_ids(ds: io.BopDataset) -> list[int]:
    """Object ids a dataset has models for (models_eval/ or models/)."""
    for eval_models in (True, False):
        p = ds.models_dir(eval_models) / "models_info.json"
        if p.is_file():
            return sorted(io.load_models_info(p))
    return []


def results_warnings(ests: list[dict[str, Any]], diameters: dict[int, float],
                     dataset_objs: set[int]) -> list[str]:
    """What a results file probably got wrong though it parses: objects the dataset lacks,
    duplicate rows, translations in metres (BOP files are mm)."""
    out = []
    unknown = sorted({e["obj_id"] for e in ests} - dataset_objs)
    if unknown:
        lines = [e["line"] for e in ests if e["obj_id"] == unknown[0]][:3]
        out.append(f"obj_id {unknown[0]} (lines {lines}) is not an object of the dataset"
                   + (f" (nor {unknown[1:]})" if len(unknown) > 1 else "")
                   + ": those rows are not scored")
    seen: dict[tuple, int] = {}
    dups = []
    for e in ests:
        key = (e["scene_id"], e["im_id"], e["obj_id"], e["R"].tobytes(), e["t"].tobytes())
        if key in seen:
            dups.append((e["line"], seen[key]))
        seen.setdefault(key, e["line"])
    if dups:
        out.append(f"{len(dups)} duplicate rows (line {dups[0][0]} repeats line {dups[0][1]})")
    tn = np.median([float(np.linalg.norm(e["t"])) for e in ests])
    diam = np.median([diameters[e["obj_id"]] for e in ests if e["obj_id"] in diameters] or [0])
    if diam > 0 and tn < 0.05 * diam:
        out.append(f"translations look like metres: median |t| {tn:.3g} against a median "
                   f"object diameter of {diam:.1f} mm (BOP results are in mm)")
    return out


def evaluate(dataset: Path, split: str, results_path: Path, targets_path: Path | None = None,
             objects: list[int] | None = None) -> dict[str, Any]:
    """Score a BOP results CSV; returns the score dict (see `bop_eval.score`) plus inputs."""
    ds = io.BopDataset(dataset)
    gt, files, (width, height) = load_gt(ds, split)
    ests = load_results(results_path, known_images=set(gt))
    if not ests:
        raise InvalidInputError(results_path, "holds no estimates (empty, or a header only)")
    tpath = targets_path or ds.targets_path()
    if tpath.is_file():
        targets = io.load_targets(tpath)
        for t in targets:
            if (t["scene_id"], t["im_id"]) not in gt:
                raise InvalidInputError(tpath, f"target image {t['im_id']} of scene "
                                               f"{t['scene_id']} has no ground truth")
        files.append(tpath)
    elif targets_path is not None:
        raise InvalidInputError(tpath, "targets file is missing")
    else:
        targets = targets_from_gt(gt)
    obj_ids = sorted({t["obj_id"] for t in targets})
    if objects:
        obj_ids = [o for o in obj_ids if o in set(objects)]
    info = load_models_info_checked(ds, set(obj_ids), eval_models=True)
    sym = symmetric_ids(ds, info)
    odata = {o: object_data(io.load_ply(ds.model_path(o, eval_models=True)).pts, info[o],
                            o in sym) for o in obj_ids}
    has_depth = all((ds.scene_dir(split, s) / "depth").is_dir() for s in ds.scene_ids(split))
    add_vsd = None
    if has_depth:
        models = {o: io.load_ply(ds.model_path(o, eval_models=True)) for o in obj_ids}
        add_vsd = _vsd_adder(ds, split, gt, models, {o: d.diameter for o, d in odata.items()},
                             width, height)
    res = score(ests, targets, gt, odata, width, add_vsd=add_vsd)
    res["warnings"] = results_warnings(ests, {o: d.diameter for o, d in odata.items()},
                                       set(dataset_obj_ids(ds)))
    if has_depth:
        res["vsd"] = f"computed (delta {VSD_DELTA_MM} mm, tau 0.05..0.50 x diameter)"
        res["bop19_ar"] = res["summary"].get("bop19_ar")   # None when nothing was matched
        res["bop19_ar_note"] = "AR = mean(AR_VSD, AR_MSSD, AR_MSPD)"
    else:
        res["vsd"] = "skipped: the dataset has no depth images"
        res["bop19_ar"] = None
        res["bop19_ar_note"] = "AR = mean(VSD, MSSD, MSPD) cannot be formed without VSD"
    res["inputs"] = [str(p) for p in files + [results_path]]
    res["symmetric_objects"] = sorted(sym)
    res["diameters"] = {o: d.diameter for o, d in odata.items()}
    return res


def _vsd_adder(ds: io.BopDataset, split: str, gt: dict[tuple[int, int], GTImage],
               models: dict[int, io.Model], diameters: dict[int, float], width: int,
               height: int):
    """A callback that adds bop_toolkit's VSD (per tau) to every error record."""
    from sgpose_cli.meshrender.render import render_meshes

    def depth_of(model: io.Model, R, t, K) -> np.ndarray:
        return render_meshes([model], [(R, t)], K, width, height, maps=("depth",))["depth"]

    def add(records: list[dict[str, Any]], ests: list[dict[str, Any]]) -> None:
        by_uid = {id(e): e for e in ests}
        test_depth: dict[tuple[int, int], np.ndarray] = {}
        gt_depth: dict[tuple[int, int, int], np.ndarray] = {}
        for r in records:
            key = (r["scene_id"], r["im_id"])
            g = gt[key]
            if key not in test_depth:
                p = ds.scene_dir(split, r["scene_id"]) / "depth" / f"{r['im_id']:06d}.png"
                test_depth[key] = io.read_image(p).astype(np.float64) * g.depth_scale
            m = models[r["obj_id"]]
            gk = key + (r["gt_id"],)
            if gk not in gt_depth:
                gt_depth[gk] = depth_of(m, g.R[r["gt_id"]], g.t[r["gt_id"]], g.K)
            e = by_uid[r["est_uid"]]
            r["vsd"] = vsd(test_depth[key], depth_of(m, e["R"], e["t"], g.K), gt_depth[gk],
                           g.K, diameters[r["obj_id"]])

    return add


def errors_csv(records: list[dict[str, Any]]) -> str:
    """Per-(estimate, GT) errors for row-by-row comparison with other tools (mm, px, deg)."""
    buf = _io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    has_vsd = bool(records) and "vsd" in records[0]
    vcols = [f"vsd_tau{t:.2f}" for t in VSD_TAUS] if has_vsd else []
    w.writerow(["scene_id", "im_id", "obj_id", "gt_id", "est_line", "score", *ERROR_KEYS,
                *vcols])
    for r in sorted(records, key=lambda r: (r["scene_id"], r["im_id"], r["obj_id"],
                                            r["est_line"], r["gt_id"])):
        w.writerow([r["scene_id"], r["im_id"], r["obj_id"], r["gt_id"], r["est_line"],
                    repr(r["score"]), *(f"{r[k]:.6f}" for k in ERROR_KEYS),
                    *(f"{x:.6f}" for x in (r["vsd"] if has_vsd else []))])
    return buf.getvalue()


def summary_json(res: dict[str, Any]) -> dict[str, Any]:
    """The JSON document of `sgpose eval --json` (no per-pair records)."""
    return {"summary": res["summary"],
            "per_object": {str(k): v for k, v in res["per_object"].items()},
            "n_targets": res["n_targets"], "n_estimates": res["n_estimates"],
            "vsd": res["vsd"], "bop19_ar": res["bop19_ar"],
            "bop19_ar_note": res["bop19_ar_note"],
            "symmetric_objects": res["symmetric_objects"],
            "warnings": res.get("warnings", []),
            "thresholds": {"mssd_x_diameter": res["curves"]["mssd"]["thresholds"],
                           "mspd_px": res["curves"]["mspd"]["thresholds"],
                           "add_s": 0.1, "proj_px": 5, "re_deg": 5, "te_mm": 50}}


def plot_curves(res: dict[str, Any], out: Path, names: dict[int, str]) -> None:
    """PNG: recall against threshold per object for MSSD, MSPD, ADD(S) and Proj."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("mssd", "MSSD threshold (x diameter)"), ("mspd", "MSPD threshold (px @640)"),
              ("add_s", "ADD(S) threshold (x diameter)"), ("proj", "Proj threshold (px)")]
    fig, axes = plt.subplots(1, 4, figsize=(17, 4))
    for ax, (key, label) in zip(axes, panels):
        c = res["curves"][key]
        for o, vals in c["per_object"].items():
            ax.plot(c["thresholds"], vals, marker=".", label=names.get(o, str(o)))
        ax.plot(c["thresholds"], c["recall"], "k--", lw=2, label="all targets")
        ax.set_xlabel(label)
        ax.set_ylabel("recall")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    from sgpose_cli.figures import save_figure
    save_figure(fig, out)


def write_reports(res: dict[str, Any], out_dir: Path, names: dict[int, str]) -> dict[str, str]:
    """summary.json, errors.csv and recall_curves.png in `out_dir`; returns their paths."""
    paths = {"summary": out_dir / "summary.json", "errors": out_dir / "errors.csv",
             "curves": out_dir / "recall_curves.png"}
    atomic_write_text(paths["summary"], json.dumps(summary_json(res), indent=1, sort_keys=True))
    atomic_write_text(paths["errors"], errors_csv(res["records"]))
    plot_curves(res, paths["curves"], names)
    return {k: str(v) for k, v in paths.items()}


def gt_as_results(ds_root: Path, split: str) -> list[dict[str, Any]]:
    """The dataset's GT poses as estimates (score 1, time -1): scores 1.0 on every recall."""
    gt, _, _ = load_gt(io.BopDataset(ds_root), split)
    return [{"scene_id": s, "im_id": i, "obj_id": o, "score": 1.0, "R": R, "t": t, "time": -1.0}
            for (s, i), g in sorted(gt.items()) for o, R, t in zip(g.objs, g.R, g.t)]
