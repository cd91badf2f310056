"""Pickles of numpy arrays that any numpy opens and that never run code when read.

GDRNPP reads its XYZ crops and `fps_points.pkl` with `mmcv.load` (plain pickle) under numpy
< 1.24, whose arrays live in `numpy.core`; numpy 2 pickles name `numpy._core`, which numpy 1
cannot import. Writing reduces each array to `numpy.ndarray(shape, dtype_str, bytearray)`, so a
file names only `numpy.ndarray` and `builtins.bytearray`, present under both (and the array
comes back writable). Reading admits those two, the numpy 1.x and 2.x names of an ordinary
array pickle (older files), and nothing else: a `__reduce__` that would run a command is
refused before anything is called.
"""

from __future__ import annotations

import importlib
import io
import pickle
from pathlib import Path
from typing import Any

import numpy as np

from sgpose_cli.errors import InvalidInputError
from sgpose_cli.steps.atomic import atomic_write_bytes

PROTOCOL = 4                                             # Python >= 3.4 reads it
_NUMPY_CORE = ("numpy.core", "numpy._core")              # numpy 1.x, 2.x
_CORE_NAMES = {("multiarray", "_reconstruct"), ("multiarray", "scalar"),
               ("numeric", "_frombuffer")}                # protocol <= 4, and 5


class _PortablePickler(pickle.Pickler):
    """Pickles numpy arrays as numpy.ndarray(shape, dtype, bytearray)."""

    def reducer_override(self, obj: Any):
        if isinstance(obj, np.ndarray):
            if obj.dtype.hasobject:
                raise TypeError("object arrays are not portable")
            a = np.ascontiguousarray(obj)
            return np.ndarray, (a.shape, a.dtype.str, bytearray(a.tobytes()))
        return NotImplemented


def _plain(obj: Any) -> Any:
    """obj with numpy scalars as Python numbers (recursive through dicts, lists, tuples)."""
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        return {_plain(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_plain(v) for v in obj)
    return obj


def dumps(obj: Any) -> bytes:
    """Pickle bytes of dicts, lists, numbers, strings and numpy arrays (portable arrays;
    numpy scalars become Python numbers)."""
    buf = io.BytesIO()
    _PortablePickler(buf, protocol=PROTOCOL).dump(_plain(obj))
    return buf.getvalue()


def dump(path: Path, obj: Any) -> None:
    """Write `dumps(obj)` atomically."""
    atomic_write_bytes(path, dumps(obj))


class _ArrayUnpickler(pickle.Unpickler):
    """Resolves only the names a pickled numpy array needs."""

    def find_class(self, module: str, name: str):
        if module == "numpy" and name in ("ndarray", "dtype"):
            return getattr(np, name)
        if module == "builtins" and name == "bytearray":
            return bytearray
        if (module, name) == ("_codecs", "encode"):       # bytes in protocols 0-2
            import _codecs
            return _codecs.encode
        pkg, _, sub = module.rpartition(".")
        if pkg in _NUMPY_CORE and (sub, name) in _CORE_NAMES:
            return getattr(_numpy_core(sub), name)
        raise pickle.UnpicklingError(f"refused {module}.{name}")


def _numpy_core(sub: str):
    """numpy's `multiarray` or `numeric` module, wherever this numpy keeps it."""
    try:
        return importlib.import_module(f"numpy._core.{sub}")
    except ImportError:                                   # numpy < 2
        return importlib.import_module(f"numpy.core.{sub}")


def loads(data: bytes) -> Any:
    """Unpickle bytes that may hold only containers, numbers, strings and numpy arrays
    (pickle.UnpicklingError for anything else)."""
    return _ArrayUnpickler(io.BytesIO(data)).load()


def load(path: Path, what: str) -> Any:
    """A file's content through `loads` (exit 3 naming the file, for a missing file, a
    broken pickle, or one naming anything but arrays); what: the kind of file, for messages."""
    path = Path(path)
    try:
        return loads(path.read_bytes())
    except FileNotFoundError:
        raise InvalidInputError(path, f"{what} is missing") from None
    except (pickle.UnpicklingError, EOFError, AttributeError, ValueError, TypeError,
            IndexError, KeyError, MemoryError) as e:
        raise InvalidInputError(path, f"not a {what} pickle ({e})") from None
