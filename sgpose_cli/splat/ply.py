"""Gaussian-splat PLY files: the 3DGS layout viewers open, and the native 2DGS layout.

Reference: the 3DGS `save_ply` layout (graphdeco-inria/gaussian-splatting
`scene/gaussian_model.py`), as SuperSplat and gsplat read it. Binary little-endian float32
properties in the order
`x y z nx ny nz f_dc_0..2 f_rest_* opacity scale_0 scale_1 [scale_2] rot_0..3`, pre-activation:
opacity = logit(alpha), scale = log(sigma), rot = quaternion w, x, y, z; f_rest channel-major
(index c * K + k with K = (d+1)^2 - 1). The 3DGS file adds a finite `scale_2 = log(1e-6)` (the
2DGS author's advice, so viewers such as SuperSplat open it); `nx ny nz` hold the surfel normal
(third column of R(q)). A header comment records the units and the trained SH degree.

Which file a tool takes: `point_cloud.ply` (3DGS layout, three scales, SH padded to degree 3 by
default) opens in SuperSplat, the original 3DGS viewers and loaders, and gsplat's
`load_ply_to_splats` / export; `point_cloud_2dgs.ply` (two scales) is for 2DGS tools (its
`load_ply`) and sgpose itself; gsplat's export refuses it (it expects three scales).

Reading takes either layout, any SH degree (f_rest count 3 ((d+1)^2 - 1)), and colours given
as `red green blue` (uchar 0-255 or float 0-1, nerfstudio's `ply_color_mode=rgb`) instead of
f_dc. Units: the sgpose comment, else the caller's, else inferred from the extent (a model over
10 units across is taken as mm) and reported in `units_source`. Compressed splat PLYs
(SuperSplat / gsplat `chunk` + `packed_*` elements) and ASCII files are refused naming what to
do.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sgpose_cli.errors import InvalidInputError
from sgpose_cli.splat.sh import C0 as SH_C0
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
    units_source: str = "given"

    @property
    def sh_degree(self) -> int:
        return int(round(math.sqrt(self.sh.shape[1]))) - 1

    def normals(self) -> np.ndarray:
        """Surfel normals (N,3)."""
        return quat_normals(self.quats)


def quat_normals(quats: np.ndarray) -> np.ndarray:
    """(N,3) unit normals of surfels with quaternions (N,4) wxyz: the third column of R(q)."""
    q = quats / np.linalg.norm(quats, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], 1)


def _logit(p: np.ndarray) -> np.ndarray:
    p = np.clip(p, 1e-7, 1 - 1e-7)
    return np.log(p / (1 - p))


def _padded_sh(sh: np.ndarray, degree: int | None) -> np.ndarray:
    """SH (N,K,3) zero-padded to `degree` (None: as trained)."""
    if degree is None or (degree + 1) ** 2 <= sh.shape[1]:
        return sh
    out = np.zeros((len(sh), (degree + 1) ** 2, 3), sh.dtype)
    out[:, :sh.shape[1]] = sh
    return out


def write_splat_ply(path: str | Path, m: SplatModel, layout: str = "3dgs",
                    sh_degree: int | None = 3) -> None:
    """Write `m` as a binary PLY; layout "3dgs" (3 scales) or "2dgs" (2 scales); SH bands
    zero-padded up to `sh_degree` (3: the layout the 3DGS / 2DGS loaders assume; None: only the
    trained bands, a smaller file)."""
    n = len(m.means)
    sh = _padded_sh(m.sh, sh_degree)
    krest = sh.shape[1] - 1
    names = ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    names += [f"f_rest_{i}" for i in range(3 * krest)]
    names += ["opacity", "scale_0", "scale_1"] + (["scale_2"] if layout == "3dgs" else [])
    names += ["rot_0", "rot_1", "rot_2", "rot_3"]
    cols = [m.means, m.normals(), sh[:, 0, :],
            sh[:, 1:, :].transpose(0, 2, 1).reshape(n, 3 * krest),   # channel-major f_rest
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


PLY_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "<i2",
             "int16": "<i2", "ushort": "<u2", "uint16": "<u2", "int": "<i4", "int32": "<i4",
             "uint": "<u4", "uint32": "<u4", "float": "<f4", "float32": "<f4",
             "double": "<f8", "float64": "<f8"}
MM_EXTENT = 10.0   # a model wider than this many units is in mm (no object is 10 m across)


def parse_header(path: Path, raw: bytes
                 ) -> tuple[list[tuple[str, str]], int, dict, int, dict[str, int]]:
    """(vertex properties (name, numpy type), vertex count, sgpose comment keys, data offset,
    the count of every element) of a binary little-endian PLY whose first element is vertex."""
    end = raw.find(b"end_header\n")
    if not raw.startswith(b"ply") or end < 0:
        raise InvalidInputError(path, "not a PLY file")
    header = raw[:end].decode("ascii", "replace").splitlines()
    if "format binary_little_endian 1.0" not in header:
        raise InvalidInputError(path, "only binary little-endian PLYs are read (convert an "
                                      "ASCII or big-endian file first)")
    props, n, element, comment, counts = [], 0, None, {}, {}
    for line in header:
        parts = line.split()
        if line.startswith("element"):
            element = parts[1]
            if element == "chunk" or (element != "vertex" and n == 0 and not props):
                if element == "chunk":
                    raise InvalidInputError(path, "a compressed splat PLY (chunk / packed "
                                                  "elements): decompress it first (SuperSplat "
                                                  "or gsplat export an uncompressed PLY)")
                raise InvalidInputError(path, f"the vertex element must come first, got "
                                              f"{element!r}")
            counts[element] = int(parts[2])
            if element == "vertex":
                n = int(parts[2])
        elif line.startswith("property") and element == "vertex":
            if parts[1] == "list" or parts[1] not in PLY_TYPES:
                raise InvalidInputError(path, f"vertex property {parts[-1]} has type "
                                              f"{parts[1]!r}, not a scalar PLY type")
            props.append((parts[-1], PLY_TYPES[parts[1]]))
        elif line.startswith("comment sgpose"):
            comment = dict(re.findall(r"(\w+)=(\w+)", line))
    return props, n, comment, end + len("end_header\n"), counts


def vertex_data(path: Path, raw: bytes, props: list[tuple[str, str]], n: int, offset: int
                ) -> np.ndarray:
    """The n vertex records (a structured array) of a file parsed by `parse_header`."""
    dtype = np.dtype([(nm, t) for nm, t in props])
    if len(raw) - offset < n * dtype.itemsize:
        raise InvalidInputError(path, f"truncated: {n} vertices need {n * dtype.itemsize} "
                                      f"bytes, the file has {len(raw) - offset}")
    return np.frombuffer(raw, dtype=dtype, count=n, offset=offset)


def _colours_as_sh(path: Path, data: np.ndarray, names: list[str]) -> np.ndarray:
    """(N,1,3) SH DC of f_dc_*, or of red / green / blue colours."""
    if "f_dc_0" in names:
        return np.stack([data[f"f_dc_{c}"].astype(np.float64) for c in range(3)], 1)[:, None]
    if "red" in names:
        rgb = np.stack([data[k].astype(np.float64) for k in ("red", "green", "blue")], 1)
        if data["red"].dtype == np.uint8:
            rgb = rgb / 255.0
        return ((rgb - 0.5) / SH_C0)[:, None]
    raise InvalidInputError(path, "missing property (no f_dc_0, nor red / green / blue)",
                            key="f_dc_0")


def _units(path: Path, means: np.ndarray, comment: dict, units: str | None) -> tuple[str, str]:
    """(units, where they came from): the sgpose comment, the caller's, or the extent."""
    if units is not None:
        return units, "given"
    if comment.get("units") in ("m", "mm"):
        return comment["units"], "file"
    extent = float(np.linalg.norm(np.ptp(means, axis=0))) if len(means) else 0.0
    guess = "mm" if extent > MM_EXTENT else "m"
    return guess, (f"inferred from the extent ({extent:.3g} units across; pass --units to "
                   "say)")


