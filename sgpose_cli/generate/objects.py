"""Object Gaussians as the generator uses them: surfels in metres in the model frame, their
opaque centres, size, resting height and footprint on a table (model +Z up, the BOP
convention), and procedural distractor shapes made of surfels."""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from sgpose_cli.bop.names import obj_unit
from sgpose_cli.errors import InvalidInputError
from sgpose_cli.geometry.rotations import quats_facing
from sgpose_cli.splat.ply import SplatModel, read_splat_ply
from sgpose_cli.splat.sh import eval_sh, rgb_to_sh0
from sgpose_cli.splat.view import UNIT_PER_M


@dataclass
class ObjectGaussian:
    """One object's surfels (model frame, metres) and the shape facts layouts need (computed
    once: the surfels are not changed after loading)."""

    obj_id: int
    means: np.ndarray        # (N,3) m
    quats: np.ndarray        # (N,4) wxyz, unit
    scales: np.ndarray       # (N,2) m
    opacities: np.ndarray    # (N,)
    sh: np.ndarray           # (N,K,3) SH coefficients
    path: Path | None = None

    @functools.cached_property
    def opaque(self) -> np.ndarray:
        """(M,3) centres with opacity >= 0.5 (the object's own point cloud, m)."""
        keep = self.opacities >= 0.5
        return self.means[keep] if keep.sum() >= 16 else self.means

    @functools.cached_property
    def diameter(self) -> float:
        """Largest distance between two opaque centres, from their bounding box diagonal (m)."""
        p = self.opaque
        return float(np.linalg.norm(p.max(0) - p.min(0)))

    @functools.cached_property
    def rest_z(self) -> float:
        """Height of the model origin above a table the object stands on, +Z up (m)."""
        return float(-np.percentile(self.opaque[:, 2], 0.5))

    @functools.cached_property
    def footprint(self) -> float:
        """Radius of the object's footprint around its vertical axis (m)."""
        return float(np.percentile(np.linalg.norm(self.opaque[:, :2], axis=1), 99.5))

    def colours(self, R: np.ndarray, t: np.ndarray, gain: np.ndarray | None = None
                ) -> np.ndarray:
        """(N,3) view-dependent RGB seen from a camera at pose (R, t m), times a colour gain."""
        C = -R.T @ t
        d = self.means - C
        d = d / np.linalg.norm(d, axis=1, keepdims=True).clip(1e-12)
        deg = int(round(np.sqrt(self.sh.shape[1]))) - 1
        rgb = eval_sh(deg, torch.as_tensor(self.sh), torch.as_tensor(d)).numpy()
        return rgb * (gain if gain is not None else 1.0)


def from_splat(obj_id: int, m: SplatModel, path: Path | None = None) -> ObjectGaussian:
    """An ObjectGaussian of a splat model in any units."""
    s = 1.0 / UNIT_PER_M[m.units]
    return ObjectGaussian(obj_id, m.means * s, m.quats, m.scales * s, m.opacities, m.sh, path)


def load_object(workspace: Path, obj_id: int) -> ObjectGaussian:
    """The reconstruction of an object: WORKSPACE/splats/obj_XXXXXX/point_cloud.ply (exit 3
    naming the object and the file when it is missing or unusable)."""
    path = Path(workspace) / "splats" / obj_unit(obj_id) / "point_cloud.ply"
    if not path.is_file():
        raise InvalidInputError(path, f"object {obj_id} is not reconstructed: `sgpose "
                                      f"reconstruct --obj {obj_id}` writes this file")
    m = read_splat_ply(path)
    bad = ~np.isfinite(m.means).all(1)
    if len(m.means) < 16 or bad.any():
        raise InvalidInputError(path, f"unusable object Gaussian ({len(m.means)} surfels, "
                                      f"{int(bad.sum())} with non-finite centres)")
    return from_splat(obj_id, m, path)


def distractor(rng: np.random.Generator, size: float, n: int = 600) -> ObjectGaussian:
    """A procedural occluder of surfels: a box, a cylinder or a sphere about `size` m across,
    one random colour with noise, opaque flat surfels on its surface (not annotated)."""
    kind = rng.integers(3)
    u = rng.uniform(-1, 1, (n, 3))
    if kind == 0:                                   # box: push each point to a face
        ext = rng.uniform(0.3, 1.0, 3) * size / 2
        a = rng.integers(3, size=n)
        u[np.arange(n), a] = np.sign(u[np.arange(n), a])
        pts, nrm = u * ext, np.eye(3)[a] * np.sign(u[np.arange(n), a])[:, None]
    elif kind == 1:                                 # cylinder side about z
        r, h = rng.uniform(0.2, 0.5) * size, rng.uniform(0.5, 1.0) * size / 2
        ang = rng.uniform(0, 2 * np.pi, n)
        nrm = np.stack([np.cos(ang), np.sin(ang), np.zeros(n)], 1)
        pts = nrm * r + np.stack([np.zeros(n), np.zeros(n), u[:, 2] * h], 1)
    else:                                           # sphere
        nrm = u / np.linalg.norm(u, axis=1, keepdims=True)
        pts = nrm * rng.uniform(0.25, 0.5) * size
    quats = quats_facing(nrm)
    area = 4.0 * (size / 2) ** 2 * 6 / n
    sigma = np.full((n, 2), 0.6 * np.sqrt(area))
    rgb = np.clip(rng.uniform(0.1, 0.9, 3) + rng.normal(0, 0.04, (n, 3)), 0, 1)
    sh = rgb_to_sh0(torch.as_tensor(rgb)).numpy()[:, None]
    return ObjectGaussian(-1, pts, quats, sigma, np.full(n, 0.95), sh)
