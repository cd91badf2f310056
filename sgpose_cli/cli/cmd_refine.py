"""`sgpose refine`: render-and-compare refinement of a BOP results CSV on the object Gaussians."""

from __future__ import annotations

import time
from pathlib import Path

import click

from sgpose_cli.cli.common import (AppContext, ProgressBars, device_option, echo_info, report,
                                   split_objs, step_context, step_options)


@click.command("refine", short_help="Refine a BOP results CSV against the images.",
               epilog="Example: sgpose -w ws refine --dataset ws/lmo --results "
                      "ws/results/megapose_lmo-test.csv --masks cnos_lmo-test.json")
@click.option("--dataset", type=click.Path(path_type=Path, file_okay=False), required=True,
              help="BOP dataset root the estimates are for (images, cameras).")
@click.option("--split", default="test", show_default=True, help="Split of the estimates.")
@click.option("--results", type=click.Path(path_type=Path, dir_okay=False), required=True,
              help="BOP19 results CSV named METHOD_DATASET-SPLIT.csv (ours or any method's).")
@click.option("--obj", "objs", multiple=True,
              help="Refine only these objects (the others pass unchanged) [default: every "
                   "object of the CSV; each needs a reconstruction].")
@click.option("--masks", default=None,
              help="A BOP22 segmentation JSON (COCO RLE, as CNOS writes), or 'oracle' for the "
                   "dataset's GT masks (an upper bound) [default: none: the image's colour "
                   "posterior in the mask's place, the depth held].")
@click.option("--model", "model_dir", type=click.Path(path_type=Path, file_okay=False),
              default=None, help="A trained pose model (WORKSPACE/pose/NAME) whose predicted "
                                 "masks on each estimate's box, fused with the image's colour "
                                 "posterior, the silhouette term uses; only as good as its "
                                 "masks (docs/refine.md).")
@click.option("--depth", type=click.Choice(["auto", "on", "off"]), default="auto",
              show_default=True, help="RGB-D ICP first where the split has depth (auto), "
                                      "always (on: exit 2 without depth) or never.")
@device_option
@step_options
@click.pass_context
def refine_cmd(ctx: click.Context, dataset, split, results, objs, masks, model_dir, depth,
               device, force, dry_run, as_json, checksum, wait, **_options) -> None:
    """Refine each pose of a results CSV against its image with the workspace's object
    Gaussians; write WORKSPACE/results/METHOD-refined_DATASET-SPLIT.csv."""
    from sgpose_cli.pipeline.refine import run_refine

    app: AppContext = ctx.obj
    t0 = time.time()
    if masks is not None and model_dir is not None:
        raise click.UsageError("give at most one mask source: --masks or --model")
    with ProgressBars(app, as_json) as bars:
        run = run_refine(step_context(app, force, dry_run, checksum, wait, bars), dataset,
                         results, split, split_objs(objs), masks, model_dir, depth,
                         {"device": device} if device else {})
    report(app, "refine", run.results, as_json, t0, outputs=run.outputs, dry_run=dry_run,
           human=lambda: (echo_info(run.results),
                          click.echo(f"refined CSV: {run.outputs['results']} (masks: "
                                     f"{run.outputs['masks']})")))
