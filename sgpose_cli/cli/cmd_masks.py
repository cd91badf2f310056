"""`sgpose masks`: GT masks, visible masks and scene_gt_info from the dataset's meshes."""

from __future__ import annotations

import time
from pathlib import Path

import click

from sgpose_cli.cli.common import (AppContext, ProgressBars, explicit_values, report,
                                   step_context, step_options)


@click.command("masks", short_help="Masks and gt_info from the GT meshes.",
               epilog="Example: sgpose -w ws masks --dataset ../shared/data/lmo "
                               "--out ws/lmo")
@click.option("--dataset", type=click.Path(path_type=Path, file_okay=False), required=True,
              help="BOP dataset root (holds models/ and the split).")
@click.option("--split", default="test", show_default=True, help="Split folder to mask.")
@click.option("--scene", "scenes", type=int, multiple=True, help="Scene id(s) [default: all].")
@click.option("--out", type=click.Path(path_type=Path, file_okay=False), default=None,
              help="Write into a symlinked mirror of the dataset here (for read-only data).")
@click.option("--backend", type=click.Choice(["zbuffer", "raycast"]), default="zbuffer",
              show_default=True, help="Mesh renderer.")
@step_options
@click.pass_context
def masks_cmd(ctx: click.Context, dataset: Path, split: str, scenes: tuple[int, ...],
              out: Path | None, force: bool, dry_run: bool, as_json: bool, checksum: bool,
              wait: bool, **_options) -> None:
    """Write mask/ and mask_visib/ for every annotated instance; fill or check gt_info."""
    from sgpose_cli.pipeline.masks import run_masks

    app: AppContext = ctx.obj
    t0 = time.time()
    with ProgressBars(app, as_json) as bars:
        run = run_masks(step_context(app, force, dry_run, checksum, wait, bars), dataset,
                        explicit_values(ctx), split, list(scenes), out)

    def human() -> None:
        for r in run.results:
            if r.info.get("gt_info") == "checked":
                click.echo(f"  gt_info checked: bbox_obj within {r.info['bbox_tol_px']} px for "
                           f"{100 * r.info['bbox_obj_within_tol']:.1f}% of "
                           f"{r.info['bbox_obj_compared']} instances")
    report(app, "masks", run.results, as_json, t0, outputs=run.outputs, human=human,
           dry_run=dry_run)
