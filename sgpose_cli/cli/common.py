"""Shared CLI plumbing: workspace context, step flags, JSON output, progress on stderr."""

from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import click
from click.core import ParameterSource
from rich.console import Console
from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                           TimeRemainingColumn)

from sgpose_cli.steps.engine import UnitResult


@dataclass
class AppContext:
    """What every command gets: the workspace and how loud to be."""

    workspace: Path
    shard: tuple = (0, 1)
    argv: list = field(default_factory=list)
    """The command line after the program name (what parallel workers run again)."""
    workers: int | None = None
    """--workers (None: not given)."""
    executor: str = "local"
    verbose: bool = False
    quiet: bool = False
    console: Console = field(default_factory=lambda: Console(stderr=True))

    def log(self, msg: str) -> None:
        """A log line on stderr (suppressed by -q)."""
        if not self.quiet:
            self.console.print(msg, highlight=False, markup=False, soft_wrap=True)


def _set_workspace(ctx: click.Context, param: click.Parameter, value: Path | None) -> None:
    if value is not None:
        ctx.find_object(AppContext).workspace = value


def workspace_option(f: Callable) -> Callable:
    """-w/--workspace after the subcommand too (`sgpose status -w ws`); it overrides the one
    given before it."""
    return click.option("--workspace", "-w", type=click.Path(path_type=Path, file_okay=False),
                        default=None, expose_value=False, is_eager=True,
                        callback=_set_workspace,
                        help="Workspace root (as the global option; either place works).")(f)


def _set_shard(ctx: click.Context, param: click.Parameter, value: str | None) -> None:
    if value is not None:
        from sgpose_cli.errors import UsageError
        from sgpose_cli.steps.engine import parse_shard
        try:
            ctx.find_object(AppContext).shard = parse_shard(value)
        except UsageError as e:                      # as click's own bad value: exit 2
            raise click.BadParameter(str(e).split(": ", 1)[-1], ctx, param) from None


def _set_app(key: str) -> Callable:
    def cb(ctx: click.Context, param: click.Parameter, value) -> None:
        if value is not None:
            setattr(ctx.find_object(AppContext), key, value)
    return cb


def step_options(f: Callable) -> Callable:
    """--force, --wait, --dry-run, --json, --checksum, --shard, --workers, --executor and -w,
    shared by every step."""
    f = workspace_option(f)
    f = click.option("--executor", type=click.Choice(["local", "ray"]), default=None,
                     expose_value=False, callback=_set_app("executor"),
                     help="Where --workers run: local processes, or Ray tasks on the cluster "
                          "of RAY_ADDRESS (a local one without it; pip install "
                          "'sgpose[ray]'). With ray and no --workers: a task per unit.")(f)
    f = click.option("--workers", type=click.IntRange(min=0), default=None,
                     expose_value=False, callback=_set_app("workers"), metavar="N",
                     help="Run the units in N worker processes at once (each a --shard of "
                          "this command; the cores are split between them).")(f)
    f = click.option("--shard", default=None, expose_value=False, callback=_set_shard,
                     metavar="K/N",
                     help="Run only unit i of the step when i mod N = K (a job array's index "
                          "K of N); N shards over one workspace write what one run "
                          "writes.")(f)
    f = click.option("--checksum", is_flag=True,
                     help="Fingerprint inputs by sha256 instead of size+mtime.")(f)
    f = click.option("--json", "as_json", is_flag=True,
                     help="Print one JSON document on stdout.")(f)
    f = click.option("--dry-run", is_flag=True,
                     help="Show what would run (todo/skip/stale per unit) and exit 0.")(f)
    f = click.option("--wait", is_flag=True,
                     help="Wait for another sgpose process writing the same unit.")(f)
    f = click.option("--force", is_flag=True, help="Redo the selected units.")(f)
    return f


def device_option(f: Callable) -> Callable:
    """--device, for the steps that run torch (train-pose, reconstruct, refine, eval --model)."""
    return click.option("--device", default=None, metavar="auto|cpu|cuda[:N]",
                        help="Where torch computes [default: the step's config key device, "
                             "else $SGPOSE_DEVICE, else auto: CUDA when torch sees a GPU]; "
                             "cuda without one: exit 2.")(f)


def split_objs(objs: tuple[str, ...] | list[str]) -> list[str]:
    """--obj values, repeatable or comma-separated (`--obj ape,can --obj cat`)."""
    return [o.strip() for v in objs for o in str(v).split(",") if o.strip()]


def explicit_values(ctx: click.Context) -> dict[str, Any]:
    """Options the user gave on the command line (they beat env and sgpose.toml)."""
    return {k: v for k, v in ctx.params.items()
            if ctx.get_parameter_source(k) == ParameterSource.COMMANDLINE}


