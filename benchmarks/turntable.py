"""Write turntable.gif for an existing reconstruction (its splat PLY and views file), as
`reconstruct` does for new ones: `python benchmarks/turntable.py --workspace WS --obj 8
--out docs/img/turntable_driller.gif`."""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import _common  # noqa: F401  (puts the repository on sys.path)
import numpy as np

from sgpose_cli.recon.turntable import write_turntable
from sgpose_cli.splat.ply import read_splat_ply


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workspace", type=Path, required=True)
    ap.add_argument("--obj", type=int, required=True)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--size", type=int, default=160)
    a = ap.parse_args()
    unit = f"obj_{a.obj:06d}"
    splat = read_splat_ply(a.workspace / "splats" / unit / "point_cloud.ply", units="mm")
    m = dataclasses.replace(splat, means=splat.means / 1000.0, scales=splat.scales / 1000.0,
                            units="m")
    doc = json.loads((a.workspace / "views" / unit / "views.json").read_text())
    poses = [(np.reshape(r["cam_R_m2c"], (3, 3)), np.reshape(r["cam_t_m2c"], 3) / 1000.0)
             for r in doc["selected"]]
    out = a.out or a.workspace / "splats" / unit / "turntable.gif"
    t0 = time.perf_counter()
    write_turntable(m, poses, out, size=a.size)
    print(f"{out}: 36 frames in {time.perf_counter() - t0:.2f} s, {out.stat().st_size} bytes")


if __name__ == "__main__":
    main()
