"""`sgpose train-pose`: the GDR-Net-style pose network on an exported BOP dataset."""

from __future__ import annotations

import time
from pathlib import Path

import click

from sgpose_cli.cli.common import (AppContext, ProgressBars, device_option, echo_info,
                                   explicit_values, report, split_objs, step_context,
                                   step_options)


@click.command("train-pose", short_help="Train the pose network on an exported dataset.",
               epilog="Example: sgpose -w ws train-pose --dataset ws/bop/example --preset tiny")
@click.option("--dataset", type=click.Path(path_type=Path, file_okay=False), required=True,
              help="An exported dataset (WORKSPACE/bop/NAME): its train_pbr (and train_real), "
                   "xyz_crop/ and models/.")
@click.option("--obj", "objs", multiple=True,
              help="Objects to train [default: every object of models_info.json]; "
                   "repeatable or comma-separated.")
@click.option("--preset", type=click.Choice(["tiny", "lite", "full"]), default=None,
              help="tiny: tests; lite: CPU (128 px ROIs); full: GPU [default: full on CUDA, "
                   "else lite].")
@click.option("--iterations", type=click.IntRange(1), default=None,
              help="Training iterations [default: the preset's].")
@click.option("--batch", type=click.IntRange(1), default=None,
              help="ROIs per iteration [default: the preset's].")
@click.option("--seed", type=int, default=None, help="Seed [default: 0].")
@device_option
@step_options
@click.pass_context
def train_pose_cmd(ctx: click.Context, dataset, objs, preset, force, dry_run, as_json, checksum,
                   wait, **_options) -> None:
    """Train one class-aware GDR-Net-style model; write WORKSPACE/pose/NAME/."""
    from sgpose_cli.pipeline.train_pose import run_train_pose

    app: AppContext = ctx.obj
    t0 = time.time()
    cli = {k: v for k, v in explicit_values(ctx).items()
           if k in ("iterations", "batch", "seed", "device") and v is not None}
    with ProgressBars(app, as_json) as bars:
        run = run_train_pose(step_context(app, force, dry_run, checksum, wait, bars), dataset,
                             split_objs(objs), cli, preset)
    report(app, "train-pose", run.results, as_json, t0, human=lambda: echo_info(run.results),
           dry_run=dry_run, outputs=run.outputs)
