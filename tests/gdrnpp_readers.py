"""Re-implementations of what GDRNPP's own readers do with an export, for the tests (written
from shanice-l/gdrnpp_bop2022's `lib/utils/is_binary_file.py` and `lib/pysixd/inout.py`
`load_ply`; not their text).

- `is_binary`: binaryornot's test on the first 1024 bytes: two ratio tests, chardet's guess
  (a confident non-ASCII encoding that decodes the chunk means text), then the presence of a
  0x00 or 0xFF byte. Without chardet the guess counts as "not decodable", GDRNPP's path for
  any chunk that mixes an ASCII header with binary floats.
- `load_ply_vertices`: GDRNPP's header parse and its binary type table (float, double, int,
  uchar only), opened as binary or text by `is_binary` exactly as GDRNPP does.
- `Numpy1Unpickler` / `Numpy2Unpickler`: plain unpickling that resolves names as numpy 1.23
  (no `numpy._core`) or numpy 2 would, and records every name it was asked for.
"""

from __future__ import annotations

import io
import pickle
import struct

import numpy as np

_PRINTABLE = b"\n\r\t\f\b" + bytes(range(32, 127))
_HIGH = bytes(range(127, 256))
_TYPES = {"float": ("f", 4), "double": ("d", 8), "int": ("i", 4), "uchar": ("B", 1)}


def is_binary(path) -> bool:
    """GDRNPP's decision whether to open a file in binary mode."""
    with open(path, "rb") as f:
        chunk = f.read(1024)
    if not chunk:
        return False
    r1 = len(chunk.translate(None, _PRINTABLE)) / len(chunk)
    r2 = len(chunk.translate(None, _HIGH)) / len(chunk)
    likely = (r1 > 0.3 and r2 < 0.05) or (r1 > 0.8 and r2 > 0.8)
    decodable = False
    try:
        import chardet
        guess = chardet.detect(chunk)
        if (guess.get("confidence") or 0) > 0.9 and guess.get("encoding") not in (None, "ascii"):
            try:
                chunk.decode(guess["encoding"])
                decodable = True
            except (UnicodeDecodeError, LookupError):
                pass
    except ImportError:
        pass
    if likely:
        return not decodable
    if decodable:
        return False
    return b"\x00" in chunk or b"\xff" in chunk


def load_ply_vertices(path) -> dict[str, np.ndarray]:
    """The vertex properties of a PLY as GDRNPP's load_ply reads them."""
    binary = is_binary(path)
    f = open(path, "rb" if binary else "r")
    n, props, in_vertex, fmt_binary = 0, [], False, False
    while True:
        line = f.readline()
        line = (line if isinstance(line, str) else str(line, "utf-8")).rstrip("\n").rstrip("\r")
        if line.startswith("element vertex"):
            n, in_vertex = int(line.split()[-1]), True
        elif line.startswith("element"):
            in_vertex = False
        elif line.startswith("property") and in_vertex:
            props.append((line.split()[-1], line.split()[-2]))
        elif line.startswith("format"):
            fmt_binary = "binary" in line
        elif line.startswith("end_header"):
            break
    out = {k: np.zeros(n) for k, _ in props}
    for i in range(n):
        if fmt_binary:
            for k, t in props:
                code, size = _TYPES[t]                 # KeyError: a type GDRNPP lacks
                out[k][i] = struct.unpack(code, f.read(size))[0]
        else:
            vals = f.readline().rstrip("\n").rstrip("\r").split()
            for (k, _), v in zip(props, vals):
                out[k][i] = float(v)
    f.close()
    return out


class _Recording(pickle.Unpickler):
    absent: tuple[str, ...] = ()

    def __init__(self, data: bytes):
        super().__init__(io.BytesIO(data))
        self.names: list[tuple[str, str]] = []

    def find_class(self, module: str, name: str):
        self.names.append((module, name))
        if any(module == a or module.startswith(a + ".") for a in self.absent):
            raise ModuleNotFoundError(f"No module named {module!r}")
        return super().find_class(module, name)


class Numpy1Unpickler(_Recording):
    """Unpickles as under numpy 1.23, which has no `numpy._core`."""

    absent = ("numpy._core",)


class Numpy2Unpickler(_Recording):
    """Unpickles as under numpy 2 with the 1.x `numpy.core` shim removed."""

    absent = ("numpy.core",)
