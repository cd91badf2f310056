"""How precisely a 2D box gives an object's depth (`eval --model --box-fit`,
`sgpose_cli/refine/box_fit.py`), without a network: the GT poses of the open real instances
(at least --min-visib visible, none of the object's reconstruction views), their rotation
turned by each --turns angle about a random axis, their translation fitted to the GT visible
box from 3 % too far with the workspace's object Gaussian, the depth scaled by its
calibration on the views. Prints per object and angle the signed depth error (median and
quartiles, % of the depth), the share within the ADD-0.1d threshold, and the same share for the
start (3 % too far) as the baseline of the same run. Needs the workspace's reconstructions and
views files, and the dataset's GT (scoring only: no mesh is read).
Run: .venv/bin/python benchmarks/box_fit_precision.py --workspace WS --dataset WS/lmo
     [--obj 1,6,8] [--turns 0,5,10] [--min-visib 0.9]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sgpose_cli.bop import io
from sgpose_cli.bop.dataset import load_scene
from sgpose_cli.geometry.rotations import axis_angle_matrix
from sgpose_cli.refine.box_fit import calibrate_box_depth, fit_translation, hull_points
from sgpose_cli.splat.object_gaussian import load_object
from sgpose_cli.views.views_file import load_views, views_path


def instances(ds: io.BopDataset, obj_id: int, min_visib: float, skip: set[int]) -> list:
    """(K, R, t m, bbox_visib) of the object's test instances at least min_visib visible."""
    out = []
    for sc in ds.scene_ids("test"):
        scene = load_scene(ds, "test", sc, need_info=True)
        for im, insts in sorted(scene.gt.items()):
            for g, info in zip(insts, scene.gt_info[im]):
                if g["obj_id"] == obj_id and info["visib_fract"] >= min_visib and im not in skip:
                    out.append((scene.camera[im]["cam_K"], g["cam_R_m2c"],
                                g["cam_t_m2c"].ravel() / 1000.0, info["bbox_visib"]))
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workspace", type=Path, required=True)
    ap.add_argument("--dataset", type=Path, required=True)
    ap.add_argument("--obj", default="1,6,8")
    ap.add_argument("--turns", default="0,5,10", help="rotation errors, degrees")
    ap.add_argument("--min-visib", type=float, default=0.9)
    a = ap.parse_args()
    ds = io.BopDataset(a.dataset)
    info = io.load_models_info(ds.root / "models" / "models_info.json")
    print(f"{'object':>6} {'turn':>5} {'n':>4} {'median %':>9} {'quartiles %':>15} "
          f"{'within':>7} {'start within':>13}")
    for o in (int(v) for v in a.obj.split(",")):
        pts = hull_points(load_object(a.workspace, o).opaque)
        views = load_views(views_path(a.workspace, o))
        scale = calibrate_box_depth(pts, views)
        insts = instances(ds, o, a.min_visib, {r["im_id"] for r in views["selected"]})
        for deg in (float(v) for v in a.turns.split(",")):
            rng = np.random.default_rng(0)
            err, thr = [], []
            for K, R, t, box in insts:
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


if __name__ == "__main__":
    main()
