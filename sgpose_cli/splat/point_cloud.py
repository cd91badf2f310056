"""The point-cloud models of an export (`models/obj_XXXXXX.ply`, mm): an object Gaussian's
opaque surfel centres with their normals and colours, as a binary PLY of vertices only. They
stand in for the CAD model wherever a BOP tool needs one; a file with faces is a mesh, and
`read_point_cloud` refuses it.

GDRNPP opens a PLY as binary only when its first kilobyte looks binary (`lib/utils/
is_binary_file.py`, binaryornot's test: a 0x00 or 0xFF byte once chardet finds no text
encoding). The vertices carry `alpha` = 255 (every centre written is opaque), and the header is
short enough that the first vertex lies in that kilobyte, so every file has a 0xFF byte there by
construction. Property types are only `float` and `uchar`, which every BOP reader knows."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sgpose_cli.errors import InvalidInputError
from sgpose_cli.splat.object_gaussian import ObjectGaussian
from sgpose_cli.splat.ply import parse_header, quat_normals, vertex_data
from sgpose_cli.splat.sh import C0 as SH_C0
from sgpose_cli.steps.atomic import atomic_write_bytes

BINARY_PROBE_BYTES = 1024      # how much of a file GDRNPP's is_binary looks at


def write_point_cloud(path: Path, obj: ObjectGaussian) -> np.ndarray:
    """A binary PLY of the object's opaque centres (mm) with normals and colours; returns the
    points (mm)."""
    keep = obj.opaque_mask
    pts = obj.opaque * 1000.0
    nrm = quat_normals(obj.quats[keep])
    rgb = np.clip((SH_C0 * obj.sh[keep, 0] + 0.5) * 255, 0, 255).astype(np.uint8)
    dt = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("nx", "<f4"), ("ny", "<f4"),
                   ("nz", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"),
                   ("alpha", "u1")])
    arr = np.zeros(len(pts), dt)
    for i, k in enumerate(("x", "y", "z")):
        arr[k] = pts[:, i]
        arr["n" + k] = nrm[:, i]
    arr["red"], arr["green"], arr["blue"] = rgb.T
    arr["alpha"] = 255
    head = ["ply", "format binary_little_endian 1.0",
            "comment sgpose point cloud of a reconstruction (opaque surfel centres), mm",
            f"element vertex {len(pts)}"] + \
        [f"property {'float' if dt[k] == np.float32 else 'uchar'} {k}" for k in dt.names] + \
        ["end_header"]
    header = ("\n".join(head) + "\n").encode()
    # the first vertex's alpha byte (0xFF) must lie in the first kilobyte (see the docstring)
    assert len(header) + dt.itemsize <= BINARY_PROBE_BYTES, len(header)
    atomic_write_bytes(path, header + arr.tobytes())
    return pts


def read_point_cloud(path: Path) -> np.ndarray:
    """(N,3) points (mm) of an exported model: a binary PLY of vertices only. A file with
    faces is a mesh, not a reconstruction, and is refused (exit 3): the pose network trains on
    the object Gaussians' point clouds alone."""
    path = Path(path)
    if not path.is_file():
        raise InvalidInputError(path, "model point cloud is missing")
    raw = path.read_bytes()
    props, n, _, offset, counts = parse_header(path, raw)
    for element, count in counts.items():
        if element != "vertex" and count > 0:
            raise InvalidInputError(path, f"has {count} {element}s: a mesh, not an exported "
                                          "reconstruction")
    for need in ("x", "y", "z"):
        if need not in (nm for nm, _ in props):
            raise InvalidInputError(path, "missing property", key=need)
    data = vertex_data(path, raw, props, n, offset)
    return np.stack([data[k].astype(np.float64) for k in ("x", "y", "z")], 1)
