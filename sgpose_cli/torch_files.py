"""Checkpoints and model files that plain `torch.load(path)` opens (weights_only, the default
since torch 2.6) and that never run code when read.

A file holds only tensors, dicts, lists, tuples, strings, plain numbers, bools and None:
`to_safe` turns numpy arrays into tensors and numpy scalars into Python numbers before saving,
and `to_numpy` turns a loaded subtree's tensors back. Every load passes `weights_only=True`,
so a pickle that names anything else (a `__reduce__` that would run a command) is refused
before it is called; a truncated, foreign or refused file is exit 3 naming it.
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sgpose_cli.errors import InvalidInputError
from sgpose_cli.steps.atomic import atomic_write_bytes


def to_safe(obj: Any) -> Any:
    """obj with numpy arrays as tensors, numpy scalars and Paths as plain values (recursive
    through dicts, lists and tuples)."""
    if isinstance(obj, np.ndarray):
        return torch.from_numpy(np.array(obj))
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, dict):
        return {k: to_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(to_safe(v) for v in obj)
    return obj


def to_numpy(obj: Any) -> Any:
    """obj with every tensor as a numpy array (recursive through dicts, lists and tuples)."""
    if isinstance(obj, torch.Tensor):
        return obj.numpy()
    if isinstance(obj, dict):
        return {k: to_numpy(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(to_numpy(v) for v in obj)
    return obj


def save(path: Path, obj: Any) -> None:
    """torch.save of `to_safe(obj)`, atomically."""
    buf = io.BytesIO()
    torch.save(to_safe(obj), buf)
    atomic_write_bytes(path, buf.getvalue())


def load(path: Path, what: str) -> dict:
    """A file written by `save`, read with weights_only=True (exit 3 naming the file for a
    missing, truncated or foreign one, or one that names anything but plain data); what: the
    kind of file, for messages."""
    path = Path(path)
    if not path.is_file():
        raise InvalidInputError(path, f"{what} is missing")
    try:
        st = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, pickle.UnpicklingError, EOFError, ValueError, OSError, KeyError,
            AttributeError, TypeError, IndexError, MemoryError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise InvalidInputError(path, f"not a readable {what} ({first[:200]})") from None
    if not isinstance(st, dict):
        raise InvalidInputError(path, f"not a {what}: expected a dict, found "
                                      f"{type(st).__name__}")
    return st
