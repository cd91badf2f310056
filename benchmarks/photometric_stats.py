"""How the network's synthetic inputs differ photometrically from its real ones, in the ROI
domain: `pose/photometric.py`'s statistics (luminance, contrast, noise sigma, R/G, B/G) of
plain train_real and train_pbr ROIs of an export, then of the augmented train_pbr ROIs under
`noise = "fixed"` and `noise = "views"`. Prints the 10th / 50th / 90th percentiles.
Run: .venv/bin/python benchmarks/photometric_stats.py --dataset WS/bop/NAME [--obj 1,6,8]
     [--in-res 128] [--n 200]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sgpose_cli.pose.data import RoiDataset, index_instances, load_models
from sgpose_cli.pose.photometric import STATS, measure, roi_stats


def row(label: str, s: np.ndarray) -> None:
    """One line of percentiles per statistic."""
    p = np.percentile(s, [10, 50, 90], axis=0)
    print(f"{label:<24}" + "".join(f"{p[1, j]:>10.4f} [{p[0, j]:.4f}, {p[2, j]:.4f}]"
                                    for j in range(len(STATS))))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", type=Path, required=True)
    ap.add_argument("--obj", default=None, help="object ids, comma-separated (default: all)")
    ap.add_argument("--in-res", type=int, default=128)
    ap.add_argument("--n", type=int, default=200)
    a = ap.parse_args()
    syn = index_instances(a.dataset, ["train_pbr"])
    cls = [int(o) for o in a.obj.split(",")] if a.obj else sorted({i.obj_id for i in syn})
    syn = [i for i in syn if i.obj_id in cls]
    real = index_instances(a.dataset, ["train_real"], cls)
    models = load_models(a.dataset, cls, 32)

    def ds(items: list, aug: bool, levels=None) -> RoiDataset:
        return RoiDataset(a.dataset, items, models, cls, a.in_res, aug, noise_levels=levels)
    st = measure(ds(real, False), ds(syn, False), a.n)
    print(f"{a.dataset}: {len(st.real)} real, {len(st.synthetic)} synthetic ROIs at "
          f"{a.in_res} px; median [10th, 90th]")
    print(f"{'':<24}" + "".join(f"{k:>30}" for k in STATS))
    row("real (train_real)", st.real)
    row("synthetic, plain", st.synthetic)
    pick = np.random.default_rng(0).choice(len(syn), min(a.n, len(syn)), replace=False)
    for name, levels in (("fixed", None), ("views", st.noise_levels())):
        d = ds([syn[i] for i in pick], True, levels)
        row(f"synthetic, aug {name}", np.array([roi_stats(d.sample(i, np.random.default_rng(i))
                                                           .roi) for i in range(len(d))]))


if __name__ == "__main__":
    main()
