"""An object's reconstruction as generation, pose training and refinement use it: surfels in
metres in the model frame (`load_object` of WORKSPACE/splats/obj_XXXXXX/point_cloud.ply), their
opaque centres, size, resting height and footprint on a table (model +Z up, the BOP
convention), and the surfels moved into a camera (`camera_surfels`)."""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from sgpose_cli.bop.names import obj_unit
from sgpose_cli.errors import InvalidInputError
from sgpose_cli.geometry.rotations import matrix_to_quat_wxyz, quat_multiply
from sgpose_cli.splat.ply import SplatModel, read_splat_ply
from sgpose_cli.splat.sh import eval_sh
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
    def opaque_mask(self) -> np.ndarray:
        """(N,) bool: the surfels with opacity >= 0.5, or all of them when fewer than 16 are."""
        keep = self.opacities >= 0.5
        return keep if keep.sum() >= 16 else np.ones_like(keep)

    @functools.cached_property
    def opaque(self) -> np.ndarray:
        """(M,3) centres of the opaque surfels (the object's own point cloud, m)."""
        return self.means[self.opaque_mask]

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


def camera_surfels(obj: ObjectGaussian, R: np.ndarray, t: np.ndarray,
                   gain: np.ndarray | None) -> list[np.ndarray]:
    """means (N,3) m, quats (N,4) wxyz, scales (N,2) m, opacities (N,), colours (N,3) of an
    object at pose (R, t m) in the camera frame, colours times the gain (3,) when given."""
    q = quat_multiply(matrix_to_quat_wxyz(R), obj.quats)
    return [obj.means @ R.T + t, q, obj.scales, obj.opacities, obj.colours(R, t, gain)]
