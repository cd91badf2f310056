"""A small resumable-step engine: units of work, done-markers holding input and parameter hashes.

A step (`masks`, `select-views`, ...) runs per unit (an object, a scene, a chunk). A unit is up to
date when its marker `<ws>/.sgpose/steps/<step>/<unit>.done.json` exists, its `params_hash`
matches, every input fingerprint (size + mtime_ns, or sha256) is unchanged, and every output
still exists with the fingerprint it had when the marker was written (an output truncated or
rewritten behind the engine's back makes the unit stale). A file whose mtime alone moved (a copy
without `-a`, a dataset downloaded or mounted again) is unchanged when its sha256 is the one the
marker recorded (`content_sha256`, git's index rule: stat first, content where stat differs), so
one touched file does not rerun every step below it. Paths inside the workspace are stored
relative to it, so a workspace moved or copied stays up to date.
Markers are written only after the unit's outputs are complete and pass the unit's own check,
so an interrupted or broken unit has none and runs again (the pattern of make's targets and
DVC's stage locks). While a unit runs, its process holds an advisory lock
(`<unit>.lock`, fcntl.flock) beside the marker: a second process on the same unit waits or
stops, instead of doing the same work over the first one's files. A unit sweeps the stale
temporaries of its own outputs (left by a killed run) before it starts. With an executor
(`steps.executor`), the units to do run first in worker processes or Ray tasks, each one a
shard of the same command; the engine then reports them from their markers.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

from sgpose_cli import __version__
from sgpose_cli.errors import SgposeError, UsageError
from sgpose_cli.steps.atomic import atomic_write_text, sweep_tmp


class UnitBusyError(SgposeError):
    """Another process holds the unit's lock (exit 1)."""


class OutputCheckError(SgposeError):
    """A unit's outputs failed its own check: no done-marker is written (exit 1)."""


