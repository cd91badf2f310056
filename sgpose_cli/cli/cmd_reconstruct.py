"""`sgpose reconstruct`: the sparse-view object Gaussian of each object (resumable)."""

from __future__ import annotations

import time
from pathlib import Path

import click

from sgpose_cli.cli.common import (AppContext, ProgressBars, device_option, echo_info,
                                   explicit_values, report, split_objs, step_context,
                                   step_options)

# CLI options that set a config key of the same name; --no-X flags switch X off
CONFIG_OPTIONS = ("iterations", "resolution", "init", "seed", "device")
OFF_FLAGS = ("warp", "geo", "normal", "prune")


@click.command("reconstruct", short_help="Train each object's Gaussian from its views.",
               epilog="Example: sgpose -w ws reconstruct --obj mug --eval-model "
                      "ws/example/models/obj_000001.ply")
@click.option("--obj", "objs", multiple=True, required=True,
              help="Object: a name the dataset defines, an id (1) or obj_000001; repeatable or "
                   "comma-separated.")
@click.option("--views", "views_file", type=click.Path(path_type=Path, dir_okay=False),
              default=None, help="Views file [default: WORKSPACE/views/obj_XXXXXX/views.json].")
@click.option("--preset", type=click.Choice(["cpu", "gpu"]), default="cpu", show_default=True,
              help="cpu: 3k iterations, crops >= 384 px; gpu: the paper's 30k schedule.")
@click.option("--iterations", type=click.IntRange(1), default=None,
              help="Total iterations (milestones keep their fractions).")
@click.option("--resolution", type=click.IntRange(0), default=None,
              help="Training crop size in px (0 = native crop, raised to min_resolution).")
@click.option("--init", type=click.Choice(["cuboid", "sfm"]), default="cuboid",
              show_default=True, help="Initial points: the carved cuboid, or pycolmap's.")
@click.option("--no-warp", is_flag=True, help="Ablation: no synthetic view warping.")
@click.option("--no-geo", is_flag=True, help="Ablation: no depth-distortion (L_geo) term.")
@click.option("--no-normal", is_flag=True, help="Ablation: no normal-consistency term.")
@click.option("--no-prune", is_flag=True, help="No online floater pruning (the paper skips "
                                               "it for phone and driller).")
@click.option("--eval-model", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="GT mesh (mm) for point-cloud accuracy; read for scoring only.")
@click.option("--compact-ply", is_flag=True,
              help="Write only the trained SH bands (default: zero-padded to degree 3, the "
                   "layout 3DGS / 2DGS loaders assume).")
@click.option("--seed", type=int, default=0, show_default=True,
              help="Seed of the initial points, view order and warps.")
@device_option
@step_options
@click.pass_context
def reconstruct_cmd(ctx: click.Context, objs, views_file, preset, eval_model, compact_ply,
                    force, dry_run, as_json, checksum, wait, **_options) -> None:
    """Train the object Gaussian from the selected views; write splats/obj_XXXXXX/."""
    from sgpose_cli.pipeline.reconstruct import run_reconstruct

    app: AppContext = ctx.obj
    t0 = time.time()
    given = explicit_values(ctx)   # only these beat SGPOSE_RECONSTRUCT_* and sgpose.toml
    cli = {k: given[k] for k in CONFIG_OPTIONS if given.get(k) is not None}
    cli.update({k: False for k in OFF_FLAGS if given.get(f"no_{k}")})
    with ProgressBars(app, as_json) as bars:
        run = run_reconstruct(step_context(app, force, dry_run, checksum, wait, bars),
                              split_objs(objs), cli, preset, views_file, eval_model,
                              compact_ply)
    report(app, "reconstruct", run.results, as_json, t0, human=lambda: echo_info(run.results),
           dry_run=dry_run, outputs=run.outputs)
