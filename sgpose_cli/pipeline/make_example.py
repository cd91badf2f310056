"""`sgpose make-example` as a step: one unit, the dataset folder, built under a temporary name."""

from __future__ import annotations

from pathlib import Path

from sgpose_cli.example.make_example import ExampleConfig, make_example
from sgpose_cli.pipeline.common import StepContext, StepRun
from sgpose_cli.steps.atomic import atomic_dir
from sgpose_cli.steps.config import resolve_checked, save_run_config
from sgpose_cli.steps.engine import Unit


def run_make_example(ctx: StepContext, cli_values: dict, out: Path | None = None) -> StepRun:
    """Write the procedural example dataset to `out` (default WORKSPACE/example)."""
    cfg = resolve_checked("make-example", ExampleConfig(), cli_values, ctx.workspace, ctx.log)
    out = Path(out or ctx.workspace / "example")

    def run() -> dict:
        with atomic_dir(out) as tmp:
            info = make_example(tmp, cfg)
        save_run_config(ctx.workspace, "make-example", cfg, {"out": str(out)})
        return info

    unit = Unit(name=out.name, params={**cfg.__dict__, "out": str(out.resolve())}, inputs=[],
                outputs=[out / "test_targets_bop19.json"], run=run, seed=cfg.seed)
    return StepRun(ctx.engine("make-example").run([unit]), {"dataset": str(out)})
