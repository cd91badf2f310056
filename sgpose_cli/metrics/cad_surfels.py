"""The CAD upper baseline of the pose benchmark: a GT mesh sampled into small flat surfels with
the mesh's colours, written as a splat PLY, so the same generation, training and evaluation run
from "perfect" object Gaussians and isolate what the reconstruction costs. Reads a GT mesh:
benchmark use only, never part of the CAD-free pipeline."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sgpose_cli.bop import io
from sgpose_cli.geometry.rotations import quats_facing
from sgpose_cli.splat.ply import SplatModel, write_splat_ply
from sgpose_cli.splat.sh import C0


def mesh_surfels(model: io.Model, n: int = 20000, seed: int = 0) -> SplatModel:
    """n surfels on the mesh surface (area-weighted), lying in their face's plane, sigma from
    the sampling density, opaque, coloured by the interpolated vertex colours (mm)."""
    rng = np.random.default_rng(seed)
    v, f = model.pts, model.faces
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    cross = np.cross(b - a, c - a)
    area = 0.5 * np.linalg.norm(cross, axis=1)
    pick = rng.choice(len(f), n, p=area / area.sum())
    r1, r2 = np.sqrt(rng.random(n)), rng.random(n)
    w = np.stack([1 - r1, r1 * (1 - r2), r1 * r2], 1)
    pts = w[:, :1] * a[pick] + w[:, 1:2] * b[pick] + w[:, 2:] * c[pick]
    nrm = cross[pick] / np.maximum(np.linalg.norm(cross[pick], axis=1, keepdims=True), 1e-12)
    if model.colors is not None:
        col = (w[:, :1] * model.colors[f[pick, 0]] + w[:, 1:2] * model.colors[f[pick, 1]]
               + w[:, 2:] * model.colors[f[pick, 2]]) / 255.0
    else:
        col = np.full((n, 3), 0.6)
    sigma = 0.7 * np.sqrt(area.sum() / n)
    sh = ((col - 0.5) / C0)[:, None]
    return SplatModel(pts, quats_facing(nrm), np.full((n, 2), sigma), np.full(n, 0.98), sh,
                      units="mm")


def write_cad_splats(mesh_path: Path, out_dir: Path, n: int = 20000) -> Path:
    """splats/obj_XXXXXX/point_cloud.ply of a GT mesh in a benchmark workspace."""
    out = Path(out_dir) / "point_cloud.ply"
    write_splat_ply(out, mesh_surfels(io.load_ply(mesh_path), n))
    return out
