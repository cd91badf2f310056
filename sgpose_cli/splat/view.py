"""Render one view of a splat PLY to named arrays (the library side of `sgpose render-view`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from sgpose_cli.bop import io
from sgpose_cli.errors import InvalidInputError
from sgpose_cli.splat.constants import FAR_N, NEAR_N
from sgpose_cli.splat.ply import SplatModel
from sgpose_cli.splat.rasterize import render_full

UNIT_PER_M = {"m": 1.0, "mm": 1000.0}


def load_camera_json(path: Path) -> tuple[np.ndarray, int, int]:
    """(K, width, height) from a JSON with `cam_K` (9 numbers), `width`, `height`."""
    d = io.load_json(path)
    for k in ("cam_K", "width", "height"):
        if not isinstance(d, dict) or k not in d:
            raise InvalidInputError(path, "missing", key=k)
    K = io.parse_floats(path, "cam_K", d["cam_K"], 9).reshape(3, 3)
    size = []
    for k in ("width", "height"):
        v = d[k]
        if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 16384:
            raise InvalidInputError(path, f"must be a whole number of pixels in 1..16384, got "
                                          f"{v!r}", key=k)
        size.append(v)
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise InvalidInputError(path, f"fx and fy must be > 0, got {K[0, 0]} and {K[1, 1]}",
                                key="cam_K")
    return K, size[0], size[1]


def load_pose_json(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(R, t in mm) from a JSON with BOP `cam_R_m2c`, `cam_t_m2c`."""
    d = io.load_json(path)
    for k in ("cam_R_m2c", "cam_t_m2c"):
        if not isinstance(d, dict) or k not in d:
            raise InvalidInputError(path, "missing", key=k)
    R = io.check_rotation(path, "cam_R_m2c",
                          io.parse_floats(path, "cam_R_m2c", d["cam_R_m2c"], 9).reshape(3, 3))
    return R, io.parse_floats(path, "cam_t_m2c", d["cam_t_m2c"], 3)


def pose_units_warning(m: SplatModel, t_mm: np.ndarray) -> str:
    """A warning when the translation (mm) is far below the model's size: a pose in metres."""
    s = 1000.0 / UNIT_PER_M.get(m.units, 1000.0)          # model units -> mm
    if len(m.means) < 2:
        return ""
    size = float(np.linalg.norm(np.ptp(m.means, axis=0))) * s
    dist = float(np.linalg.norm(t_mm))
    if size > 0 and dist < 0.5 * size:
        return (f"cam_t_m2c is {dist:.3g} mm from the camera, less than half the model's "
                f"{size:.0f} mm size: is the pose in metres? BOP poses are in mm")
    return ""


def render_view(m: SplatModel, K: np.ndarray, width: int, height: int, R: np.ndarray,
                t_mm: np.ndarray) -> dict[str, np.ndarray]:
    """Every map of one view; depths in the model's units (the pose is converted from mm)."""
    if m.units not in UNIT_PER_M:
        raise ValueError(f"unknown splat units {m.units!r}")
    s = UNIT_PER_M[m.units]
    f = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)  # noqa: E731
    out = render_full(f(m.means), f(m.quats), f(m.scales), f(m.opacities), f(m.sh), f(K), f(R),
                      f(t_mm * s / 1000.0), width, height, sh_degree=m.sh_degree,
                      near=NEAR_N * s, far=FAR_N * s)
    names = {"rgb": "rgb", "alpha": "alpha", "depth": "depth_expected",
             "depth_alpha": "depth_alpha", "depth_median": "depth_median",
             "depth_peak": "depth_peak", "normal": "normal", "normal_world": "normal_world",
             "normal_from_depth": "normal_from_depth", "distortion": "distortion",
             "peak_id": "peak_id"}
    return {k: out[v].numpy() for k, v in names.items()}


def save_view_sheet(maps: dict[str, Any], path: Path, units: str) -> None:
    """A PNG of colour | alpha | depth (in the model's units, with its colour bar) | normal,
    cropped to the object's box (alpha > 0.5) plus a margin."""
    from sgpose_cli.figures import Panel, crop_box, save_grid

    m = maps["alpha"] > 0.5
    ys, xs = crop_box(m)
    d = maps["depth_median"][ys, xs]
    mm = m[ys, xs]
    lo, hi = (np.percentile(d[mm], [1, 99]) if mm.any() else (0.0, 1.0))
    nrm = maps["normal"][ys, xs]
    nrm = nrm / np.maximum(np.linalg.norm(nrm, axis=-1, keepdims=True), 1e-9)
    nc = ((0.5 - 0.5 * nrm) * 255).astype(np.uint8)
    nc[~mm] = 0
    panels = [Panel((np.clip(maps["rgb"][ys, xs], 0, 1) * 255).astype(np.uint8)),
              Panel(maps["alpha"][ys, xs], cmap="gray", vmin=0.0, vmax=1.0),
              Panel(d, cmap="turbo_r", vmin=float(lo), vmax=float(hi), mask=mm),
              Panel(nc)]
    save_grid(path, [panels], ["colour", "alpha", f"median depth ({units})", "normal (camera)"],
              colorbars={1: "alpha", 2: f"depth ({units})"}, tile_in=2.6)
