"""The object Gaussian rendered into a refinement ROI: surfels as tensors once per object, then
a forward-only render at a pose and ROI camera: `splat.forward.render_forward` (compiled,
its pose-independent arrays made once per object) for CPU tensors, `rasterize_surfels` (the
PyTorch back end) on CUDA."""

from __future__ import annotations

import dataclasses
import functools
import threading
from concurrent.futures import ThreadPoolExecutor
from collections.abc import Callable
from dataclasses import dataclass

import numba
import numpy as np
import torch
from scipy.spatial import cKDTree

from sgpose_cli.geometry.roi import block_mean, upsample_K
from sgpose_cli.splat.forward import SurfelArrays, render_forward
from sgpose_cli.splat.object_gaussian import ObjectGaussian
from sgpose_cli.splat.ply import quat_normals
from sgpose_cli.splat.rasterize import rasterize_surfels


def _f32(a) -> torch.Tensor:
    """A float32 tensor of an array-like."""
    return torch.as_tensor(np.asarray(a), dtype=torch.float32)


@dataclass
class SurfelTensors:
    """An object Gaussian as float32 tensors (model frame, metres) and what the refiner needs
    of its shape."""

    means: torch.Tensor      # (N,3) m
    quats: torch.Tensor      # (N,4) wxyz
    scales: torch.Tensor     # (N,2) m
    opacities: torch.Tensor  # (N,)
    sh: torch.Tensor         # (N,(d+1)^2,3)
    degree: int
    radius: float            # m, half the opaque centres' bounding-box diagonal
    points: np.ndarray       # (P,3) m, a sample of the opaque centres (ROI boxes)
    normals: np.ndarray      # (M,3) unit normals of the opaque centres (ICP)
    opaque: np.ndarray       # (M,3) m, the opaque centres (ICP)
    threshold: float = 0.5   # the alpha level that matches the masks (`calibrate`)

    @functools.cached_property
    def tree(self) -> cKDTree:
        """Nearest-neighbour tree of the opaque centres (model frame, m)."""
        return cKDTree(self.opaque)

    @functools.cached_property
    def arrays(self) -> SurfelArrays:
        """The pose-independent float64 arrays of the compiled forward render (CPU)."""
        return SurfelArrays.of(self.means, self.quats, self.scales, self.opacities, self.sh,
                               self.degree)

    def to(self, device: torch.device | str) -> SurfelTensors:
        """The same object with its surfel tensors on device (renders follow them)."""
        mv = {k: getattr(self, k).to(device) for k in ("means", "quats", "scales", "opacities",
                                                       "sh")}
        return dataclasses.replace(self, **mv)

    @staticmethod
    def of(obj: ObjectGaussian, n_points: int = 400) -> SurfelTensors:
        """The tensors of an object (a fixed, evenly strided sample for its box)."""
        deg = int(round(np.sqrt(obj.sh.shape[1]))) - 1
        step = max(1, len(obj.opaque) // n_points)
        return SurfelTensors(_f32(obj.means), _f32(obj.quats), _f32(obj.scales),
                             _f32(obj.opacities), _f32(obj.sh), deg, 0.5 * obj.diameter,
                             obj.opaque[::step], quat_normals(obj.quats[obj.opaque_mask]),
                             obj.opaque)


@torch.no_grad()
def render_roi(s: SurfelTensors, R: np.ndarray, t: np.ndarray, K: np.ndarray, size: int
               ) -> dict[str, np.ndarray]:
    """rgb (S,S,3) premultiplied over black, alpha (S,S) and depth (S,S, the median depth in
    m, 0 where none) of the object at pose (R, t m) seen by the size x size camera K."""
    if s.means.device.type == "cpu":
        out = render_forward(s.arrays, K, R, t, size, size)
        return {"rgb": out["rgb"], "alpha": out["alpha"], "depth": out["depth_median"]}
    out = rasterize_surfels(s.means, s.quats, s.scales, s.opacities, s.sh, _f32(K), _f32(R),
                            _f32(t), size, size, sh_degree=s.degree)
    return {"rgb": out["rgb"].cpu().numpy().astype(np.float64),
            "alpha": out["alpha"].cpu().numpy().astype(np.float64),
            "depth": out["depth_median"].cpu().numpy().astype(np.float64)}


_POOLS: dict[int, ThreadPoolExecutor] = {}
_POOLS_LOCK = threading.Lock()


def _pool(workers: int) -> ThreadPoolExecutor:
    """A process-wide pool of `workers` render threads, each rendering on one numba thread
    (numba's thread count is per thread)."""
    with _POOLS_LOCK:
        if workers not in _POOLS:
            _POOLS[workers] = ThreadPoolExecutor(
                workers, thread_name_prefix="sgpose-render",
                initializer=lambda: numba.set_num_threads(1))
        return _POOLS[workers]


def side_by_side(s: SurfelTensors, fn: Callable, items: list, workers: int = 2) -> list:
    """[fn(x) for x in items], on CPU `workers` at once in the render threads, each rendering
    on one numba thread; in order on one thread on CUDA, with one item or worker, and inside a
    render thread (no nesting). fn must not share mutable state between items. Why: a small
    ROI's render spends about half its time in the projection, SH and ordering, which run on
    one thread, so two whole renders side by side use 2 cores better than one render's rows
    split between them; the maps are the same bit for bit (a pixel blends its surfels in the
    same order whichever thread owns its row)."""
    if s.means.device.type != "cpu" or workers < 2 or len(items) < 2 or \
            threading.current_thread().name.startswith("sgpose-render"):
        return [fn(x) for x in items]
    _ = s.arrays                                   # made once, before the threads read it
    return list(_pool(workers).map(fn, items))


def render_rois(s: SurfelTensors, poses: list[tuple[np.ndarray, np.ndarray]], K: np.ndarray,
                size: int, workers: int = 2) -> list[dict[str, np.ndarray]]:
    """`render_roi` at each (R, t m) of poses, `side_by_side`."""
    return side_by_side(s, lambda rt: render_roi(s, rt[0], rt[1], K, size), poses, workers)


REFERENCE_MAX_SIDE = 192
"""Largest ROI side (image px) of a reference render and of the threshold calibration's: both
define the silhouette the refiner compares with, so they share it."""


def coverage_factor(side: int, supersample: int, max_side: int) -> int:
    """Render px per image px of a reference render of `side` image px: `supersample`, fewer
    where that would exceed max_side px, at least 1."""
    return int(max(1, min(supersample, max_side // max(side, 1))))


def render_coverage(s: SurfelTensors, R: np.ndarray, t: np.ndarray, K: np.ndarray, size: int,
                    factor: int, threshold: float) -> dict[str, np.ndarray]:
    """What a binary mask and an image of `size` x `size` px at camera K show of the object:
    alpha (S,S) the share of each pixel whose sub-pixel render has alpha > threshold, and rgb
    (S,S,3) premultiplied, from one render at `factor` x the resolution, area-averaged.

    Why: the rasterizer's low-pass (a Gaussian of sqrt(2)/2 px around each surfel's centre,
    2DGS's filter) spreads every rim surfel over about one pixel of the render, so a render at
    the image's own resolution is about a pixel wider on each side than the object. For a
    reconstruction trained on upsampled crops (the LM-O ape: 5x) that is a silhouette 3-4 %
    too large, which the silhouette term reads as a depth 3-4 % too near (35 mm for the ape at
    1 m). At `factor` render px per image px the spread is 1 / factor image px."""
    f = int(factor)
    hi = render_roi(s, R, t, upsample_K(K, f), size * f)
    return {"alpha": block_mean((hi["alpha"] > threshold).astype(np.float64), f),
            "rgb": block_mean(hi["rgb"], f), "alpha_hi": hi["alpha"]}
