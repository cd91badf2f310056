"""Compute devices: `--device auto|cpu|cuda[:N]` resolved against the installed torch build.

A step's device is its option, else its config key `device` (environment or sgpose.toml),
else $SGPOSE_DEVICE, else auto: CUDA when `torch.cuda.is_available()`, else the CPU. The
device changes where the arithmetic runs, not what a run computes, so it is kept out of
every parameter hash: a checkpoint written on one device resumes on the other.
"""

from __future__ import annotations

import contextlib
import os
import re
from pathlib import Path
from typing import Iterator

import torch

from sgpose_cli.errors import UsageError

ENV = "SGPOSE_DEVICE"
CHOICES = "auto, cpu, cuda or cuda:N"


def requested(value: str | None) -> str:
    """The device asked for: value when set, else $SGPOSE_DEVICE, else 'auto'."""
    return (value or os.environ.get(ENV) or "auto").strip().lower()


def resolve_device(value: str | None = None) -> torch.device:
    """The torch device of a --device value (see `requested`); UsageError (exit 2) for a
    malformed value or CUDA that this machine or torch build lacks."""
    spec = requested(value)
    if spec == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if spec == "cpu":
        return torch.device("cpu")
    m = re.fullmatch(r"cuda(?::(\d+))?", spec)
    if m is None:
        raise UsageError(f"--device {spec!r}: expected {CHOICES}")
    if not torch.cuda.is_available():
        raise UsageError(f"--device {spec}: {cuda_missing()}")
    idx = int(m.group(1) or 0)
    if idx >= torch.cuda.device_count():
        raise UsageError(f"--device {spec}: this machine has {torch.cuda.device_count()} CUDA "
                         f"device(s) (0..{torch.cuda.device_count() - 1})")
    return torch.device("cuda", idx)


def cuda_missing() -> str:
    """Why torch sees no CUDA device, naming the build."""
    build = torch.version.cuda
    if not build:
        return (f"torch {torch.__version__} is a CPU-only build (install a CUDA build of "
                f"torch, e.g. with `make install` on a machine where nvidia-smi works)")
    return (f"torch {torch.__version__} (CUDA {build}) finds no usable GPU: no NVIDIA driver, "
            f"or CUDA_VISIBLE_DEVICES={os.environ.get('CUDA_VISIBLE_DEVICES', '<unset>')!s} "
            f"hides them")


def describe(dev: torch.device) -> str:
    """The device as reports name it: 'cpu' or 'cuda:0 (NVIDIA H100 ...)'; configs hold str."""
    if dev.type != "cuda":
        return "cpu"
    return f"{dev} ({torch.cuda.get_device_name(dev)})"


def bf16_ok(dev: torch.device, cpu_bf16: bool = False) -> bool:
    """Whether bf16 autocast is used on dev: CUDA devices that support bf16 (Ampere and
    later); on the CPU only when asked (`cpu_bf16`), where it changes the numbers and pays only
    with native bf16 arithmetic (`cpu_native_bf16`)."""
    if dev.type == "cuda":
        return torch.cuda.is_bf16_supported()
    return dev.type == "cpu" and cpu_bf16


def cpu_native_bf16(cpuinfo: str = "/proc/cpuinfo") -> bool:
    """Whether this CPU multiplies bf16 natively (the avx512_bf16 or amx_bf16 flag of Linux's
    cpuinfo: AMD Zen 4, Intel Cooper Lake, Sapphire Rapids and later): elsewhere oneDNN
    emulates bf16, slower than float32."""
    try:
        text = Path(cpuinfo).read_text()
    except OSError:
        return False
    flags = next((ln.split(":", 1)[1].split() for ln in text.splitlines()
                  if ln.startswith("flags")), [])
    return "avx512_bf16" in flags or "amx_bf16" in flags


@contextlib.contextmanager
def autocast(dev: torch.device, cpu_bf16: bool = False) -> Iterator[None]:
    """bf16 autocast of the enclosed forward pass where `bf16_ok`, else nothing."""
    if bf16_ok(dev, cpu_bf16):
        with torch.autocast(dev.type, dtype=torch.bfloat16):
            yield
    else:
        yield


RUNTIME_KEYS = ("device", "loader_workers", "loader_cache_mb")
"""Config keys that say where and how fast a run computes, not what: never hashed."""


def hashed(values: dict, neutral: dict | None = None) -> dict:
    """A config's values without RUNTIME_KEYS, nor the keys of neutral where they hold its
    value (what parameter hashes and markers hold)."""
    neutral = neutral or {}
    return {k: v for k, v in values.items()
            if k not in RUNTIME_KEYS and not (k in neutral and v == neutral[k])}
