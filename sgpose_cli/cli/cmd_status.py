"""`sgpose status` and `sgpose validate`."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import click

from sgpose_cli.cli.common import AppContext, workspace_option


@click.command("status", short_help="Steps and units done, stale temporaries.",
               epilog="Example: sgpose -w ws status --json")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document on stdout.")
@workspace_option
@click.pass_obj
def status_cmd(app: AppContext, as_json: bool) -> None:
    """Show each step and unit of the workspace with its done-marker, and any temporaries an
    interrupted run left (the unit's next run removes them)."""
    from sgpose_cli.steps.atomic import find_tmp
    from sgpose_cli.steps.engine import list_markers, marker_state

    markers = list_markers(app.workspace)
    rows = []
    for m in markers:
        why = "broken marker" if m.get("broken") else marker_state(m, app.workspace)
        rows.append({"step": m.get("step"), "unit": m.get("unit"), "finished": m.get("finished"),
                     "params_hash": str(m.get("params_hash") or "")[:12],
                     "broken": m.get("broken", False),
                     "state": "done" if why == "done" else "stale",
                     "reason": "" if why == "done" else why})
    stale = [str(p) for p in find_tmp(app.workspace)]
    if as_json:
        sys.stdout.write(json.dumps({"workspace": str(app.workspace), "units": rows,
                                     "stale_temporaries": stale}) + "\n")
        return
    if not rows:
        click.echo(f"no step has run in {app.workspace}")
    for r in rows:
        flag = " (broken marker: the unit runs again)" if r["broken"] else \
            (f" STALE: {r['reason']} (the unit runs again)" if r["state"] == "stale" else "")
        click.echo(f"{r['step']:<14} {r['unit']:<28} done {r['finished']}{flag}")
    for p in stale:
        click.echo(f"stale temporary: {p} (left by an interrupted run; removed when its unit "
                   "runs again)")


@click.command("validate", short_help="Check every BOP file of a split.",
               epilog="Example: sgpose validate --dataset ws/example --split test")
@click.option("--dataset", type=click.Path(path_type=Path, file_okay=False), required=True,
              help="BOP dataset root.")
@click.option("--split", default="test", show_default=True, help="Split folder to check.")
@click.option("--no-images", is_flag=True, help="Skip decoding every image.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document on stdout.")
@workspace_option
@click.pass_obj
def validate_cmd(app: AppContext, dataset: Path, split: str, no_images: bool,
                 as_json: bool) -> None:
    """Check a BOP split: JSON files, poses, cameras, gt_info alignment, models, images."""
    from sgpose_cli.bop.dataset import validate_split
    from sgpose_cli.bop.io import BopDataset

    counts = validate_split(BopDataset(dataset), split, decode_images=not no_images)
    if as_json:
        sys.stdout.write(json.dumps({"dataset": str(dataset), "split": split, "valid": True,
                                     **counts}) + "\n")
    else:
        click.echo(f"{dataset} {split}: valid ({counts['scenes']} scenes, {counts['images']} "
                   f"images, {counts['instances']} instances)")
