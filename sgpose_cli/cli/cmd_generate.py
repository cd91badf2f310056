"""`sgpose render-occluded` and `sgpose export-bop`: the synthetic BOP training set."""

from __future__ import annotations

import time
from pathlib import Path

import click

from sgpose_cli.cli.common import (AppContext, ProgressBars, echo_info, explicit_values, report,
                                   split_objs, step_context, step_options)


@click.command("render-occluded", short_help="Render the synthetic BOP training split.",
               epilog="Example: sgpose -w ws render-occluded --obj mug,block --n 200")
@click.option("--obj", "objs", multiple=True, required=True,
              help="Reconstructed objects: names the dataset defines, ids or obj_XXXXXX; "
                   "repeatable or comma-separated.")
@click.option("--n", "-n", "n", type=click.IntRange(1), default=None,
              help="Images to render [default: 200].")
@click.option("--layout", type=click.Choice(["tabletop", "sphere", "split"]), default=None,
              help="tabletop: occluding objects on a plane [default]; sphere: one object per "
                   "image; split: the poses of --poses.")
@click.option("--poses", type=click.Path(path_type=Path, file_okay=False), default=None,
              help="With --layout split: a BOP split (e.g. lm/train_pbr) whose poses and "
                   "cameras to copy.")
@click.option("--backgrounds", type=click.Path(path_type=Path, file_okay=False), default=None,
              help="A folder of images to crop backgrounds from, or `views`: crops of the "
                   "reconstruction views around their annotated objects, for a view_bg_ratio "
                   "share of the images (a folder named views: give its absolute path) "
                   "[default: procedural].")
@click.option("--viewpoints", type=click.Choice(["views", "all"]), default=None,
              help="tabletop: views: each object seen from near one of its own views "
                   "[default]; all: from every side.")
@click.option("--distractors", type=click.IntRange(0), default=None,
              help="Procedural occluder shapes per tabletop image [default: 1].")
@click.option("--chunk-size", type=click.IntRange(1), default=None,
              help="Images per chunk folder [default: 1000].")
@click.option("--image-format", type=click.Choice(["jpg", "png"]), default=None,
              help="rgb/ file format [default: jpg].")
@click.option("--split", default=None, help="Split name to write [default: train_pbr].")
@click.option("--seed", type=int, default=None, help="Seed [default: 0].")
@click.option("--eval-model", type=click.Path(path_type=Path, file_okay=False), default=None,
              help="GT models folder (models/ of the dataset): score masks and XYZ against "
                   "the meshes afterwards; read for scoring only.")
@step_options
@click.pass_context
def render_occluded_cmd(ctx: click.Context, objs, poses, backgrounds, eval_model, force,
                        dry_run, as_json, checksum, wait, **_options) -> None:
    """Render RGB, depth, masks, visible masks and XYZ maps of the object Gaussians in
    occluded scenes; write WORKSPACE/train_pbr/ and WORKSPACE/xyz_crop/."""
    from sgpose_cli.pipeline.render_occluded import run_render_occluded

    app: AppContext = ctx.obj
    t0 = time.time()
    cli = {k: v for k, v in explicit_values(ctx).items() if v is not None}
    with ProgressBars(app, as_json) as bars:
        run = run_render_occluded(step_context(app, force, dry_run, checksum, wait, bars),
                                  split_objs(objs), cli, poses, backgrounds, eval_model)

    def human() -> None:
        echo_info(run.results)
        ev = run.outputs.get("eval_model")
        if ev:
            click.echo(f"{'object':<10}{'instances':>10}{'mask IoU':>10}{'visib IoU':>10}"
                       f"{'xyz med':>9}{'mean':>7}{'p95 mm':>8}")
            for o, r in ev["per_object"].items():
                click.echo(f"{o:<10}{r['instances']:>10}{r['mask_iou']:>10.3f}"
                           f"{r['visib_iou']:>10.3f}{r['xyz_median_mm']:>9.2f}"
                           f"{r['xyz_mean_mm']:>7.2f}{r['xyz_p95_mm']:>8.2f}")
    report(app, "render-occluded", run.results, as_json, t0, human=human, dry_run=dry_run,
           outputs=run.outputs)


@click.command("export-bop", short_help="Assemble a self-contained BOP training dataset.",
               epilog="Example: sgpose -w ws export-bop --include-real")
@click.option("--name", default=None,
              help="Dataset name: WORKSPACE/bop/NAME/ [default: the source dataset's].")
@click.option("--symmetries", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="A models_info.json-shaped file with the objects' symmetries (they cannot "
                   "be derived without CAD).")
@click.option("--include-real", is_flag=True,
              help="Also copy the given reconstruction views as train_real.")
@click.option("--real-scope", type=click.Choice(["free", "all"]), default="free",
              show_default=True,
              help="free: only the views no exported object holds out for testing; all: "
                   "every view (eval --model then scores none of them, for any object).")
@click.option("--split", default="train_pbr", show_default=True,
              help="The rendered split to export.")
@click.option("--layout", "xyz_layout", type=click.Choice(["gdrnpp", "bop"]), default="gdrnpp",
              show_default=True,
              help="gdrnpp: XYZ crops in <split>/xyz_crop/, GDRNPP's default xyz_root; bop: in "
                   "xyz_crop/<split>/, so split folders hold scenes only (bop_toolkit's scene "
                   "listing needs that).")
@click.option("--link", is_flag=True,
              help="Hard-link the rendered split instead of copying it: saves disk, but the "
                   "export then shares its files with the workspace, and a change to one "
                   "changes the other.")
@step_options
@click.pass_context
def export_bop_cmd(ctx: click.Context, name, symmetries, include_real, real_scope, split,
                   xyz_layout, link, force, dry_run, as_json, checksum, wait) -> None:
    """Write WORKSPACE/bop/NAME/: the rendered split(s), COCO annotations, GDRNPP xyz crops,
    point-cloud models with models_info.json; then check it."""
    from sgpose_cli.pipeline.export_bop import run_export_bop

    app: AppContext = ctx.obj
    t0 = time.time()
    run = run_export_bop(step_context(app, force, dry_run, checksum, wait), name, symmetries,
                         include_real, split, real_scope, xyz_layout, link)
    report(app, "export-bop", run.results, as_json, t0, human=lambda: echo_info(run.results),
           dry_run=dry_run, outputs=run.outputs)
