"""Shared pieces of the step functions: flags, progress callbacks, object resolution."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

from sgpose_cli.bop.names import resolve_obj
from sgpose_cli.errors import UsageError
from sgpose_cli.steps.engine import UnitResult

# progress(task, completed, total, status): one call per update of a unit's work
Progress = Callable[[str, int, int, str], None]


def no_progress(task: str, completed: int, total: int, status: str) -> None:
    """A progress callback that shows nothing."""


@dataclass
class StepFlags:
    """The flags every step takes."""

    force: bool = False
    """Redo the selected units even when up to date."""
    dry_run: bool = False
    """Only report what would run."""
    checksum: bool = False
    """Fingerprint inputs by sha256 instead of size + mtime."""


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
