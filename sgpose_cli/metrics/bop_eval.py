"""Score pose estimates against BOP ground truth as bop_toolkit does (BOP19 and literature).

Pipeline (bop_toolkit `scripts/eval_calc_errors.py` + `scripts/eval_calc_scores.py`,
`bop_toolkit_lib/pose_matching.py`, `score.py`):
1. Targets: `test_targets_bop19.json` entries (or every GT instance when there is none).
2. For each target (scene, image, object) the top `inst_count` estimates by score (stable sort,
   so ties keep file order); errors of each against every GT instance of that object.
3. Valid GT: per image and object the `inst_count` most visible instances (visib_gt_min = -1).
4. Per threshold: greedy matching in order of decreasing score; an estimate takes the not yet
   matched valid GT with all error elements below the best so far (initialised to the
   threshold, strict `<`). Recall = matched valid GT / valid GT, pooled over targets;
   per object likewise, and the mean over objects.
Errors normalised before thresholding: ad/add/adi/mssd by the diameter, mspd by 640 / width.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import spatial

from sgpose_cli.geometry.symmetry import stack_symmetries, symmetry_transformations
from sgpose_cli.metrics.pose_error_batch import errors_for_pairs

MSSD_THS = [round(x, 2) for x in np.arange(0.05, 0.51, 0.05)]   # x diameter
MSPD_THS = [int(x) for x in np.arange(5, 51, 5)]                 # px at 640 width
ERROR_KEYS = ("add", "adi", "ad", "proj", "re", "te", "mssd", "mspd")


@dataclass
class GTImage:
    """GT of one image: instances (obj_id, R, t), visib fractions, K."""

    objs: list[int]
    R: list[np.ndarray]
    t: list[np.ndarray]
    visib: list[float]
    K: np.ndarray
    depth_scale: float = 1.0


@dataclass
class ObjectData:
    """What scoring needs of an object: eval points (mm), diameter, symmetries, ADI or ADD."""

    pts: np.ndarray
    diameter: float
    syms: list[dict[str, np.ndarray]]
    symmetric: bool
    tree: spatial.cKDTree = field(init=False)

    def __post_init__(self) -> None:
        self.tree = spatial.cKDTree(self.pts)
        self.sym_R, self.sym_t = stack_symmetries(self.syms)


def object_data(pts: np.ndarray, model_info: dict[str, Any], symmetric: bool) -> ObjectData:
    return ObjectData(pts=pts, diameter=float(model_info["diameter"]),
                      syms=symmetry_transformations(model_info), symmetric=symmetric)


def targets_from_gt(gt: dict[tuple[int, int], GTImage]) -> list[dict[str, int]]:
    """Every GT instance as a target (for datasets without a targets file)."""
    out = []
    for (scene_id, im_id), g in sorted(gt.items()):
        counts: dict[int, int] = defaultdict(int)
        for o in g.objs:
            counts[o] += 1
        out += [{"scene_id": scene_id, "im_id": im_id, "obj_id": o, "inst_count": c}
                for o, c in sorted(counts.items())]
    return out


def compute_errors(ests: list[dict[str, Any]], targets: list[dict[str, int]],
                   gt: dict[tuple[int, int], GTImage], objects: dict[int, ObjectData]
                   ) -> list[dict[str, Any]]:
    """Errors of the top-`inst_count` estimates of each target against its object's GTs.

    Returns one record per (estimate, GT instance): ids, score and every error of ERROR_KEYS.
    """
    by_key: dict[tuple[int, int, int], list[dict[str, Any]]] = defaultdict(list)
    for e in ests:
        by_key[(e["scene_id"], e["im_id"], e["obj_id"])].append(e)
    pairs: dict[int, list[tuple[dict, int, GTImage]]] = defaultdict(list)
    for tg in targets:
        key = (tg["scene_id"], tg["im_id"], tg["obj_id"])
        if tg["obj_id"] not in objects or key not in by_key:
            continue
        g = gt[(tg["scene_id"], tg["im_id"])]
        top = sorted(by_key[key], key=lambda e: e["score"], reverse=True)[:tg["inst_count"]]
        for e in top:
            for gt_id, o in enumerate(g.objs):
                if o == tg["obj_id"]:
                    pairs[o].append((e, gt_id, g))
    records = []
    for obj_id, plist in pairs.items():
        od = objects[obj_id]
        errs = errors_for_pairs(
            np.stack([e["R"] for e, _, _ in plist]),
            np.stack([e["t"].reshape(3) for e, _, _ in plist]),
            np.stack([g.R[i] for _, i, g in plist]),
            np.stack([g.t[i].reshape(3) for _, i, g in plist]),
            np.stack([g.K for _, _, g in plist]), od.pts, od.sym_R, od.sym_t, tree=od.tree)
        errs["ad"] = errs["adi"] if od.symmetric else errs["add"]
        for k, (e, gt_id, _) in enumerate(plist):
            records.append({"scene_id": e["scene_id"], "im_id": e["im_id"], "obj_id": obj_id,
                            "est_line": e.get("line", -1), "est_uid": id(e), "gt_id": gt_id,
                            "score": e["score"], **{n: float(errs[n][k]) for n in ERROR_KEYS}})
    return records


def valid_gt_mask(targets: list[dict[str, int]], gt: dict[tuple[int, int], GTImage]
                  ) -> dict[tuple[int, int], list[bool]]:
    """The `inst_count` most visible GT instances per image and object are valid."""
    by_im: dict[tuple[int, int], dict[int, int]] = defaultdict(dict)
    for tg in targets:
        by_im[(tg["scene_id"], tg["im_id"])][tg["obj_id"]] = tg["inst_count"]
    valid = {}
    for key, to_add in by_im.items():
        g = gt[key]
        mask = [False] * len(g.objs)
        left = dict(to_add)
        for gt_id in sorted(range(len(g.objs)), key=lambda i: g.visib[i], reverse=True):
            o = g.objs[gt_id]
            if left.get(o, 0) > 0:
                mask[gt_id] = True
                left[o] -= 1
        valid[key] = mask
    return valid


def match(records: list[dict[str, Any]], valid: dict[tuple[int, int], list[bool]],
          err_fn, ths: list[float]) -> set[tuple[int, int, int]]:
    """Greedy bop_toolkit matching; returns the matched valid GT as (scene, image, gt_id).

    `err_fn(record)` gives the error elements (normalised); `ths` the thresholds, one each.
    """
    groups: dict[tuple[int, int, int], dict[int, dict[str, Any]]] = defaultdict(dict)
    for r in records:
        est = groups[(r["scene_id"], r["im_id"], r["obj_id"])].setdefault(
            r["est_uid"], {"score": r["score"], "errors": {}})
        est["errors"][r["gt_id"]] = err_fn(r)
    matched: set[tuple[int, int, int]] = set()
    for (scene_id, im_id, _), ests in groups.items():
        mask = valid[(scene_id, im_id)]
        taken: set[int] = set()
        for est in sorted(ests.values(), key=lambda e: e["score"], reverse=True):
            best_gt, best = -1, list(ths)
            for gt_id, err in est["errors"].items():
                if not mask[gt_id] or gt_id in taken:
                    continue
                if all(err[i] < best[i] for i in range(len(ths))):
                    best_gt, best = gt_id, err
            if best_gt >= 0:
                taken.add(best_gt)
                matched.add((scene_id, im_id, best_gt))
    return matched


def recalls(matched: set[tuple[int, int, int]], valid: dict[tuple[int, int], list[bool]],
            gt: dict[tuple[int, int], GTImage]) -> tuple[float, dict[int, float]]:
    """(pooled recall, {obj_id: recall}) over the valid GT instances."""
    tot: dict[int, int] = defaultdict(int)
    tp: dict[int, int] = defaultdict(int)
    for (scene_id, im_id), mask in valid.items():
        for gt_id, ok in enumerate(mask):
            if ok:
                o = gt[(scene_id, im_id)].objs[gt_id]
                tot[o] += 1
                tp[o] += (scene_id, im_id, gt_id) in matched
    n = sum(tot.values())
    pooled = sum(tp.values()) / n if n else 0.0
    return pooled, {o: tp[o] / tot[o] for o in sorted(tot)}


AD_CURVE = [round(0.02 * k, 2) for k in range(1, 26)]   # ADD(S) thresholds (x diameter)
PROJ_CURVE = [float(k) for k in range(1, 21)]              # Proj thresholds (px)
SUMMARY_KEYS = ["mssd", "mspd", "add_s_0.1d", "proj_5px", "re_te_5deg_5cm"]


def _curve(records: list[dict], valid, gt, err_fn, ths: list) -> dict[str, Any]:
    """Pooled and per-object recall at each threshold (a threshold may be a list: RE/TE)."""
    per_th = [recalls(match(records, valid, err_fn, th if isinstance(th, list) else [th]),
                      valid, gt) for th in ths]
    obj_ids = sorted(per_th[0][1])
    return {"thresholds": ths, "recall": [p for p, _ in per_th],
            "per_object": {o: [po[o] for _, po in per_th] for o in obj_ids}}


def _tables(curves: dict[str, dict], vsd: tuple[float, dict] | None
            ) -> tuple[dict[int, dict], dict[str, Any]]:
    """Per-object scores and the summary (pooled, mean over objects, BOP19 AR with VSD)."""
    i01, i5 = AD_CURVE.index(0.1), PROJ_CURVE.index(5.0)
    c = curves
    per_object = {o: {**({"vsd": vsd[1][o]} if vsd is not None else {}),
                      "mssd": float(np.mean(c["mssd"]["per_object"][o])),
                      "mspd": float(np.mean(c["mspd"]["per_object"][o])),
                      "add_s_0.1d": c["add_s"]["per_object"][o][i01],
                      "proj_5px": c["proj"]["per_object"][o][i5],
                      "re_te_5deg_5cm": c["rete"]["per_object"][o][0]}
                  for o in sorted(c["mssd"]["per_object"])}
    keys = (["vsd"] if vsd is not None else []) + SUMMARY_KEYS
    summary = {
        **({"vsd": vsd[0]} if vsd is not None else {}),
        "mssd": float(np.mean(c["mssd"]["recall"])),
        "mspd": float(np.mean(c["mspd"]["recall"])),
        "add_s_0.1d": c["add_s"]["recall"][i01],
        "proj_5px": c["proj"]["recall"][i5],
        "re_te_5deg_5cm": c["rete"]["recall"][0],
        "mean_over_objects": {k: float(np.mean([v[k] for v in per_object.values()]))
                              if per_object else 0.0 for k in keys},
    }
    if vsd is not None:  # BOP19 AR = mean of AR_VSD, AR_MSSD, AR_MSPD
        summary["bop19_ar"] = float(np.mean([vsd[0], summary["mssd"], summary["mspd"]]))
    return per_object, summary


def score(ests: list[dict[str, Any]], targets: list[dict[str, int]],
          gt: dict[tuple[int, int], GTImage], objects: dict[int, ObjectData], im_width: int,
          add_vsd=None) -> dict[str, Any]:
    """Every recall of the BOP19 and literature protocols, pooled, per object and mean.

    `add_vsd(records, ests)`, when the dataset has depth, adds a `vsd` list (per tau) to each
    error record; then AR_VSD and the BOP19 AR are formed too.
    """
    targets = [t for t in targets if t["obj_id"] in objects]
    records = compute_errors(ests, targets, gt, objects)
    if add_vsd is not None:
        add_vsd(records, ests)
    valid = valid_gt_mask(targets, gt)
    diam = {o: d.diameter for o, d in objects.items()}
    w_fac = 640.0 / float(im_width)
    curves: dict[str, dict[str, Any]] = {}
    curves["mssd"] = _curve(records, valid, gt, lambda r: [r["mssd"] / diam[r["obj_id"]]],
                            MSSD_THS)
    vsd = None
    if records and "vsd" in records[0]:
        # AR_VSD: mean recall over every (tau, theta), theta = 0.05 ... 0.50 (eval_bop19_pose).
        per_tau = []
        for i in range(len(records[0]["vsd"])):
            curves[f"vsd_tau{i}"] = _curve(records, valid, gt, lambda r, i=i: [r["vsd"][i]],
                                           MSSD_THS)
            per_tau.append(curves[f"vsd_tau{i}"])
        vsd = (float(np.mean([c["recall"] for c in per_tau])),
               {o: float(np.mean([c["per_object"][o] for c in per_tau]))
                for o in per_tau[0]["per_object"]})
    curves["mspd"] = _curve(records, valid, gt, lambda r: [r["mspd"] * w_fac], MSPD_THS)
    curves["add_s"] = _curve(records, valid, gt, lambda r: [r["ad"] / diam[r["obj_id"]]],
                             AD_CURVE)
    curves["proj"] = _curve(records, valid, gt, lambda r: [r["proj"]], PROJ_CURVE)
    curves["rete"] = _curve(records, valid, gt, lambda r: [r["re"], r["te"]], [[5.0, 50.0]])
    per_object, summary = _tables(curves, vsd)
    n_valid = sum(sum(m) for m in valid.values())
    return {"summary": summary, "per_object": per_object, "curves": curves,
            "records": records, "n_targets": n_valid, "n_estimates": len(ests)}
