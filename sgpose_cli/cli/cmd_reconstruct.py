"""`sgpose reconstruct`: the sparse-view object Gaussian of each object (resumable)."""

from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path

import click

from sgpose_cli.cli.common import (AppContext, explicit_values, make_progress, report,
                                   step_options)
from sgpose_cli.errors import InvalidInputError
from sgpose_cli.steps.engine import StepEngine, Unit


@click.command("reconstruct")
@click.option("--obj", "objs", multiple=True, required=True,
              help="Object: name (ape), id (1) or obj_000001; repeatable.")
@click.option("--views", "views_file", type=click.Path(path_type=Path, dir_okay=False),
              default=None, help="Views file [default: WORKSPACE/views/obj_XXXXXX/views.json].")
@click.option("--preset", type=click.Choice(["cpu", "gpu"]), default="cpu", show_default=True)
@click.option("--iterations", type=click.IntRange(1), default=None,
              help="Total iterations (milestones keep their fractions).")
@click.option("--resolution", type=click.IntRange(0), default=None,
              help="Training crop size in px (0 = native crop, raised to min_resolution).")
@click.option("--init", type=click.Choice(["cuboid", "sfm"]), default="cuboid",
              show_default=True)
@click.option("--no-warp", is_flag=True, help="Ablation: no synthetic view warping.")
@click.option("--no-geo", is_flag=True, help="Ablation: no depth-distortion (L_geo) term.")
@click.option("--no-normal", is_flag=True, help="Ablation: no normal-consistency term.")
@click.option("--no-prune", is_flag=True, help="No online floater pruning (the paper skips "
                                               "it for phone and driller).")
@click.option("--eval-model", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="GT mesh (mm) for point-cloud accuracy; read for scoring only.")
@click.option("--seed", type=int, default=0, show_default=True)
@step_options
@click.pass_context
def reconstruct_cmd(ctx: click.Context, objs, views_file, preset, iterations, resolution, init,
                    no_warp, no_geo, no_normal, no_prune, eval_model, seed, force, dry_run,
                    as_json, checksum) -> None:
    """Train the object Gaussian from the selected views; write splats/obj_XXXXXX/."""
    from sgpose_cli.bop.names import resolve_obj
    from sgpose_cli.recon.config import preset as make_preset
    from sgpose_cli.recon.run import reconstruct
    from sgpose_cli.steps.config import env_name, resolve, save_run_config
    from sgpose_cli.views.views_file import load_views, views_path, workspace_obj_names

    app: AppContext = ctx.obj
    t0 = time.time()
    given = explicit_values(ctx)   # only these beat SGPOSE_RECONSTRUCT_* and sgpose.toml
    cli = {k: v for k, v in given.items() if v is not None and k in
           ("iterations", "resolution", "init", "seed")}
    for flag in ("warp", "geo", "normal", "prune"):
        if given.get(f"no_{flag}"):
            cli[flag] = False
    cfg = resolve("reconstruct", make_preset(preset), cli, app.workspace)
    for key, msg in cfg.problems()[:1]:   # name where the value came from
        env = env_name("reconstruct", key)
        if key in cli:
            raise click.BadParameter(msg, param_hint=f"--{key}")
        if env in os.environ:
            raise InvalidInputError(None, f"{env}={os.environ[env]!r}: {msg}")
        raise InvalidInputError(app.workspace / "sgpose.toml", msg, key=f"reconstruct.{key}")
    try:
        names = workspace_obj_names(app.workspace)
        obj_ids = [resolve_obj(o, names) for o in objs]
    except ValueError as e:
        raise click.BadParameter(str(e), param_hint="--obj") from None
    if views_file is not None and len(obj_ids) > 1:
        raise click.UsageError("--views names one object's views file; give one --obj")
    progress = make_progress(app, as_json)

    def make_unit(obj_id: int) -> Unit:
        vf = views_file or views_path(app.workspace, obj_id)
        out = app.workspace / "splats" / f"obj_{obj_id:06d}"

        def run() -> dict:
            doc = load_views(vf)
            task = progress.add_task(f"reconstruct obj_{obj_id:06d}", total=cfg.iterations,
                                     status="")

            def on_step(rec: dict) -> None:
                progress.update(task, completed=rec["it"], status=(
                    f"loss {rec['loss']:.4f} psnr {rec.get('psnr', float('nan')):.1f} "
                    f"surfels {rec['surfels']}"))
            m = reconstruct(doc, out, cfg, eval_model, on_step)
            keep = {k: m[k] for k in ("surfels", "train_minutes", "heldout_psnr",
                                      "heldout_mask_iou") if k in m}
            if "pointcloud" in m:
                keep.update(m["pointcloud"])
                keep.update({f"surface_{k}": v for k, v in m["surface"].items()})
            return keep

        return Unit(name=f"obj_{obj_id:06d}",
                    params={**dataclasses.asdict(cfg), "views": str(vf),
                            "eval_model": str(eval_model)},
                    inputs=[vf], outputs=[out / "point_cloud.ply", out / "metrics.json"],
                    run=run, seed=cfg.seed)

    eng = StepEngine(app.workspace, "reconstruct", force=force, dry_run=dry_run,
                     checksum=checksum)
    if force and not dry_run:  # a forced run starts over instead of resuming
        for o in obj_ids:
            ck = app.workspace / "splats" / f"obj_{o:06d}" / "ckpt" / "last.pt"
            ck.unlink(missing_ok=True)
    with progress:
        results = eng.run([make_unit(o) for o in obj_ids])
    if not dry_run:
        save_run_config(app.workspace, "reconstruct", cfg)

    def human() -> None:
        for r in results:
            if r.info:
                click.echo("  " + r.unit + ": " + ", ".join(
                    f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}"
                    for k, v in r.info.items()))
    report(app, "reconstruct", results, as_json, t0, human=human, dry_run=dry_run,
           outputs={"splats": [str(app.workspace / "splats" / f"obj_{o:06d}") for o in obj_ids]})
