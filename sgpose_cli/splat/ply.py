"""Gaussian-splat PLY files: the 3DGS layout viewers open, and the native 2DGS layout.

Reference: the 3DGS `save_ply` layout (graphdeco-inria/gaussian-splatting
`scene/gaussian_model.py`), as SuperSplat and gsplat read it. Binary little-endian float32
properties in the order
`x y z nx ny nz f_dc_0..2 f_rest_* opacity scale_0 scale_1 [scale_2] rot_0..3`, pre-activation:
opacity = logit(alpha), scale = log(sigma), rot = quaternion w, x, y, z; f_rest channel-major
(index c * K + k with K = (d+1)^2 - 1). The 3DGS file adds a finite `scale_2 = log(1e-6)` (the
2DGS author's advice, so viewers such as SuperSplat open it); `nx ny nz` hold the surfel normal
(third column of R(q)). A header comment records the units.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sgpose_cli.errors import InvalidInputError
from sgpose_cli.steps.atomic import atomic_write_bytes

FLAT_LOG_SCALE = math.log(1e-6)


@dataclass
class SplatModel:
    """Surfels with activated parameters: means (N,3), quats wxyz (N,4, unit), scales (N,2) > 0,
    opacities (N) in (0,1), sh (N,(d+1)^2,3) SH coefficients; `units` of means and scales."""

    means: np.ndarray
    quats: np.ndarray
    scales: np.ndarray
    opacities: np.ndarray
    sh: np.ndarray
    units: str = "m"

    @property
    def sh_degree(self) -> int:
        return int(round(math.sqrt(self.sh.shape[1]))) - 1

    def normals(self) -> np.ndarray:
        """Surfel normals: the third column of R(q)."""
        q = self.quats / np.linalg.norm(self.quats, axis=1, keepdims=True)
        w, x, y, z = q.T
        return np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], 1)


def _logit(p: np.ndarray) -> np.ndarray:
    p = np.clip(p, 1e-7, 1 - 1e-7)
    return np.log(p / (1 - p))


def write_splat_ply(path: str | Path, m: SplatModel, layout: str = "3dgs") -> None:
    """Write `m` as a binary PLY; layout "3dgs" (3 scales) or "2dgs" (2 scales)."""
    n = len(m.means)
    krest = m.sh.shape[1] - 1
    names = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    names += [f"f_rest_{i}" for i in range(3 * krest)]
    names += ["opacity", "scale_0", "scale_1"] + (["scale_2"] if layout == "3dgs" else [])
    names += ["rot_0", "rot_1", "rot_2", "rot_3"]
    cols = [m.means, m.normals(), m.sh[:, 0, :],
            m.sh[:, 1:, :].transpose(0, 2, 1).reshape(n, 3 * krest),   # channel-major f_rest
            _logit(m.opacities)[:, None], np.log(m.scales)]
    if layout == "3dgs":
        cols.append(np.full((n, 1), FLAT_LOG_SCALE))
    elif layout != "2dgs":
        raise ValueError(f"unknown splat layout {layout!r}")
    cols.append(m.quats)
    data = np.concatenate(cols, 1).astype("<f4")
    header = ["ply", "format binary_little_endian 1.0",
              f"comment sgpose units={m.units} model=2dgs layout={layout} sh_degree={m.sh_degree}",
              f"element vertex {n}"] + [f"property float {nm}" for nm in names] + ["end_header"]
    atomic_write_bytes(path, ("\n".join(header) + "\n").encode() + data.tobytes())


def read_splat_ply(path: str | Path) -> SplatModel:
    """Read a 3DGS or 2DGS splat PLY (binary little-endian, float properties)."""
    path = Path(path)
    if not path.is_file():
        raise InvalidInputError(path, "splat file is missing")
    raw = path.read_bytes()
    end = raw.find(b"end_header\n")
    if not raw.startswith(b"ply") or end < 0:
        raise InvalidInputError(path, "not a PLY file")
    header = raw[:end].decode("ascii", "replace").splitlines()
    if "format binary_little_endian 1.0" not in header:
        raise InvalidInputError(path, "only binary little-endian splat PLYs are supported")
    names, n, units = [], 0, "m"
    for line in header:
        if line.startswith("element vertex"):
            n = int(line.split()[2])
        elif line.startswith("property"):
            parts = line.split()
            if parts[1] not in ("float", "float32"):
                raise InvalidInputError(path, f"property {parts[-1]} is not float")
            names.append(parts[-1])
        elif line.startswith("comment") and "units=" in line:
            units = re.search(r"units=(\w+)", line).group(1)
    data = np.frombuffer(raw[end + len("end_header\n"):], dtype="<f4",
                         count=n * len(names)).reshape(n, len(names)).astype(np.float64)
    col = {nm: i for i, nm in enumerate(names)}
    for need in ("x", "y", "z", "opacity", "scale_0", "scale_1", "rot_0", "f_dc_0"):
        if need not in col:
            raise InvalidInputError(path, "missing property", key=need)
    get = lambda *ks: data[:, [col[k] for k in ks]]  # noqa: E731
    nrest = len([k for k in names if k.startswith("f_rest_")])
    krest = nrest // 3
    sh = np.zeros((n, krest + 1, 3))
    sh[:, 0] = get("f_dc_0", "f_dc_1", "f_dc_2")
    if krest:
        rest = get(*[f"f_rest_{i}" for i in range(nrest)]).reshape(n, 3, krest)
        sh[:, 1:] = rest.transpose(0, 2, 1)
    q = get("rot_0", "rot_1", "rot_2", "rot_3")
    q = q / np.linalg.norm(q, axis=1, keepdims=True).clip(1e-12)
    return SplatModel(means=get("x", "y", "z"), quats=q, scales=np.exp(get("scale_0", "scale_1")),
                      opacities=1 / (1 + np.exp(-data[:, col["opacity"]])), sh=sh, units=units)