def make_progress(app: AppContext, as_json: bool) -> Progress:
    """A rich progress bar on stderr; off with --json, -q or when stderr is not a terminal."""
    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TextColumn("{task.fields[status]}"), TimeRemainingColumn(),
                    console=app.console,
                    disable=as_json or app.quiet or not app.console.is_terminal)


RATE_WINDOW_S = 120.0
"""Seconds of recent progress that the log lines' ETA is measured over, so that a step's
first units (cold caches, compilation, other work on the host) do not stretch it for the
rest of a long run."""


def window_rate(points: list[tuple[float, int]], window: float = RATE_WINDOW_S) -> float:
    """Units per second between the newest of points (time s, units completed; oldest first)
    and the newest one at least `window` s older (else the oldest); drops the points before
    that one, in place, so the list stays short. 0 without two points."""
    while len(points) > 2 and points[1][0] <= points[-1][0] - window:
        points.pop(0)
    (t0, c0), (t1, c1) = points[0], points[-1]
    return (c1 - c0) / (t1 - t0) if t1 > t0 else 0.0


class ProgressBars:
    """A pipeline progress callback (task, completed, total, status): one rich bar per task on a
    terminal; elsewhere (CI logs, make, nohup) a log line every SGPOSE_PROGRESS_EVERY seconds
    (default 5) and at the end, with the ETA at the rate of the last RATE_WINDOW_S. Use as a
    context manager around the step."""

    def __init__(self, app: AppContext, as_json: bool):
        self.app = app
        self.bars = make_progress(app, as_json)
        self.lines = not app.console.is_terminal and not app.quiet
        self.every = float(os.environ.get("SGPOSE_PROGRESS_EVERY", "5") or 5)
        self.tasks: dict[str, Any] = {}
        self.seen: dict[str, tuple[list, float]] = {}  # (time, completed) points, last line

    def __call__(self, task: str, completed: int, total: int, status: str) -> None:
        if task not in self.tasks:
            self.tasks[task] = self.bars.add_task(task, total=total, status="")
        self.bars.update(self.tasks[task], completed=completed, status=status)
        if self.lines:
            self._line(task, completed, total, status)

    def _line(self, task: str, completed: int, total: int, status: str) -> None:
        now = time.time()
        points, last = self.seen.setdefault(task, ([], 0.0))
        if now - last < self.every and completed < total:
            return
        points.append((now, completed))
        self.seen[task] = (points, now)
        rate = window_rate(points)
        eta = (total - completed) / rate if rate > 0 else float("nan")
        eta_s = f"ETA {eta // 60:.0f}m{eta % 60:02.0f}s" if eta == eta else "ETA ?"
        self.app.log(f"{task}: {completed}/{total} ({100 * completed / max(total, 1):.0f}%) "
                     f"{status} {eta_s}".replace("  ", " "))

    def __enter__(self) -> "ProgressBars":
        self.bars.__enter__()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.bars.__exit__(*exc)


def step_context(app: AppContext, force: bool, dry_run: bool, checksum: bool, wait: bool,
                 progress=None):
    """The pipeline's StepContext: the workspace, the shared step flags, logs on stderr."""
    from sgpose_cli.pipeline.common import StepContext, no_progress
    from sgpose_cli.steps.executor import ShardExecutor

    # ray without --workers: one task per unit (workers 0)
    parallel = app.executor == "ray" or (app.workers or 0) > 1
    ex = ShardExecutor(app.argv, app.workers or 0, app.executor, app.log) if parallel else None
    return StepContext(app.workspace, force=force, dry_run=dry_run, checksum=checksum,
                       wait=wait, log=app.log, progress=progress or no_progress,
                       shard=app.shard, executor=ex)


def echo_info(results: list[UnitResult]) -> None:
    """Each unit's reported figures on one line (floats to 3 decimals)."""
    for r in results:
        if r.info:
            click.echo("  " + r.unit + ": " + ", ".join(
                f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}"
                for k, v in r.info.items()))


def report(app: AppContext, step: str, results: list[UnitResult], as_json: bool, t0: float,
           outputs: dict[str, Any] | None = None, human: Callable[[], None] | None = None,
           dry_run: bool = False) -> None:
    """Print the step's result: one JSON document, or a short human summary."""
    statuses = {r.status for r in results}
    status = ("dry-run" if dry_run else "skipped" if statuses <= {"skipped"} else "ok")
    doc = {"step": step, "status": status,
           "units": [{"unit": r.unit, "status": r.status, "reason": r.reason, **r.info,
                      "elapsed_s": round(r.elapsed_s, 3)} for r in results],
           "outputs": outputs or {}, "elapsed_s": round(time.time() - t0, 3)}
    if as_json:
        sys.stdout.write(json.dumps(doc, default=str) + "\n")
        return
    for r in results:
        quiet_reason = r.status == "done" and r.reason == "no done-marker"
        extra = f" ({r.reason})" if r.reason and not quiet_reason else ""
        click.echo(f"{step} {r.unit}: {r.status}{extra}")
    if human is not None and not dry_run:
        human()
