"""How precisely a 2D box gives an object's depth (`eval --model --box-fit`,
`sgpose_cli/refine/box_fit.py`), without a network: the GT poses of the open real instances
(at least --min-visib visible, none of the object's reconstruction views), their rotation
turned by each --turns angle about a random axis, their translation fitted to the GT visible
box from 3 % too far with the workspace's object Gaussian, the depth scaled by its
calibration on the views. Prints per object and angle the signed depth error (median and
quartiles, % of the depth), the share within the ADD-0.1d threshold, and the same share for the
start (3 % too far) as the baseline of the same run. Needs the workspace's reconstructions and
views files, and the dataset's GT (scoring only: no mesh is read).

With `--results CSV` (another method's estimates, e.g. MegaPose's public LM-O CSV, bop_toolkit
`bop_toolkit_lib/tests/data/results_sub/cnos-fastsammegapose_lmo-test_*.csv`): per object and
bin of the estimate's own rotation error, the estimate's depth error beside the depth of the box
fit from the estimate (its rotation held; the box alone, and weighed against the estimate as
`eval --box-fit` does, `BoxFitter` at its defaults), both against the same open instances'
GT boxes: whether the box would mend that method's depth, the estimate being the baseline.
Run: .venv/bin/python benchmarks/box_fit_precision.py --workspace WS --dataset WS/lmo
     [--obj 1,6,8] [--turns 0,5,10] [--min-visib 0.9] [--results CSV]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sgpose_cli.bop import io
from sgpose_cli.bop.dataset import load_scene
from sgpose_cli.bop.results import load_results
from sgpose_cli.geometry.rotations import axis_angle_matrix, geodesic_deg
from sgpose_cli.pipeline.eval_model import box_fitter
from sgpose_cli.refine.box_fit import BoxFitter, fit_translation
from sgpose_cli.refine.config import RefineConfig
from sgpose_cli.views.views_file import load_views, views_path


def instances(ds: io.BopDataset, obj_id: int, min_visib: float, skip: set[int]) -> list:
    """(K, R, t m, bbox_visib, (scene, image)) of the object's test instances at least
    min_visib visible."""
    out = []
    for sc in ds.scene_ids("test"):
        scene = load_scene(ds, "test", sc, need_info=True)
        for im, insts in sorted(scene.gt.items()):
            for g, info in zip(insts, scene.gt_info[im]):
                if g["obj_id"] == obj_id and info["visib_fract"] >= min_visib and im not in skip:
                    out.append((scene.camera[im]["cam_K"], g["cam_R_m2c"],
                                g["cam_t_m2c"].ravel() / 1000.0, info["bbox_visib"], (sc, im)))
    return out


def top_estimates(ests: list[dict], obj_id: int) -> dict:
    """The highest-scored estimate of obj_id per (scene, image) of loaded BOP results (mm)."""
    best: dict = {}
    for e in ests:
        k = (e["scene_id"], e["im_id"])
        if e["obj_id"] == obj_id and (k not in best or e["score"] > best[k]["score"]):
            best[k] = e
    return best


def results_rows(insts: list, best: dict, o: int, fitter: BoxFitter, diameter_m: float
                 ) -> np.ndarray:
    """(rotation error deg, estimate's, box alone's and weighed fit's signed depth error %,
    ADD-0.1d threshold %) per instance of object o (`instances`) that best estimates."""
    rows = []
    for K, R_g, t_g, box, key in insts:
        e = best.get(key)
        if e is None:
            continue
        t = e["t"].ravel() / 1000.0
        alone = fitter.depth_scale[o] * fit_translation(fitter.points[o], e["R"], t, K, box)[2]
        fit = fitter.fit(o, e["R"], t, K, box)
        weighed = t[2] if fit is None else fit[2]
        rows.append([geodesic_deg(e["R"], R_g),
                     *((z / t_g[2] - 1) * 100 for z in (t[2], alone, weighed)),
                     0.1 * diameter_m / t_g[2] * 100])
    return np.array(rows).reshape(-1, 5)


def print_results(o: int, r: np.ndarray) -> None:
    """The --results table's rows of object o, by the estimate's rotation error."""
    for lo, hi in ((0, 5), (5, 10), (10, 180)):
        b = r[(r[:, 0] >= lo) & (r[:, 0] < hi)]
        if not len(b):
            continue
        cells = "".join(f" {np.median(b[:, c]):>+7.2f} {np.mean(np.abs(b[:, c]) < b[:, 4]):>5.2f}"
                        for c in (1, 2, 3))
        print(f"{o:>6} {lo:>3}-{hi:<3} {len(b):>4}{cells}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workspace", type=Path, required=True)
    ap.add_argument("--dataset", type=Path, required=True)
    ap.add_argument("--obj", default="1,6,8")
    ap.add_argument("--turns", default="0,5,10", help="rotation errors, degrees")
    ap.add_argument("--min-visib", type=float, default=0.9)
    ap.add_argument("--results", type=Path, default=None,
                    help="a BOP results CSV: its depths against the box fit's from them")
    a = ap.parse_args()
    ds = io.BopDataset(a.dataset)
    info = io.load_models_info(ds.root / "models" / "models_info.json")
    if a.results is not None:
        results_main(a, ds, info)
        return
    print(f"{'object':>6} {'turn':>5} {'n':>4} {'median %':>9} {'quartiles %':>15} "
          f"{'within':>7} {'start within':>13}")
    for o in (int(v) for v in a.obj.split(",")):
        fitter = box_fitter(a.workspace, [o], RefineConfig())
        pts, scale = fitter.points[o], fitter.depth_scale[o]
        views = load_views(views_path(a.workspace, o))
        insts = instances(ds, o, a.min_visib, {r["im_id"] for r in views["selected"]})
        for deg in (float(v) for v in a.turns.split(",")):
            rng = np.random.default_rng(0)
            err, thr = [], []
            for K, R, t, box, _ in insts:
                axis = rng.normal(size=3)
                Rt = axis_angle_matrix(np.deg2rad(deg), axis / np.linalg.norm(axis)) @ R
                z = scale * fit_translation(pts, Rt, t * 1.03, K, box)[2]
                err.append((z - t[2]) / t[2] * 100)
                thr.append(0.1 * info[o]["diameter"] / 1000.0 / t[2] * 100)
            e, th = np.array(err), np.array(thr)
            q = np.percentile(e, [25, 75])
            print(f"{o:>6} {deg:>5.0f} {len(e):>4} {np.median(e):>+9.2f} "
                  f"{q[0]:>+7.2f}..{q[1]:>+6.2f} {np.mean(np.abs(e) < th):>7.2f} "
                  f"{np.mean(3.0 < th):>13.2f}")
        print(f"{'':>6} depth scale {scale:.4f} (calibrated on {len(views['selected'])} views)")


def results_main(a, ds: io.BopDataset, info: dict) -> None:
    """The --results mode: the CSV's depth against the box fit's from it, per object."""
    print(f"{a.results.name}: signed depth error, median % and share within ADD-0.1d, of the "
          f"estimate, the box alone and the weighed fit (its rotation held)")
    print(f"{'object':>6} {'rot deg':<7} {'n':>4} {'estimate':>13} {'box alone':>13} "
          f"{'weighed':>13}")
    ests = load_results(a.results)
    for o in (int(v) for v in a.obj.split(",")):
        fitter = box_fitter(a.workspace, [o], RefineConfig())
        views = load_views(views_path(a.workspace, o))
        insts = instances(ds, o, a.min_visib, {rec["im_id"] for rec in views["selected"]})
        r = results_rows(insts, top_estimates(ests, o), o, fitter, info[o]["diameter"] / 1000.0)
        print_results(o, r)


if __name__ == "__main__":
    main()
