"""From where each object is seen: the camera's direction in the object's frame (model +Z up)
in BOP splits, so a training split's viewpoints can be set beside a test split's. Per object
and split: the count, the elevation over the model's XY plane (10th / 50th / 90th
percentile, degrees), the azimuth arc that holds 90 % of the instances (degrees) and the
share of instances in each 60-degree azimuth sector. LM-O's test images see each object from
one side (about 120 degrees of azimuth), so a training split that turns every object all
around spends two thirds of its images on sides the test never shows, and that the ten
reconstruction views never saw (render-occluded's `viewpoints`, docs/generate.md).
Needs poses only, no mesh.
Run: .venv/bin/python benchmarks/viewpoint_coverage.py --split NAME=DIR [--split NAME=DIR ...]
     [--obj 1,6,8]
(DIR a split folder: lmo/test, WS/bop/NAME/train_pbr, WS/bop/NAME/train_real.)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sgpose_cli.bop import io
from sgpose_cli.geometry.camera import camera_directions


def split_directions(split_dir: Path, obj_id: int) -> np.ndarray:
    """(n,2) elevation and azimuth (rad) of the camera centre in the model frame, per
    instance of obj_id in every scene of split_dir."""
    poses = [(g["cam_R_m2c"], g["cam_t_m2c"])
             for gt_path in sorted(split_dir.glob("*/scene_gt.json"))
             for insts in io.load_scene_gt(gt_path).values()
             for g in insts if g["obj_id"] == obj_id]
    return camera_directions(poses)[:, 1:]


def arc_holding(az: np.ndarray, share: float = 0.9) -> float:
    """The narrowest azimuth arc (rad) that holds `share` of the azimuths az (rad)."""
    a = np.sort(np.mod(az, 2 * np.pi))
    n = len(a)
    k = max(int(np.ceil(share * n)), 1)
    ext = np.concatenate([a, a + 2 * np.pi])
    return float(np.min(ext[k - 1:k - 1 + n] - ext[:n]))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--split", action="append", required=True, help="NAME=DIR, repeatable")
    ap.add_argument("--obj", default="1,6,8")
    a = ap.parse_args()
    splits = [s.split("=", 1) for s in a.split]
    print(f"{'object':<8}{'split':<14}{'n':>6}{'elev p10 / p50 / p90':>24}{'90% arc':>9}"
          "   share per 60-deg azimuth sector from -180")
    for o in [int(x) for x in a.obj.split(",")]:
        for name, d in splits:
            v = split_directions(Path(d), o)
            if not len(v):
                continue
            el = np.degrees(np.percentile(v[:, 0], [10, 50, 90]))
            hist = np.histogram(v[:, 1], bins=6, range=(-np.pi, np.pi))[0] / len(v)
            print(f"{o:<8}{name:<14}{len(v):>6}{el[0]:>10.1f} /{el[1]:>5.1f} /{el[2]:>5.1f}"
                  f"{np.degrees(arc_holding(v[:, 1])):>9.0f}   "
                  + " ".join(f"{h:.2f}" for h in hist))


if __name__ == "__main__":
    main()