def read_splat_ply(path: str | Path, units: str | None = None) -> SplatModel:
    """Read a 3DGS or 2DGS splat PLY (binary little-endian; see the module docstring).
    Non-finite values are kept (the model's own checks name the file); numpy's warnings on
    them are not printed."""
    with np.errstate(all="ignore"):
        return _read_splat_ply(Path(path), units)


def _read_splat_ply(path: Path, units: str | None) -> SplatModel:
    """read_splat_ply's body."""
    path = Path(path)
    if not path.is_file():
        raise InvalidInputError(path, "splat file is missing")
    raw = path.read_bytes()
    props, n, comment, off, _ = parse_header(path, raw)
    data = vertex_data(path, raw, props, n, off)
    names = [nm for nm, _ in props]
    for need in ("x", "y", "z", "opacity", "scale_0", "scale_1", "rot_0"):
        if need not in names:
            raise InvalidInputError(path, "missing property", key=need)
    get = lambda *ks: np.stack([data[k].astype(np.float64) for k in ks], 1)  # noqa: E731
    nrest = len([k for k in names if k.startswith("f_rest_")])
    krest = nrest // 3
    if 3 * krest != nrest or (krest + 1) != int(round(math.sqrt(krest + 1))) ** 2:
        raise InvalidInputError(path, f"{nrest} f_rest properties is no SH degree "
                                      "(3 ((d+1)^2 - 1))")
    sh = np.zeros((n, krest + 1, 3))
    sh[:, :1] = _colours_as_sh(path, data, names)
    if krest:
        sh[:, 1:] = get(*[f"f_rest_{i}" for i in range(nrest)]).reshape(n, 3, krest) \
            .transpose(0, 2, 1)
    if "sh_degree" in comment and comment["sh_degree"].isdigit():   # drop our zero padding
        sh = sh[:, :(int(comment["sh_degree"]) + 1) ** 2]
    q = get("rot_0", "rot_1", "rot_2", "rot_3")
    q = q / np.linalg.norm(q, axis=1, keepdims=True).clip(1e-12)
    means = get("x", "y", "z")
    u, src = _units(path, means, comment, units)
    return SplatModel(means=means, quats=q, scales=np.exp(get("scale_0", "scale_1")),
                      opacities=1 / (1 + np.exp(-data["opacity"].astype(np.float64))), sh=sh,
                      units=u, units_source=src)
