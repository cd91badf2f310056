"""Training checkpoints: the whole state of a run, so an interrupted run resumes bit for bit.

A checkpoint holds the iteration, the model and optimiser state, the log, the events and the
synthetic views, tagged with the config's hash: a checkpoint of another config is not resumed.
The file is plain data (`torch_files`): it opens with weights_only and runs no code.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path
from typing import Any

from sgpose_cli import devices, torch_files
from sgpose_cli.recon.config import ReconConfig
from sgpose_cli.recon.data import View

CKPT_NAME = "last.pt"


def ckpt_path(out_dir: Path) -> Path:
    """Where a reconstruction in `out_dir` keeps its checkpoint."""
    return Path(out_dir) / "ckpt" / CKPT_NAME


def config_hash(cfg: ReconConfig) -> str:
    """Short sha256 of the config's canonical JSON."""
    return hashlib.sha256(json.dumps(devices.hashed(dataclasses.asdict(cfg)), sort_keys=True,
                                     default=str).encode()).hexdigest()[:16]


def save(path: Path, cfg: ReconConfig, it: int, elapsed: float, model_state: dict,
         log: list[dict], events: list[dict], warp_views: list[View]) -> None:
    """Write a checkpoint atomically."""
    st = {"it": it, "elapsed": elapsed, "cfg": config_hash(cfg), "model": model_state,
          "log": log, "events": events, "warp": [dataclasses.asdict(v) for v in warp_views]}
    torch_files.save(path, st)


def load(path: Path | None, cfg: ReconConfig) -> dict[str, Any] | None:
    """The checkpoint at `path` if it exists and was written with this config, else None;
    its 'warp' entry holds View objects again."""
    if path is None or not Path(path).is_file():
        return None
    st = torch_files.load(path, "reconstruction checkpoint")
    if st.get("cfg") != config_hash(cfg):
        return None
    st["warp"] = [View(**torch_files.to_numpy(d)) for d in st["warp"]]
    st["log"], st["events"] = torch_files.to_numpy(st["log"]), torch_files.to_numpy(st["events"])
    return st


def resume_iteration(path: Path, cfg: ReconConfig) -> int:
    """The iteration a run with `cfg` would resume at from `path` (0 = from the start)."""
    st = load(path, cfg)
    return 0 if st is None else int(st["it"])
