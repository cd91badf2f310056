"""A small resumable-step engine: units of work, done-markers holding input and parameter hashes.

A step (`masks`, `select-views`, ...) runs per unit (an object, a scene, a chunk). A unit is up to
date when its marker `<ws>/.sgpose/steps/<step>/<unit>.done.json` exists, its `params_hash`
matches and every input fingerprint (size + mtime_ns, or sha256) and every output still exists.
Markers are written only after the unit's outputs are complete, so an interrupted unit has none
and runs again (the pattern of make's targets and DVC's stage locks).
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from sgpose_cli import __version__
from sgpose_cli.steps.atomic import atomic_write_text


def params_hash(params: dict[str, Any]) -> str:
    """sha256 of the canonical JSON of a parameter dict."""
    blob = json.dumps(params, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()


def fingerprint(path: Path, checksum: bool = False) -> str:
    """Identity of an input file: sha256 with `checksum`, else size and mtime_ns."""
    st = path.stat()
    if not checksum:
        return f"{st.st_size}:{st.st_mtime_ns}"
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return "sha256:" + h.hexdigest()


@dataclass
class Unit:
    """One unit of a step: its inputs, parameters, outputs and the function that makes them."""

    name: str
    params: dict[str, Any]
    inputs: list[Path]
    outputs: list[Path]
    run: Callable[[], dict[str, Any]]
    seed: int | None = None


@dataclass
class UnitResult:
    """What happened to one unit: status is done, skipped, todo or stale (dry run)."""

    unit: str
    status: str
    reason: str = ""
    info: dict[str, Any] = field(default_factory=dict)
    elapsed_s: float = 0.0


class StepEngine:
    """Decides which units of a step are up to date, runs the others, writes their markers."""

    def __init__(self, workspace: Path, step: str, force: bool = False, dry_run: bool = False,
                 checksum: bool = False):
        self.workspace = Path(workspace)
        self.step = step
        self.force = force
        self.dry_run = dry_run
        self.checksum = checksum
        self.marker_dir = self.workspace / ".sgpose" / "steps" / step

    def marker_path(self, unit: str) -> Path:
        return self.marker_dir / f"{unit}.done.json"

    def _inputs(self, unit: Unit) -> dict[str, str]:
        return {str(p): fingerprint(p, self.checksum) for p in unit.inputs if p.exists()}

    def check(self, unit: Unit) -> tuple[str, str]:
        """('done', '') when the unit is up to date, else ('todo'|'stale', reason)."""
        mp = self.marker_path(unit.name)
        if not mp.is_file():
            return "todo", "no done-marker"
        try:
            marker = json.loads(mp.read_text())
        except (OSError, json.JSONDecodeError):
            return "stale", "unreadable done-marker"
        if marker.get("params_hash") != params_hash(unit.params):
            return "stale", "parameters changed"
        missing = [str(p) for p in unit.inputs if not p.exists()]
        if missing:
            return "stale", f"input missing: {missing[0]}"
        if marker.get("inputs") != self._inputs(unit):
            return "stale", "inputs changed"
        for p in unit.outputs:
            if not p.exists():
                return "stale", f"output missing: {p}"
        return "done", ""

    def run(self, units: list[Unit], on_unit: Callable[[UnitResult], None] | None = None
            ) -> list[UnitResult]:
        """Run every unit that is not up to date (all with force); dry run only reports."""
        results = []
        for unit in units:
            state, reason = self.check(unit)
            if state == "done" and not self.force:
                res = UnitResult(unit.name, "skipped", "up to date")
            elif self.dry_run:
                res = UnitResult(unit.name, "todo" if state != "done" else "stale",
                                 "forced" if state == "done" else reason)
            else:
                t0 = time.time()
                started = time.strftime("%Y-%m-%dT%H:%M:%S")
                info = unit.run() or {}
                elapsed = time.time() - t0
                self._write_marker(unit, started, info)
                res = UnitResult(unit.name, "done", reason or "forced", info, elapsed)
            results.append(res)
            if on_unit:
                on_unit(res)
        return results

    def _write_marker(self, unit: Unit, started: str, info: dict[str, Any]) -> None:
        marker = {
            "step": self.step, "unit": unit.name, "sgpose_version": __version__,
            "params_hash": params_hash(unit.params), "params": unit.params,
            "inputs": self._inputs(unit),
            "outputs": [_rel(p, self.workspace) for p in unit.outputs],
            "started": started, "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
            "seed": unit.seed, "info": info,
        }
        atomic_write_text(self.marker_path(unit.name),
                          json.dumps(marker, indent=1, sort_keys=True, default=str))


def _rel(p: Path, root: Path) -> str:
    """Workspace-relative path when possible (paths in JSON are workspace-relative)."""
    try:
        return str(Path(p).resolve().relative_to(root.resolve()))
    except ValueError:
        return str(p)


def list_markers(workspace: Path) -> list[dict[str, Any]]:
    """Every done-marker of a workspace, for `sgpose status`."""
    out = []
    root = Path(workspace) / ".sgpose" / "steps"
    if not root.is_dir():
        return out
    for mp in sorted(root.glob("*/*.done.json")):
        try:
            m = json.loads(mp.read_text())
        except (OSError, json.JSONDecodeError):
            m = {"step": mp.parent.name, "unit": mp.name[:-10], "broken": True}
        out.append(m)
    return out
