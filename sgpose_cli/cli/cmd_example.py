"""`sgpose make-example`: write the procedural example BOP dataset."""

from __future__ import annotations

import time
from pathlib import Path

import click

from sgpose_cli.cli.common import (AppContext, explicit_values, report, step_context,
                                   step_options)


@click.command("make-example", short_help="Write the procedural example BOP dataset.",
               epilog="Example: sgpose -w ws make-example --n 20")
@click.option("--out", type=click.Path(path_type=Path), default=None,
              help="Dataset folder to write [default: WORKSPACE/example].")
@click.option("--n", "--n-images", "n_images", type=click.IntRange(1, 10000), default=60,
              show_default=True, help="Images in the test scene.")
@click.option("--seed", type=int, default=0, show_default=True,
              help="Seed of poses, backgrounds and noise.")
@step_options
@click.pass_context
def make_example_cmd(ctx: click.Context, out: Path | None, force: bool, dry_run: bool,
                     as_json: bool, checksum: bool, wait: bool, **_options) -> None:
    """Write a small deterministic BOP dataset (2 textured objects, occlusion, GT masks)."""
    from sgpose_cli.pipeline.make_example import run_make_example

    app: AppContext = ctx.obj
    t0 = time.time()
    run = run_make_example(step_context(app, force, dry_run, checksum, wait),
                           explicit_values(ctx), out)
    report(app, "make-example", run.results, as_json, t0, outputs=run.outputs,
           dry_run=dry_run, human=lambda: click.echo(f"example dataset: {run.outputs['dataset']}"))
