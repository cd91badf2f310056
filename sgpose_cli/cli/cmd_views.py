"""`sgpose select-views`: choose an object's sparse reconstruction views, hold out the rest."""

from __future__ import annotations

import time
from pathlib import Path

import click

from sgpose_cli.cli.common import (AppContext, explicit_values, report, split_objs,
                                   step_context, step_options)


@click.command("select-views", short_help="Choose the sparse reconstruction views.",
               epilog="Example: sgpose -w ws select-views --dataset ws/example --obj mug --n 10 "
                      "--min-visib 0.9")
@click.option("--dataset", type=click.Path(path_type=Path, file_okay=False), required=True,
              help="BOP dataset root (with masks and scene_gt_info.json).")
@click.option("--split", default="test", show_default=True, help="Split folder to read.")
@click.option("--scene", type=int, default=None,
              help="Scene id [default: the split's only scene].")
@click.option("--obj", "objs", multiple=True, required=True,
              help="Object: a name the dataset defines, an id (1) or obj_000001; repeatable or "
                   "comma-separated.")
@click.option("--n", "-n", "n", type=click.IntRange(1), default=10, show_default=True,
              help="How many views to select.")
@click.option("--strategy", type=click.Choice(["uniform", "random", "max-rotation", "max-iou"]),
              default="uniform", show_default=True, help="How to choose (paper: uniform).")
@click.option("--min-visib", type=click.FloatRange(0, 1), default=0.9, show_default=True,
              help="Candidates need at least this stored visib_fract.")
@click.option("--seed", type=int, default=0, show_default=True,
              help="Seed of the random strategy.")
@step_options
@click.pass_context
def select_views_cmd(ctx: click.Context, dataset: Path, split: str, scene: int | None,
                     objs: tuple[str, ...], force: bool, dry_run: bool, as_json: bool,
                     checksum: bool, wait: bool, **_options) -> None:
    """Pick N views of each object for reconstruction; write views/obj_XXXXXX/views.json."""
    from sgpose_cli.pipeline.select_views import run_select_views

    app: AppContext = ctx.obj
    t0 = time.time()
    run = run_select_views(step_context(app, force, dry_run, checksum, wait), dataset,
                           split_objs(objs), explicit_values(ctx), split, scene)

    def human() -> None:
        for r in run.results:
            if "views" in r.info:
                click.echo(f"  {r.unit}: views {r.info['views']} (held out "
                           f"{r.info['heldout']})")
    report(app, "select-views", run.results, as_json, t0, human=human, dry_run=dry_run,
           outputs=run.outputs)
