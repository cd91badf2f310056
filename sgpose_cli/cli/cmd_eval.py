"""`sgpose eval`: score a BOP results CSV (ADD(S)-0.1d, Proj@5px, 5deg/5cm, MSSD, MSPD)."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import click

from sgpose_cli.cli.common import (AppContext, device_option, split_objs, step_context,
                                   step_options)


@click.command("eval", short_help="Score a BOP results CSV as bop_toolkit does.",
               epilog="Example: sgpose -w ws eval --dataset ws/example --results "
                      "ws/results/mine_example-test.csv --json")
@click.option("--dataset", type=click.Path(path_type=Path, file_okay=False), required=True,
              help="BOP dataset root (GT poses, models_eval/ or models/).")
@click.option("--split", default="test", show_default=True, help="Split the results are for.")
@click.option("--results", "results_path", type=click.Path(path_type=Path, dir_okay=False),
              default=None, help="BOP19 results CSV (scene_id,im_id,obj_id,score,R,t,time).")
@click.option("--model", "model_dir", type=click.Path(path_type=Path, file_okay=False),
              default=None, help="A trained pose model (WORKSPACE/pose/NAME): estimate poses on "
                                 "the split's real images, then score them.")
@click.option("--oracle-boxes", is_flag=True,
              help="With --model: crop at the GT visible boxes (labelled as such).")
@click.option("--detections", type=click.Path(path_type=Path, dir_okay=False), default=None,
              help="With --model: boxes from a BOP22 COCO or GDRNPP detection file.")
@click.option("--solver", type=click.Choice(["patch-pnp", "ransac"]), default="patch-pnp",
              show_default=True, help="With --model: the pose from Patch-PnP or PnP-RANSAC.")
@click.option("--tta", is_flag=True,
              help="With --model: average Patch-PnP's pose over 27 jittered ROIs of each box "
                   "(test-time augmentation, 27 forward passes; docs/pose.md).")
@click.option("--refine", is_flag=True,
              help="With --model: refine each pose on the workspace's object Gaussians with the "
                   "network's masks (render-and-compare, as `sgpose refine`).")
@click.option("--box-fit", is_flag=True,
              help="With --model: fit each translation to its box (rotation held) with the "
                   "workspace's object Gaussians where the network's masks call the object "
                   "unoccluded; before --refine. Pays with pixel-tight boxes only "
                   "(docs/refine.md).")
@click.option("--targets", "targets_path", type=click.Path(path_type=Path, dir_okay=False),
              default=None, help="Targets file [default: DATASET/test_targets_bop19.json, "
                                 "else every GT instance].")
@click.option("--obj", "--objects", "objs", multiple=True,
              help="Restrict to these objects: name, id or obj_XXXXXX; repeatable or "
                   "comma-separated.")
@click.option("--out", type=click.Path(path_type=Path, file_okay=False), default=None,
              help="Report folder [default: WORKSPACE/eval/<results name>].")
@device_option
@step_options
@click.pass_context
def eval_cmd(ctx: click.Context, dataset: Path, split: str, results_path: Path | None,
             model_dir: Path | None, oracle_boxes: bool, detections: Path | None, solver: str,
             tta: bool, refine: bool, box_fit: bool, targets_path: Path | None,
             objs: tuple[str, ...], out: Path | None, device: str | None, force: bool,
             dry_run: bool, as_json: bool, checksum: bool, wait: bool) -> None:
    """Score pose estimates (a results CSV, or a trained model's on the split's real images)
    against the dataset's GT as bop_toolkit does."""
    from sgpose_cli.pipeline.evaluate import run_eval

    app: AppContext = ctx.obj
    t0 = time.time()
    sctx = step_context(app, force, dry_run, checksum, wait)
    if (results_path is None) == (model_dir is None):
        raise click.UsageError("give exactly one of --results FILE and --model DIR")
    if refine and model_dir is None:
        raise click.UsageError("--refine goes with --model (for a results CSV: sgpose refine)")
    if box_fit and model_dir is None:
        raise click.UsageError("--box-fit goes with --model")
    if tta and model_dir is None:
        raise click.UsageError("--tta goes with --model")
    if model_dir is not None:
        from sgpose_cli.pipeline.eval_model import run_eval_model
        run = run_eval_model(sctx, dataset, model_dir, split, oracle_boxes, detections, solver,
                             out, refine, targets_path, split_objs(objs), device, box_fit,
                             tta)
    else:
        run = run_eval(sctx, dataset, results_path, split, targets_path, split_objs(objs), out)
    res, doc, label = run.results[0], run.outputs["doc"], run.outputs["labels"]
    doc["elapsed_s"] = round(time.time() - t0, 3)
    if as_json:
        sys.stdout.write(json.dumps(doc, default=str) + "\n")
        return
    if dry_run:
        click.echo(f"eval {res.unit}: {res.status} ({res.reason})")
        return
    _print_table(doc, label)
    if model_dir is not None:
        click.echo(f"boxes: {doc['boxes']}; solver {doc['solver']}; {doc['instances']} "
                   f"instances{' (tta)' if doc['tta'] else ''}, {doc['ms_per_instance']} ms each; "
                   f"targets excluded: "
                   f"{doc['excluded_reconstruction_views']} (reconstruction views), "
                   f"{doc['excluded_real_training_images']} (real training images); "
                   + (f"{doc['box_fit']['fitted']} fitted to their boxes; " if doc["box_fit"]
                      else "") +
                   f"overlays {doc['overlays']}")


def _print_table(doc: dict, label: dict[int, str]) -> None:
    """Per-object recalls and the means, as a terminal table on stdout; VSD and the BOP19 AR
    where the dataset's depth let them be computed."""
    from sgpose_cli.bop.names import obj_label

    keys = ["add_s_0.1d", "proj_5px", "re_te_5deg_5cm", "mssd", "mspd"]
    if "vsd" in doc["summary"]:
        keys.append("vsd")
    head = f"{'object':<14}" + "".join(f"{k:>16}" for k in keys)
    click.echo(head)
    click.echo("-" * len(head))
    for o, v in sorted(doc["per_object"].items(), key=lambda kv: int(kv[0])):
        click.echo(f"{obj_label(int(o), label):<14}" + "".join(f"{v[k]:>16.4f}" for k in keys))
    click.echo("-" * len(head))
    mo = doc["summary"]["mean_over_objects"]
    click.echo(f"{'mean (objects)':<14}" + "".join(f"{mo[k]:>16.4f}" for k in keys))
    click.echo(f"{'all targets':<14}" + "".join(f"{doc['summary'][k]:>16.4f}" for k in keys))
    ar = doc.get("bop19_ar")
    click.echo(f"BOP19 AR: {ar:.4f} ({doc['bop19_ar_note']})" if ar is not None else
               f"BOP19 AR: not computed ({doc['bop19_ar_note']})")
    click.echo(f"targets {doc['n_targets']}, estimates {doc['n_estimates']}; VSD: {doc['vsd']}")