def params_hash(params: dict[str, Any]) -> str:
    """sha256 of the canonical JSON of a parameter dict."""
    blob = json.dumps(params, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()


SHA256_PREFIX = "sha256:"     # a `--checksum` fingerprint; the others are "size:mtime_ns"


def fingerprint(path: Path, checksum: bool = False) -> str:
    """Identity of an input file: sha256 with `checksum`, else size and mtime_ns."""
    st = path.stat()
    if not checksum:
        return f"{st.st_size}:{st.st_mtime_ns}"
    return SHA256_PREFIX + sha256_file(path)


def sha256_file(path: Path) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def content_hashes(paths: list[Path], workspace: Path, known: dict[str, str]) -> dict[str, str]:
    """{workspace-relative path: sha256} of the files among paths (what a file whose mtime
    moved is compared against); a path whose fingerprint in known is already a sha256 (the
    inputs under `--checksum`) is not read again."""
    out = {}
    for p in paths:
        rel = _rel(p, workspace)
        if known.get(rel, "").startswith(SHA256_PREFIX):
            out[rel] = known[rel][len(SHA256_PREFIX):]
        elif Path(p).is_file():
            out[rel] = sha256_file(p)
    return out


def same_file(rel: str, recorded: str, current: str, hashes: dict[str, str],
              workspace: Path) -> bool:
    """Whether a file still holds what a marker recorded: the same fingerprint, or, where only
    its mtime moved (the same size), the sha256 in hashes. A sha256 fingerprint that differs
    is other bytes."""
    if recorded == current:
        return True
    if (recorded.startswith(SHA256_PREFIX) or rel not in hashes
            or recorded.split(":")[0] != current.split(":")[0]):
        return False
    return sha256_file(_in_ws(rel, workspace)) == hashes[rel]


def unchanged(recorded: dict[str, str], current: dict[str, str], marker: dict[str, Any],
              workspace: Path) -> bool:
    """Whether the fingerprinted files are the ones a marker recorded: the same paths, each
    holding what it held (`same_file`)."""
    hashes = marker.get("content_sha256") or {}
    return recorded.keys() == current.keys() and all(
        same_file(rel, fp, current[rel], hashes, workspace) for rel, fp in recorded.items())


@dataclass
class Unit:
    """One unit of a step: its inputs, parameters, outputs and the function that makes them."""

    name: str
    params: dict[str, Any]
    inputs: list[Path]
    outputs: list[Path]
    run: Callable[[], dict[str, Any]]
    seed: int | None = None
    verify: Callable[[], list[str]] | None = None
    """Problems of the finished outputs (empty: usable); any problem keeps the marker away."""
    note: Callable[[], str] | None = None
    """A detail for dry runs and logs of a unit that will run (e.g. where it resumes)."""


@dataclass
class UnitResult:
    """What happened to one unit: status is done, skipped, todo or stale (dry run)."""

    unit: str
    status: str
    reason: str = ""
    info: dict[str, Any] = field(default_factory=dict)
    elapsed_s: float = 0.0


def parse_shard(text: str) -> tuple[int, int]:
    """(k, n) of a `K/N` shard (0 <= K < N); UsageError (exit 2) for anything else."""
    try:
        k, n = (int(x) for x in str(text).split("/"))
    except ValueError:
        raise UsageError(f"--shard {text!r}: expected K/N, e.g. 0/4") from None
    if not 0 <= k < n:
        raise UsageError(f"--shard {text!r}: K must be in 0..N-1 and N >= 1")
    return k, n


SHARD_SKIP = "another shard's unit"


class StepEngine:
    """Decides which units of a step are up to date, runs the others, writes their markers.

    With shard (k, n), unit i of the step's (stable, sorted) unit list is this process's only
    when i mod n == k; the others are reported skipped. n processes over one workspace, in
    any order or at once, then write what one process writes (each unit's lock keeps two
    from writing one unit): what a Slurm job array or a Kubernetes indexed Job needs."""

    def __init__(self, workspace: Path, step: str, force: bool = False, dry_run: bool = False,
                 checksum: bool = False, wait: bool = False,
                 log: Callable[[str], None] | None = None, shard: tuple[int, int] = (0, 1),
                 executor: Any = None):
        self.shard = shard
        self.executor = executor   # steps.executor.ShardExecutor: run the units in workers
        self.workspace = Path(workspace)
        self.step = step
        self.force = force
        self.dry_run = dry_run
        self.checksum = checksum
        self.wait = wait
        self.log = log or (lambda msg: None)
        self.marker_dir = self.workspace / ".sgpose" / "steps" / step

    def marker_path(self, unit: str) -> Path:
        return self.marker_dir / f"{unit}.done.json"

    def _inputs(self, unit: Unit) -> dict[str, str]:
        # workspace-relative (resolved first, so `ws/example` and its absolute spelling agree)
        return {_rel(p, self.workspace): fingerprint(p, self.checksum) for p in unit.inputs
                if p.exists()}

    def _params(self, unit: Unit) -> dict[str, Any]:
        # absolute paths inside the workspace (steps resolve them) as $WS/<relative path>
        return workspace_relative(unit.params, self.workspace)

    @contextlib.contextmanager
    def lock(self, unit: str) -> Iterator[None]:
        """Hold the unit's advisory lock; another holder means UnitBusyError, or a wait."""
        self.marker_dir.mkdir(parents=True, exist_ok=True)
        path = self.marker_dir / f"{unit}.lock"
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError as e:
                if e.errno not in (errno.EAGAIN, errno.EACCES):
                    raise
                holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "?"
                if not self.wait:
                    raise UnitBusyError(f"{self.step} unit {unit} is being written by pid "
                                        f"{holder} (pass --wait to wait for it)") from None
                self.log(f"{self.step} {unit}: waiting for pid {holder}")
                fcntl.flock(fd, fcntl.LOCK_EX)
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
            yield
        finally:
            os.close(fd)   # closing releases the lock; the file stays (deleting it would race)

    def check(self, unit: Unit) -> tuple[str, str]:
        """('done', '') when the unit is up to date, else ('todo'|'stale', reason)."""
        mp = self.marker_path(unit.name)
        if not mp.is_file():
            return "todo", "no done-marker"
        marker = read_marker(mp)
        if marker is None:
            return "stale", "unreadable done-marker"
        if marker.get("params_hash") != params_hash(self._params(unit)):
            return "stale", "parameters changed"
        missing = [str(p) for p in unit.inputs if not p.exists()]
        if missing:
            return "stale", f"input missing: {missing[0]}"
        if not unchanged(marker.get("inputs") or {}, self._inputs(unit), marker, self.workspace):
            return "stale", "inputs changed"
        for p in unit.outputs:
            if not p.exists():
                return "stale", f"output missing: {p}"
        changed = changed_outputs(marker, self.workspace)
        if changed:
            return "stale", f"output changed since its marker: {changed[0]}"
        return "done", ""

    def mine(self, items: list) -> list:
        """This shard's items of a list in the step's unit order (every one without
        sharding): the units themselves, or what they were made from."""
        k, n = self.shard
        return [u for i, u in enumerate(items) if i % n == k]

    def complete(self, units: list[Unit]) -> bool:
        """Every unit up to date (whichever shard wrote it)."""
        return all(self.check(u)[0] == "done" for u in units)

    def run(self, units: list[Unit], on_unit: Callable[[UnitResult], None] | None = None
            ) -> list[UnitResult]:
        """Run every unit of this shard that is not up to date (all with force); dry run only
        reports."""
        results = []
        k, n = self.shard
        handed = self._hand_out(units)
        for i, unit in enumerate(units):
            if i % n != k:
                results.append(UnitResult(unit.name, "skipped", SHARD_SKIP))
                continue
            state, reason = self.check(unit)
            if unit.name in handed and state == "done":
                res = self._worker_result(unit)
            elif state == "done" and not self.force:
                res = UnitResult(unit.name, "skipped", "up to date")
            elif self.dry_run:
                why = "forced" if state == "done" else reason
                note = unit.note() if unit.note else ""
                res = UnitResult(unit.name, "todo" if state != "done" else "stale",
                                 f"{why}; {note}" if note else why)
            else:
                res = self._run_locked(unit, reason)
            results.append(res)
            if on_unit:
                on_unit(res)
        return results

    def _hand_out(self, units: list[Unit]) -> set[str]:
        """With an executor, run this shard's units to do in its workers; the names handed."""
        if self.executor is None or self.dry_run:
            return set()
        todo = [u.name for u in self.mine(units) if self.force or self.check(u)[0] != "done"]
        if not self.executor.wants(len(todo)):
            return set()
        self.executor(self.shard, len(todo))
        return set(todo)

    def _worker_result(self, unit: Unit) -> UnitResult:
        """The result of a unit that a worker made, from its marker."""
        m = read_marker(self.marker_path(unit.name)) or {}
        return UnitResult(unit.name, "done", "by a worker", m.get("info") or {},
                          float(m.get("elapsed_s") or 0.0))

    def _run_locked(self, unit: Unit, reason: str) -> UnitResult:
        """Run one unit under its lock: sweep, run, check the outputs, write the marker."""
        with self.lock(unit.name):
            state, reason = self.check(unit)   # another process may have finished it
            if state == "done" and not self.force:
                return UnitResult(unit.name, "skipped", "up to date")
            swept = sweep_tmp(unit.outputs)
            if swept:
                self.log(f"{self.step} {unit.name}: removed {len(swept)} stale temporaries "
                         f"of an interrupted run ({swept[0].name} ...)")
            if unit.note:
                note = unit.note()
                if note:
                    self.log(f"{self.step} {unit.name}: {note}")
            t0 = time.time()
            started = time.strftime("%Y-%m-%dT%H:%M:%S")
            info = unit.run() or {}
            problems = unit.verify() if unit.verify else []
            if problems:
                raise OutputCheckError(f"{self.step} {unit.name}: {problems[0]} (no done-marker "
                                       "written)")
            elapsed = time.time() - t0
            self._write_marker(unit, started, info, elapsed)
        return UnitResult(unit.name, "done", reason or "forced", info, elapsed)

    def _write_marker(self, unit: Unit, started: str, info: dict[str, Any], elapsed: float
                      ) -> None:
        params, inputs = self._params(unit), self._inputs(unit)
        marker = {
            "step": self.step, "unit": unit.name, "sgpose_version": __version__,
            "params_hash": params_hash(params), "params": params,
            "inputs": inputs,
            "outputs": [_rel(p, self.workspace) for p in unit.outputs],
            "output_fingerprints": output_fingerprints(unit.outputs, self.workspace),
            "content_sha256": content_hashes([*unit.inputs, *unit.outputs], self.workspace,
                                             inputs),
            "started": started, "finished": time.strftime("%Y-%m-%dT%H:%M:%S"),
            "seed": unit.seed, "info": info, "elapsed_s": round(elapsed, 3),
        }
        atomic_write_text(self.marker_path(unit.name),
                          json.dumps(marker, indent=1, sort_keys=True, default=str))


def workspace_relative(value: Any, workspace: Path) -> Any:
    """value with every string that is an absolute path inside the workspace written as
    `$WS/<path relative to it>` (recursive through dicts and lists)."""
    root = str(Path(workspace).resolve())
    if isinstance(value, str):
        if value == root or value.startswith(root + os.sep):
            return "$WS" + value[len(root):]
        return value
    if isinstance(value, dict):
        return {k: workspace_relative(v, workspace) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [workspace_relative(v, workspace) for v in value]
    return value


def output_fingerprints(outputs: list[Path], workspace: Path) -> dict[str, str]:
    """{workspace-relative path: size:mtime_ns} of the output files that exist (folders are
    only checked for existence)."""
    return {_rel(p, workspace): fingerprint(p) for p in outputs if Path(p).is_file()}


def _in_ws(rel: str, workspace: Path) -> Path:
    """A marker's path (workspace-relative, or absolute outside it) as a Path."""
    return Path(rel) if Path(rel).is_absolute() else Path(workspace) / rel


def changed_outputs(marker: dict[str, Any], workspace: Path) -> list[str]:
    """The marker's output files (as recorded) that are gone or no longer hold what they held
    (`same_file`: a file whose mtime alone moved still does)."""
    hashes = marker.get("content_sha256") or {}
    out = []
    for rel, fp in (marker.get("output_fingerprints") or {}).items():
        path = _in_ws(rel, workspace)
        if not path.is_file() or not same_file(rel, fp, fingerprint(path), hashes, workspace):
            out.append(rel)
    return out


def marker_state(marker: dict[str, Any], workspace: Path) -> str:
    """'done', or why a marker's unit is stale judged by its recorded outputs alone (what
    `sgpose status` can tell without the step's inputs): 'output missing: P' or
    'output changed: P'."""
    for rel in marker.get("outputs", []):
        if not _in_ws(rel, workspace).exists():
            return f"output missing: {rel}"
    changed = changed_outputs(marker, workspace)
    return f"output changed: {changed[0]}" if changed else "done"


def _rel(p: Path, root: Path) -> str:
    """Workspace-relative path when inside it, else the resolved absolute path (so every
    spelling of one file gives one string)."""
    full = Path(p).resolve()
    try:
        return str(full.relative_to(Path(root).resolve()))
    except ValueError:
        return str(full)


def read_marker(path: Path) -> dict[str, Any] | None:
    """A done-marker's content, or None when it does not parse as a JSON object (a marker that
    cannot be read means "todo", never an error)."""
    try:
        m = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    return m if isinstance(m, dict) else None


def list_markers(workspace: Path) -> list[dict[str, Any]]:
    """Every done-marker of a workspace, for `sgpose status`."""
    out = []
    root = Path(workspace) / ".sgpose" / "steps"
    if not root.is_dir():
        return out
    for mp in sorted(root.glob("*/*.done.json")):
        m = read_marker(mp)
        out.append(m if m is not None else
                   {"step": mp.parent.name, "unit": mp.name[:-10], "broken": True})
    return out
