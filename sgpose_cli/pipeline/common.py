"""Shared pieces of the step functions: flags, progress callbacks, object resolution."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

from sgpose_cli.bop.names import resolve_obj
from sgpose_cli.errors import UsageError
from sgpose_cli.steps.engine import StepEngine, UnitResult

# progress(task, completed, total, status): one call per update of a unit's work
Progress = Callable[[str, int, int, str], None]


def no_progress(task: str, completed: int, total: int, status: str) -> None:
    """A progress callback that shows nothing."""


def no_log(msg: str) -> None:
    """A log callback that shows nothing."""


@dataclass
class StepContext:
    """Where a step runs and how: the workspace, the flags every step takes, and where its
    log lines and progress go."""

    workspace: Path
    """Workspace root (outputs, .sgpose/ markers and run configs)."""
    force: bool = False
    """Redo the selected units even when up to date."""
    dry_run: bool = False
    """Only report what would run."""
    checksum: bool = False
    """Fingerprint inputs by sha256 instead of size + mtime."""
    wait: bool = False
    """Wait for another process that holds a unit's lock instead of stopping."""
    log: Callable[[str], None] = no_log
    """One log line (the CLI prints it on stderr)."""
    progress: Progress = no_progress
    """Progress of a unit's work."""
    shard: tuple = (0, 1)
    """(k, n): run only the units i with i mod n == k (`StepEngine`)."""
    executor: Any = None
    """Runs several units at once in worker processes or Ray tasks (`steps.executor`)."""

    def engine(self, step: str) -> StepEngine:
        """The step engine of `step` with these flags."""
        return StepEngine(self.workspace, step, force=self.force, dry_run=self.dry_run,
                          checksum=self.checksum, wait=self.wait, log=self.log,
                          shard=self.shard, executor=self.executor)


@dataclass
class StepRun:
    """What a step did: one result per unit and the paths it writes."""

    results: list[UnitResult]
    outputs: dict[str, Any] = field(default_factory=dict)


def resolve_objs(objs: Iterable[str], names: dict[str, int], option: str = "--obj"
                 ) -> list[int]:
    """Object ids of names, ids or obj_XXXXXX (exit 2 naming the option for an unknown one)."""
    try:
        return [resolve_obj(o, names) for o in objs]
    except ValueError as e:
        raise UsageError(f"invalid value for {option}: {e}") from None


def as_path(p: Path | str | None) -> str:
    """A path as the string stored in parameters (resolved, so spellings agree)."""
    return "None" if p is None else str(Path(p).resolve())
