"""Initial points: 4,096 uniform samples in a cuboid carved CAD-free from the posed masks.

The paper ("Implementation details") starts from "a random cuboid that approximates the bounding
box of the object" and does not say how it is sized. Here: the object centre is the least-squares
meeting point of the rays through the mask centroids; a cube of generous size around it is
voxelised; voxels that project inside every view's (full) mask survive; the box of
the survivors, enlarged by 10 %, is the cuboid.

The same projection test serves hull pruning after training (`outside_masks` with a margin):
a surfel centre outside a given view's mask lies in space that view sees empty.
"""

from __future__ import annotations

import numpy as np

from sgpose_cli.geometry.camera import nearest_pixels
from sgpose_cli.recon.data import View


def ray_centre(views: list[View]) -> np.ndarray:
    """Point (object frame, m) closest to the rays through each mask's centroid."""
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for v in views:
        m = silhouette(v)
        ys, xs = np.nonzero(m)
        d = np.linalg.solve(v.K, np.array([xs.mean(), ys.mean(), 1.0]))
        d = v.R.T @ (d / np.linalg.norm(d))        # direction in the object frame
        o = -v.R.T @ v.t                            # camera centre in the object frame
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ o
    return np.linalg.solve(A, b)


def silhouette(v: View) -> np.ndarray:
    """The view's full object mask (its visible mask where the dataset has no full one)."""
    return v.full_mask if v.full_mask is not None else v.mask


def mask_distance(mask: np.ndarray) -> np.ndarray:
    """(h,w) distance (px) from each pixel centre to the nearest mask pixel; 0 inside."""
    from scipy.ndimage import distance_transform_edt

    return distance_transform_edt(~mask).astype(np.float32)


def outside_masks(views: list[View], pts: np.ndarray, margin_px: float = 0.0) -> np.ndarray:
    """(N,) whether each point (object frame, m) projects more than `margin_px` outside the
    silhouette of at least one view, off its crop or behind its camera (nearest pixel).

    Assumes the object lies inside each image: the crop's padding beyond the image counts as
    empty.
    """
    out = np.zeros(len(pts), bool)
    for v in views:
        dist = mask_distance(silhouette(v))
        h, w = dist.shape
        inside, u, y, _ = nearest_pixels(pts, v.K, v.R, v.t, w, h)
        far = ~inside
        far[inside] = dist[y[inside], u[inside]] > margin_px
        out |= far
    return out


def inside_all_masks(views: list[View], pts: np.ndarray) -> np.ndarray:
    """(N,) whether each point (object frame, m) projects inside every view's full mask."""
    return ~outside_masks(views, pts)


def carve_box(views: list[View], grid: int = 64, margin: float = 0.10
              ) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) corners (m, object frame) of the carved visual hull's box, enlarged by margin."""
    c = ray_centre(views)
    half = 0.0
    for v in views:  # the mask's half diagonal back-projected at the centre's depth, x 1.5
        m = silhouette(v)
        ys, xs = np.nonzero(m)
        z = (v.R @ c + v.t)[2]
        half = max(half, 1.5 * 0.5 * np.hypot(np.ptp(xs) + 1, np.ptp(ys) + 1) * z / v.K[0, 0])
    ax = np.linspace(-half, half, grid)
    pts = np.stack(np.meshgrid(ax, ax, ax, indexing="ij"), -1).reshape(-1, 3) + c
    keep = inside_all_masks(views, pts)
    if not keep.any():
        raise RuntimeError("carving removed every voxel: the masks and poses disagree")
    step = ax[1] - ax[0]
    lo = pts[keep].min(0) - step / 2
    hi = pts[keep].max(0) + step / 2
    grow = margin * (hi - lo) / 2
    return lo - grow, hi + grow


def visual_hull_surface(views: list[View], step: float = 0.002) -> np.ndarray:
    """(N,3) centres (m) of the boundary voxels of the views' visual hull on a `step` grid: the
    geometry the silhouettes alone give, a baseline for reconstruction accuracy."""
    from scipy.ndimage import binary_erosion

    lo, hi = carve_box(views)      # its 10 % margin covers the coarse grid's rounding
    axes = [np.arange(a + step / 2, b, step) for a, b in zip(lo, hi)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1)
    solid = inside_all_masks(views, grid.reshape(-1, 3)).reshape(grid.shape[:3])
    return grid[solid & ~binary_erosion(solid)]


def cuboid_points(lo: np.ndarray, hi: np.ndarray, n: int, rng: np.random.Generator
                  ) -> np.ndarray:
    """n points uniform in the box [lo, hi]."""
    return lo + rng.random((n, 3)) * (hi - lo)
