"""Forward-only renders of one object at the refiner's ROI sizes: `splat.forward.render_forward`
(compiled projection, depth-ordered blending without pair lists) against the baseline
`rasterize_surfels` (numba back end, no grad, float32 tensors: what `refine` rendered with
before), same run, 2 threads.

Object: an LM-O workspace's reconstruction (`--workspace WS --obj 1`, e.g. bench_pose.py's),
else bench_rasterizer.py's "surface" scene (a bumpy sphere of `--surfels` tangent surfels).
The camera sees the object from 0.9 m (LM-O's K) and each ROI spans 1.5x its projection, as
`refine/rgb.roi_frame` cuts it; 384 px is the size of a supersampled reference render. Prints
the median ms of each size and the ratio, the forward path without its row spans (every rect
tested pixel by pixel, `span_from` off; the maps must be identical) and the spans' gain, and the
largest alpha and colour differences between the forward path and the baseline (the baseline
computes in float32, the forward path in float64); then a Jacobian's 6 renders one by one
against two at a time (`refine.render.render_rois`, the maps must be identical).
Run: .venv/bin/python benchmarks/bench_render_forward.py [--workspace WS --obj 1] [--repeat 20]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from _common import timeit
from bench_rasterizer import scene

from sgpose_cli.geometry import roi as groi
from sgpose_cli.splat.forward import SurfelArrays, render_forward
from sgpose_cli.splat.rasterize import rasterize_surfels

SIZES = (32, 48, 64, 96, 128, 192, 384)
K_LMO = np.array([[572.4114, 0, 325.2611], [0, 573.57043, 242.04899], [0, 0, 1]])


def surfels(a) -> tuple:
    """(means, quats, scales, opacities, colours, sh_degree) float32 tensors, metres."""
    if a.workspace:
        from sgpose_cli.splat.object_gaussian import load_object
        o = load_object(Path(a.workspace), a.obj)
        f = lambda x: torch.as_tensor(np.asarray(x), dtype=torch.float32)  # noqa: E731
        deg = int(round(np.sqrt(o.sh.shape[1]))) - 1
        return f(o.means), f(o.quats), f(o.scales), f(o.opacities), f(o.sh), deg
    means, quats, scales, opac, rgb, *_ = scene(256, a.surfels, "surface")
    return means * 0.05, quats, scales * 0.05, opac, rgb, None      # a 10 cm object


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workspace", default="")
    ap.add_argument("--obj", type=int, default=1)
    ap.add_argument("--surfels", type=int, default=7000)
    ap.add_argument("--repeat", type=int, default=20)
    a = ap.parse_args()
    torch.set_num_threads(2)
    means, quats, scales, opac, cols, deg = surfels(a)
    arrays = SurfelArrays.of(means, quats, scales, opac, cols, deg)
    R, t = np.eye(3), np.array([0.0, 0.0, 0.9])
    uv = K_LMO @ (means.double().numpy().T + t[:, None])
    uv = uv[:2] / uv[2]
    scale = 1.5 * float((uv.max(1) - uv.min(1)).max())
    centre = (K_LMO @ t / t[2])[:2]
    print(f"{len(means)} surfels, ROI {scale:.0f} image px, 2 threads")
    print(f"{'px':>5} {'baseline ms':>12} {'forward ms':>11} {'ratio':>6} {'no spans ms':>12} "
          f"{'span gain':>9} {'d alpha':>9} {'d rgb':>9}")
    for size in SIZES:
        K = groi.roi_K(K_LMO, centre, scale, size)

        def base():
            with torch.no_grad():
                return rasterize_surfels(means, quats, scales, opac, cols,
                                         torch.as_tensor(K, dtype=torch.float32),
                                         torch.eye(3), torch.tensor(t, dtype=torch.float32),
                                         size, size, sh_degree=deg)
        new = lambda: render_forward(arrays, K, R, t, size, size)  # noqa: E731
        # every rect tested pixel by pixel: the forward path before the row spans
        nospan = lambda: render_forward(arrays, K, R, t, size, size, span_from=10 ** 9)  # noqa
        tb, tn, ts = timeit(base, a.repeat), timeit(new, a.repeat), timeit(nospan, a.repeat)
        rb, rn, rs = base(), new(), nospan()
        if any(not np.array_equal(rn[k], rs[k]) for k in rn):
            raise SystemExit("the row spans changed a map")
        da, dc = (float(np.abs(rn[k] - rb[k].double().numpy()).max()) for k in ("alpha", "rgb"))
        print(f"{size:5d} {tb * 1000:12.2f} {tn * 1000:11.2f} {tb / tn:5.2f}x {ts * 1000:12.2f} "
              f"{ts / tn:8.2f}x {da:9.1e} {dc:9.1e}")
    jacobian_renders(means, quats, scales, opac, cols, deg, centre, scale, t, a.repeat)


def jacobian_renders(means, quats, scales, opac, cols, deg, centre, scale, t, repeat) -> None:
    """A Jacobian's 6 renders (poses 0.5 px of rim motion apart) one by one, each on 2 threads,
    against two at a time on one thread each (`refine.render.render_rois`), ms per render."""
    import cv2

    from sgpose_cli.refine.render import SurfelTensors, render_roi, render_rois
    none = np.zeros((0, 3))
    s = SurfelTensors(means, quats, scales, opac, cols, deg, 0.0, none, none, none)
    poses = [(cv2.Rodrigues(np.array([1e-3 * i, 0.0, 0.0]))[0], t) for i in range(6)]
    print(f"{'px':>5} {'one by one ms':>14} {'side by side ms':>16} {'ratio':>6}  (per render)")
    for size in SIZES[:-1]:
        K = groi.roi_K(K_LMO, centre, scale, size)
        seq = lambda: [render_roi(s, R, tt, K, size) for R, tt in poses]  # noqa: E731
        par = lambda: render_rois(s, poses, K, size, workers=2)  # noqa: E731
        a, b = seq(), par()
        if any(not np.array_equal(x[k], y[k]) for x, y in zip(a, b) for k in x):
            raise SystemExit("side by side changed a map")
        t1, t2 = timeit(seq, repeat) / 6, timeit(par, repeat) / 6
        print(f"{size:5d} {t1 * 1000:14.2f} {t2 * 1000:16.2f} {t1 / t2:5.2f}x")


if __name__ == "__main__":
    main()
